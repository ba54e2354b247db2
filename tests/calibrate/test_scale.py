"""``--scale "x1,y1;x2,y2=D"``: px/cm from two points, the level and rotation from the floor
line found (:mod:`pilevision.calibrate.scale`), on a square-on render against truth."""

import functools

import numpy as np
import pytest

from pilevision.calibrate.scale import from_scale_points, parse_scale
from pilevision.cli.app import main
from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, Scene, render


@functools.cache
def _render():
    return render(Scene(), Camera(width=1280, height=720, rotation_deg=1.0, keystone=(0, 0)),
                  seed=1)


def _scale_text(t, x0=5.0, x1=35.0, h=10.0):
    (u1, u2), (v1, v2) = t.cm_to_px(np.array([x0, x1]), np.array([h, h]))
    return f"{u1:.3f},{v1:.3f};{u2:.3f},{v2:.3f}={x1 - x0:g}"


def test_scale_and_floor_line_map_points_as_the_truth():
    r = _render()
    t = r.truth
    cal = from_scale_points(r.image, parse_scale(_scale_text(t)), response="srgb")
    assert cal.method == "scale"
    xs, hs = np.array([3.0, 20.0, 42.0]), np.array([1.0, 11.0, 20.0])
    x, h = cal.px_to_cm(*t.cm_to_px(xs, hs))
    px = 1.0 / cal.px_per_cm
    np.testing.assert_allclose(h, hs, atol=0.3 * px)           # the level: the floor found
    np.testing.assert_allclose(x, xs, atol=0.5 * px)           # the origin: the left wall
    res = analyze_image(r.image, calibration=cal, material="sugar", response="srgb")
    assert res.ok, res.message
    assert abs(res.fit.angle_deg - t.angle_deg) < 0.2
    assert abs(res.profile.h_m_cm - t.h_m_cm) < 0.05


def test_scale_on_the_command_line(tmp_path, capsys):
    r = _render()
    img = r.save(tmp_path / "pile.jpg")
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(img), "--scale", _scale_text(r.truth),
                 "--out", str(out)]) == 0
    assert main(["fit", str(img), "--scale", _scale_text(r.truth), "--material",
                 "sugar"]) == 0


@pytest.mark.parametrize("spec, words", [("10,10;5000,10=30", "outside the 1280x720"),
                                         ("10,10;50", "give two points"),
                                         ("10,10;50,10=-3", "positive")])
def test_bad_scale_is_a_usage_error_naming_the_option(tmp_path, capsys, spec, words):
    img = _render().save(tmp_path / "pile.jpg")
    code = main(["calibrate", str(img), "--scale", spec, "--out", str(tmp_path / "c.json")])
    err = capsys.readouterr().err
    assert code == 2 and "--scale" in err and words in err, err
