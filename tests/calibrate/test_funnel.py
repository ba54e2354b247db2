"""The funnel's outlet found in the image (:mod:`pilevision.calibrate.funnel`): within
2 mm on renders with a visible funnel of each shape; H uses it, flagged; the outlet at the
top edge of a framed cell is not seen: assumed, flagged; ``funnel_outlet_cm`` overrides."""

import functools

import pytest

from pilevision.calibrate import find_cell
from pilevision.calibrate.funnel import find_outlet
from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, Scene, render
from pilevision.synth.box import render_box

CAMERA = Camera(width=1280, height=720)


@functools.cache
def _render(shape, outlet, seed=2):
    return render(Scene(funnel_shape=shape, funnel_outlet_h_cm=outlet, h_m_cm=12.0),
                  CAMERA, seed=seed)


@pytest.mark.parametrize("shape, outlet", [("spout", 19.0), ("cone", 20.5),
                                           ("tube", 18.0), ("spout", 21.2)])
def test_outlet_within_2_mm(shape, outlet):
    r = _render(shape, outlet)
    cal = find_cell(r.image, response="srgb")
    o = find_outlet(r.image, cal, 12.0, response="srgb")
    assert o is not None
    assert abs(o.h_cm - outlet) < 0.2, o
    assert abs(o.h_cm - outlet) < 3 * o.h_err_cm + 0.02, o
    assert abs(o.x_cm - r.truth.funnel_outlet_cm[0]) < 0.3


def test_h_uses_the_outlet_measured_and_says_so():
    r = _render("cone", 20.5)
    res = analyze_image(r.image, response="srgb", material="sugar", source="f.jpg")
    assert res.ok and not res.funnel_outlet_assumed
    assert any(f.startswith("outlet measured") for f in res.flags)
    assert abs(res.H_cm - r.truth.H_cm) < 0.2 + abs(res.profile.h_m_cm - r.truth.h_m_cm)
    given = analyze_image(r.image, response="srgb", material="sugar", funnel_outlet_cm=25.0)
    assert given.funnel_outlet_cm == 25.0 and not given.funnel_outlet_assumed
    assert not any(f.startswith("outlet") for f in given.flags)


def test_an_outlet_hidden_behind_the_frame_is_assumed_at_the_top_edge():
    r = render(Scene(h_m_cm=12.0), CAMERA, seed=1)      # outlet at the top edge
    res = analyze_image(r.image, response="srgb", material="sugar")
    assert res.ok and res.funnel_outlet_assumed and res.funnel_outlet_cm == 22.0
    assert any(f.startswith("outlet assumed at the top edge") for f in res.flags)


def test_a_transparent_box_shows_the_outlet_above_its_top_edge():
    r = render_box(Scene(h_m_cm=12.0, funnel_outlet_h_cm=23.0, funnel_shape="tube"),
                   Camera(width=1280, height=720, fill=0.8), seed=1)
    cal = find_cell(r.image, response="srgb")
    o = find_outlet(r.image, cal, 12.0, response="srgb")
    assert o is not None and abs(o.h_cm - 23.0) < 0.2, o


def test_the_outlet_is_found_once_with_the_calibration_and_reused(monkeypatch):
    from pilevision.calibrate import Calibration, funnel
    from pilevision.pipeline import calibrate_frame

    r = _render("cone", 20.5)
    cal = calibrate_frame(r.image, response="srgb")
    x, h, err = cal.funnel_outlet
    assert abs(h - 20.5) < 0.2 and abs(h - 20.5) < 3 * err + 0.02
    assert abs(x - r.truth.funnel_outlet_cm[0]) < 0.3
    back = Calibration.from_json(cal.to_json())          # saved with the calibration file
    assert back.funnel_outlet == cal.funnel_outlet
    each = analyze_image(r.image, response="srgb", material="sugar")

    def no_search(*a, **k):
        raise AssertionError("the outlet was looked for again")

    monkeypatch.setattr(funnel, "find_outlet", no_search)
    res = analyze_image(r.image, calibration=back, response="srgb", material="sugar")
    assert res.ok and not res.funnel_outlet_assumed
    assert res.H_cm == pytest.approx(each.H_cm, abs=1e-9)
    assert res.H_err_cm == pytest.approx(each.H_err_cm, rel=1e-9)
    assert [f for f in res.flags if f.startswith("outlet")] == \
        [f for f in each.flags if f.startswith("outlet")]
    given = analyze_image(r.image, calibration=back, response="srgb", material="sugar",
                          funnel_outlet_cm=25.0)                  # the option overrides
    assert given.funnel_outlet_cm == 25.0
    assert given.H_cm == pytest.approx(25.0 - given.profile.h_m_cm)


def test_an_outlet_not_seen_at_calibration_is_assumed_on_every_frame(monkeypatch):
    import math

    from pilevision.calibrate import funnel
    from pilevision.pipeline import calibrate_frame

    r = render(Scene(h_m_cm=12.0), CAMERA, seed=1)      # the outlet behind the frame
    cal = calibrate_frame(r.image, response="srgb")
    assert cal.funnel_outlet is not None and all(math.isnan(v) for v in cal.funnel_outlet)
    monkeypatch.setattr(funnel, "find_outlet", lambda *a, **k: 1 / 0)
    res = analyze_image(r.image, calibration=cal, response="srgb", material="sugar")
    assert res.ok and res.funnel_outlet_assumed and res.funnel_outlet_cm == 22.0
    assert any(f.startswith("outlet assumed at the top edge") for f in res.flags)
    assert calibrate_frame(r.image, response="srgb", funnel_outlet_cm=21.0).funnel_outlet \
        is None                                          # given: not looked for


@pytest.mark.slow
def test_a_batch_looks_for_the_outlet_once_per_source(tmp_path, monkeypatch):
    import cv2

    from pilevision.batch.run import read_frames_table, run_batch
    from pilevision.calibrate import funnel

    calls = []
    search = funnel.find_outlet
    monkeypatch.setattr(funnel, "find_outlet", lambda *a, **k: calls.append(1) or search(*a, **k))
    d = tmp_path / "frames"
    d.mkdir()
    img = _render("cone", 20.5).image
    for i in range(3):
        cv2.imwrite(str(d / f"f{i}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    s = run_batch(d, tmp_path / "out", executor="serial", progress=False, report=False,
                  recheck_every=0, options={"response": "srgb", "material": "sugar"})
    assert s.n_ok == 3 and len(calls) == 1
    df = read_frames_table(tmp_path / "out" / "frames.csv")
    assert df["flag_codes"].str.contains("outlet_measured").all()
    assert ((df["H_cm"] + df["h_m_cm"] - 20.5).abs() < 0.2).all()
