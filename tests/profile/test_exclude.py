"""Regions to ignore (--exclude, --mask, a calibration's exclusions): the columns they hide
are dropped and flagged, never traced; scenes with overlays from pilevision.synth.overlays."""

import json
import math

import cv2
import numpy as np
import pytest

from pilevision.calibrate.calibration import Calibration, from_corners
from pilevision.options import FrameOptions
from pilevision.pipeline import analyze_image
from pilevision.profile.exclude import fill_columns, ignore_mask, mask_to_rects
from pilevision.synth import Camera, Scene, render
from pilevision.synth.overlays import label, letterbox, ruler, timestamp

V, ANGLE, H_M = 9.0, 39.0, 12.0


@pytest.fixture(scope="module")
def sand():
    return render(Scene(material="sand", angle_deg=ANGLE, gamma_per_s=20, v_cm_s=V,
                        h_m_cm=H_M),
                  Camera(width=1280, height=720, rotation_deg=-2.0), seed=21)


def _run(img, **kw):
    return analyze_image(img, material="sand", response="srgb", **kw)


def _accurate(res):
    """Today's accuracy on this render (tests/test_pipeline.py)."""
    assert res.ok, res.message
    assert abs(res.fit.v_cm_s - V) < 0.03 * V
    assert abs(res.fit.angle_deg - ANGLE) < 0.3
    assert abs(res.profile.h_m_cm - H_M) < 0.1


def _broken(res):
    return (not res.ok or abs(res.fit.v_cm_s - V) > 0.03 * V
            or abs(res.fit.angle_deg - ANGLE) > 0.3 or abs(res.profile.h_m_cm - H_M) > 0.1)


@pytest.fixture(scope="module")
def overlays(sand):
    return {
        # a label stuck on the plate across the lower flank
        "label": label(sand, 12.0, 0.5, 5.0, 2.5),
        # a timestamp over the pile's foot, in a letterboxed recording
        "timestamp+letterbox": letterbox(timestamp(sand, "bottom-left", height_frac=0.05,
                                                   margin_frac=0.16), 60,
                                         caption="CAM1 12/22/2026"),
        # a ruler held upright on the plate: the cell is not found without it
        "ruler": ruler(sand, 20.0),
    }


@pytest.mark.parametrize("name", ["label", "timestamp+letterbox", "ruler"])
def test_an_overlay_breaks_the_frame_and_its_exclusion_mends_it(overlays, name):
    o = overlays[name]
    assert _broken(_run(o.image)), "the overlay should be what breaks the frame"
    res = _run(o.image, exclude=o.exclude)
    _accurate(res)
    codes = res.to_row()["flag_codes"].split()
    assert "excluded" in codes
    text = [f for f in res.flags if getattr(f, "code", "") == "excluded"][0]
    assert int(text.split()[4]) > 0


def test_no_column_is_traced_over_an_excluded_pixel(overlays):
    o = overlays["label"]
    res = _run(o.image, exclude=o.exclude)
    p = res.profile
    x0, y0, x1, y1 = o.exclude[0]
    u, v = np.asarray(p.u_px), np.asarray(p.v_px)
    inside = p.valid & (u >= x0 - 1) & (u <= x1 + 1)
    # a valid point under the label's columns only where the surface lies well clear of it
    assert not np.any(inside & (v > y0 - 5) & (v < y1 + 5))
    text = [f for f in res.flags if f.code == "excluded"][0]
    n = int(text.split()[4])
    # at least the columns where the true surface runs through the label
    t = o.truth
    ut, vt = t.cm_to_px(t.profile_x_cm, t.profile_h_cm)
    cols = np.arange(int(x0), int(x1))
    v_true = np.interp(cols, ut, vt)
    assert n >= np.count_nonzero((v_true >= y0) & (v_true < y1)) > 20


def test_a_mask_is_the_same_as_its_rectangles(overlays, tmp_path):
    o = overlays["label"]
    m = o.mask()
    path = tmp_path / "mask.png"
    cv2.imwrite(str(path), m.astype(np.uint8) * 255)
    by_rect = _run(o.image, exclude=o.exclude)
    by_array = _run(o.image, mask=m)
    by_file = _run(o.image, mask=str(path))
    for res in (by_array, by_file):
        assert res.fit.v_cm_s == pytest.approx(by_rect.fit.v_cm_s, rel=1e-12)
    assert np.array_equal(ignore_mask(m.shape, mask_to_rects(m)), m)


def test_the_calibration_carries_exclusions_to_every_frame(overlays, tmp_path):
    o = overlays["timestamp+letterbox"]
    cal = from_corners(o.truth.corners_px, (45, 22), image_size=o.truth.image_size)
    import dataclasses
    cal = dataclasses.replace(cal, exclusions=o.exclude, H_cm2px=cal.H_cm2px)
    back = Calibration.from_json(cal.to_json())
    assert back.exclusions == tuple(tuple(float(v) for v in r) for r in o.exclude)
    _accurate(_run(o.image, calibration=back))
    # the --pick page's JSON: its exclude_px become the calibration's exclusions
    d = json.loads(cal.to_json())
    del d["exclusions"]
    d["exclude_px"] = [list(r) for r in o.exclude]
    from pilevision.calibrate.pick import load_picked
    for loaded in (Calibration.from_dict(d), load_picked(dict(d, method="corners"))):
        assert len(loaded.exclusions) == len(o.exclude)


@pytest.mark.parametrize("kw, match", [
    (dict(exclude=[(0, 0, 2000, 10)]), "--exclude"),
    (dict(exclude=[(-50, 0, 10, 10)]), "--exclude"),
    (dict(mask=np.zeros((10, 10), bool)), "--mask"),
])
def test_an_exclusion_that_does_not_fit_the_image_is_an_argument_error(sand, kw, match):
    with pytest.raises(ValueError, match=match):
        _run(sand.image, **kw)


@pytest.mark.parametrize("kw, match", [
    (dict(exclude=[(0, 0, 0, 10)]), "--exclude"),
    (dict(exclude=[(0, 0, math.nan, 10)]), "--exclude"),
    (dict(exclude=[(1, 2, 3)]), "--exclude"),
    (dict(mask="/nonexistent/mask.png"), "--mask"),
])
def test_bad_exclusions_are_refused_up_front(kw, match):
    with pytest.raises(ValueError, match=match):
        FrameOptions(**kw)


def test_options_round_trip_with_exclusions():
    m = np.zeros((20, 30), bool)
    m[3:7, 4:9] = True
    o = FrameOptions(exclude=[(5, 6, 1, 2)], mask=m)
    assert o.exclude == ((1.0, 2.0, 5.0, 6.0),)
    back = FrameOptions.from_dict(json.loads(json.dumps(o.to_dict())))
    assert back.exclude == o.exclude and np.array_equal(back.mask, m)
    assert "exclude" not in FrameOptions().to_dict()


def test_fill_columns_takes_the_pixel_below_then_above():
    img = np.arange(20, dtype=float).reshape(5, 4)
    ex = np.zeros((5, 4), bool)
    ex[1:3, 0] = True           # inside: from below (row 3)
    ex[3:, 1] = True            # at the bottom: from above (row 2)
    ex[:, 3] = True             # the whole column: the nearest column's
    out = fill_columns(img, ex)
    assert list(out[1:3, 0]) == [img[3, 0]] * 2
    assert list(out[3:, 1]) == [img[2, 1]] * 2
    assert np.array_equal(out[:, 3], img[:, 2])
    assert np.array_equal(out[~ex], img[~ex])


def test_cli_exclude_outside_the_image_is_exit_2(sand, tmp_path, capsys):
    from pilevision.cli.app import main
    p = tmp_path / "sand.png"
    cv2.imwrite(str(p), sand.image[..., ::-1])
    rc = main(["fit", str(p), "--exclude", "0,0,5000,10"])
    err = capsys.readouterr().err
    assert rc == 2 and "--exclude" in err and len(err.strip().splitlines()) == 1
    rc = main(["fit", str(p), "--exclude", "1,2,3"])
    assert rc == 2


def test_batch_exclude_outside_the_frames_is_exit_2_before_any_work(sand, tmp_path, capsys):
    from pilevision.cli.app import main
    folder = tmp_path / "in"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0.png"), sand.image[..., ::-1])
    out = tmp_path / "out"
    assert main(["batch", str(folder), "--out", str(out), "--exclude", "0,0,10,5000",
                 "-q"]) == 2
    assert "--exclude" in capsys.readouterr().err and not out.exists()
    m = tmp_path / "small.png"
    cv2.imwrite(str(m), np.zeros((10, 10), np.uint8))
    assert main(["batch", str(folder), "--out", str(out), "--mask", str(m), "-q"]) == 2
    assert "--mask" in capsys.readouterr().err and not out.exists()


def test_calibrate_saves_the_exclusions(overlays, tmp_path):
    from pilevision.cli.app import main
    o = overlays["ruler"]
    p = tmp_path / "ruler.png"
    cv2.imwrite(str(p), o.image[..., ::-1])
    out = tmp_path / "cal.json"
    rect = ",".join(f"{v:g}" for v in o.exclude[0])
    assert main(["calibrate", str(p), "--out", str(out), "--exclude", rect, "-q"]) == 0
    cal = Calibration.from_json(out)
    assert cal.exclusions == (o.exclude[0],)
    _accurate(_run(o.image, calibration=cal))


def test_front_lit_overlays_are_ignored_too():
    from pilevision.synth import FrontLight
    fl = FrontLight(albedo=0.1, colour=(1.0, 0.7, 0.5), background="grey wall", grain_mm=2.0)
    r = render(Scene(material="glass", angle_deg=38.0, v_cm_s=9.0, lighting="front", front=fl),
               Camera(width=1280, height=720), seed=1)
    t = r.truth
    o = letterbox(label(r, 18.0, 0.5, 5.0, 2.5), 60)
    res = analyze_image(o.image, response="srgb", gamma_per_s=t.gamma_per_s, lighting="front",
                        corners=o.truth.corners_px, exclude=o.exclude)
    assert res.ok, res.message
    assert "excluded" in res.to_row()["flag_codes"]
    # the front-lit targets of issue 18
    assert abs(res.fit.v_cm_s / t.v_cm_s - 1) < 0.03
    assert abs(res.fit.angle_deg - t.angle_deg) < 0.2
    assert abs(res.profile.h_m_cm - t.h_m_cm) < 0.1


def test_calibrate_saves_a_mask_as_its_rectangles(overlays, tmp_path):
    from pilevision.cli.app import main
    o = overlays["ruler"]
    p = tmp_path / "ruler.png"
    cv2.imwrite(str(p), o.image[..., ::-1])
    m = tmp_path / "mask.png"
    cv2.imwrite(str(m), o.mask().astype(np.uint8) * 255)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(p), "--out", str(out), "--mask", str(m), "-q"]) == 0
    cal = Calibration.from_json(out)
    assert np.array_equal(ignore_mask(o.image.shape, cal.exclusions), o.mask())
    wrong = tmp_path / "wrong.png"
    cv2.imwrite(str(wrong), np.zeros((10, 10), np.uint8))
    assert main(["calibrate", str(p), "--out", str(tmp_path / "c2.json"), "--mask",
                 str(wrong), "-q"]) == 2
