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
