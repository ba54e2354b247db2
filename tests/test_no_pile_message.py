"""A frame in which no pile can be told from its background fails with one line: what was
tried (the lighting, the contrast found) and what to give (--lighting, --exclude,
calibrate --pick)."""

import re

import cv2
import numpy as np
import pytest

from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, Scene, render


@pytest.fixture(scope="module")
def small():
    return render(Scene(), Camera(width=640, height=360), seed=0)


def _cases(small):
    c = small.truth.corners_px
    return {
        "upside down": (np.ascontiguousarray(small.image[::-1]), {}, "back", 90),
        "blank, back": (np.full((360, 640), 128, np.uint8), dict(corners=c), "back", 0),
        "blank, front": (np.full((360, 640), 128, np.uint8), dict(corners=c, lighting="front"),
                         "front", 0),
        "blank, auto": (np.full((360, 640), 128, np.uint8), dict(corners=c, lighting="auto"),
                        "front", 0),
    }


@pytest.mark.parametrize("name", ["upside down", "blank, back", "blank, front", "blank, auto"])
def test_no_pile_says_what_was_tried_and_what_to_give(small, name):
    img, kw, used, contrast = _cases(small)[name]
    res = analyze_image(img, response="srgb", **kw)
    msg = res.message
    assert res.status == "failed" and msg.startswith("profile:") and "\n" not in msg
    assert f"tried lighting {used}" in msg
    got = int(re.search(r"contrast in the cell (\d+) %", msg).group(1))
    assert abs(got - contrast) <= 10
    other = "front" if used == "back" else "back"
    for word in (f"--lighting {other}", "--exclude", "calibrate IMAGE --pick"):
        assert word in msg, msg
    assert ("chosen by auto" in msg) == (kw.get("lighting") == "auto")


def test_a_dark_cell_says_so_and_what_to_give(small):
    res = analyze_image(np.full((360, 640), 3, np.uint8), response="srgb",
                        corners=small.truth.corners_px)
    assert res.status == "failed" and "dark" in res.message
    assert "tried lighting back" in res.message and "--lighting front" in res.message


def test_the_command_line_prints_the_one_line(small, tmp_path, capsys):
    from pilevision.cli.app import main
    p = tmp_path / "blank.png"
    cv2.imwrite(str(p), np.full((360, 640), 128, np.uint8))
    corners = ";".join(f"{u:.2f},{v:.2f}" for u, v in small.truth.corners_px)
    assert main(["fit", str(p), "--corners", corners, "--response", "srgb"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "tried lighting back" in err[0] and "--exclude" in err[0]
