"""``pilevision calibrate IMAGE --pick``: the hand-picking page, started from the cell found
automatically when there is one, written also when none is found."""

import json
import re

import cv2
import numpy as np

from pilevision.cli import main
from pilevision.synth import Camera, Scene, render


def _config(page: str) -> dict:
    m = re.search(r'<script id="pick-config" type="application/json">(.*?)</script>', page,
                  re.S)
    assert m, "no config in the page"
    return json.loads(m.group(1).replace("<\\/", "</"))


def test_pick_page_starts_from_the_found_cell(tmp_path, capsys):
    r = render(Scene(), Camera(width=640, height=360), seed=2)
    img = r.save(tmp_path / "pile.jpg")
    out = tmp_path / "pick.html"
    assert main(["calibrate", str(img), "--pick", "--out", str(out), "--response",
                 "srgb"]) == 0
    cfg = _config(out.read_text())
    assert np.allclose(cfg["corners_px"], r.truth.corners_px, atol=1.0)
    assert cfg["surface_px"] and len(cfg["surface_px"]) > 100
    assert cfg["response"] is None and "--out calib.json" in cfg["command"]
    assert "started from the cell found" in capsys.readouterr().out


def test_pick_page_is_written_when_no_cell_is_found(tmp_path, capsys):
    img = tmp_path / "grey.png"
    cv2.imwrite(str(img), np.full((240, 320), 128, np.uint8))
    out = tmp_path / "pick.html"
    assert main(["calibrate", str(img), "--pick", "--out", str(out)]) == 0
    cfg = _config(out.read_text())
    assert cfg["corners_px"] is None and cfg["image_size"] == [320, 240]
    assert main(["calibrate", str(img), "--pick", "--out", str(tmp_path / "x.json")]) == 2
    assert "--pick writes an HTML page" in capsys.readouterr().err


def test_a_cell_not_found_points_to_the_pick_page(tmp_path, capsys):
    img = tmp_path / "grey.png"
    cv2.imwrite(str(img), np.full((240, 320), 128, np.uint8))
    assert main(["calibrate", str(img), "--out", str(tmp_path / "c.json")]) == 1
    assert "--pick" in capsys.readouterr().err


def test_the_calibration_file_keeps_the_funnel_outlet_found_on_its_image(tmp_path, capsys):
    r = render(Scene(funnel_shape="cone", funnel_outlet_h_cm=20.5, h_m_cm=12.0),
               Camera(width=1280, height=720), seed=2)
    img = tmp_path / "pile.png"
    cv2.imwrite(str(img), cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR))
    out = tmp_path / "calib.json"
    assert main(["calibrate", str(img), "--out", str(out), "--response", "srgb"]) == 0
    o = json.loads(out.read_text())["funnel_outlet"]
    assert abs(o["h_cm"] - 20.5) < 0.2 and abs(o["x_cm"] - r.truth.funnel_outlet_cm[0]) < 0.3
    assert f"funnel outlet at {o['h_cm']:.2f}" in capsys.readouterr().out
    assert main(["fit", str(img), "--calibration", str(out), "--response", "srgb",
                 "--material", "sugar", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert rec["funnel_outlet_cm"] == o["h_cm"] and not rec["funnel_outlet_assumed"]
    assert any(f.startswith("outlet measured") for f in rec["flags"])
