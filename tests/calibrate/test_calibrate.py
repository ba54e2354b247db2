"""Calibration against synth truth, manual calibrations, JSON, and bad input.

Tolerances are those of issue 3: corners within 0.5 px of the true inner corners, px/cm
within 0.2 % (both on renders with blur, noise and JPEG where the camera writes one).
"""

import functools
import math

import numpy as np
import pytest
from support import render_through

from pilevision.calibrate.calibration import Calibration, find_cell, from_corners, from_scale
from pilevision.errors import CalibrationError
from pilevision.synth import Camera, Scene, render

CASES = {
    "1080p-default": (Scene(), Camera()),
    "720p-sand-rot-3-grey": (Scene(material="sand", angle_deg=39.0),
                             Camera(width=1280, height=720, rotation_deg=-3.0,
                                    keystone=(0.05, 0.03), colour=False, gradient=0.5)),
    "720p-16bit-linear": (Scene(material="pmma", angle_deg=37.0, h_m_cm=10.0, x_p_cm=6.0),
                          Camera(width=1280, height=720, rotation_deg=2.5, fmt="png",
                                 bit_depth=16, colour=False, response="linear")),
    "640x360-glass-glare": (Scene(material="glass", angle_deg=30.0, model="wedge", glare=True),
                            Camera(width=640, height=360, rotation_deg=1.0,
                                   keystone=(-0.03, 0.0))),
}


@functools.cache
def _render(name):
    scene, camera = CASES[name]
    return render(scene, camera, seed=3)


def _true_cal(r):
    return from_corners(r.truth.corners_px, image_size=r.truth.image_size)


@pytest.mark.parametrize("name", list(CASES))
def test_corners_and_scale_match_truth(name):
    r = _render(name)
    cal = find_cell(r.image, response=r.truth.camera["response"], source=f"{name}.png")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    # TL, TR, BR are seen; BL is hidden by the pile and extrapolated. Below 1080p the
    # extrapolation amplifies two synth artefacts (a zero-height pile darkens the pixels
    # straddling the floor by ~0.15 px; the pile's coverage leaks up the wall column for
    # ~3 cm above where it meets the wall), so BL gets 1 px there.
    assert err[:3].max() < 0.5, f"corner errors {err} px"
    assert err[3] < (0.5 if r.image.shape[0] >= 1080 else 1.0), f"corner errors {err} px"
    t = _true_cal(r)
    assert abs(cal.px_per_cm_x / t.px_per_cm_x - 1) < 0.002
    assert abs(cal.px_per_cm_h / t.px_per_cm_h - 1) < 0.002
    assert cal.method == "auto" and cal.image_size == r.truth.image_size
    assert (cal.cell_w_cm, cal.cell_h_cm) == (45.0, 22.0)
    # the stated uncertainty is a small, finite number of the right order
    assert 0 < cal.uncertainty_cm < 0.05
    # the homography maps the cell's corners where the truth says
    u, v = cal.cm_to_px([0, 45, 45, 0], [22, 22, 0, 0])
    np.testing.assert_allclose(np.c_[u, v], cal.corners_px, atol=1e-6)
    x, h = cal.px_to_cm(*r.truth.cm_to_px(np.array([10.0, 30.0]), np.array([5.0, 15.0])))
    np.testing.assert_allclose(x, [10, 30], atol=1.0 / cal.px_per_cm)  # 1 px
    np.testing.assert_allclose(h, [5, 15], atol=1.0 / cal.px_per_cm)


def test_other_cell_size_is_used():
    r = _render("640x360-glass-glare")
    cal = find_cell(r.image, cell_size_cm=(22, 45), response="srgb")  # order does not matter
    assert (cal.cell_w_cm, cal.cell_h_cm) == (45.0, 22.0)
    with pytest.raises(CalibrationError, match="aspect"):
        find_cell(r.image, cell_size_cm=(30, 30), response="srgb")


def test_manual_corners_and_scale_agree():
    corners = np.array([[100.0, 50.0], [1000.0, 50.0], [1000.0, 490.0], [100.0, 490.0]])
    a = from_corners(corners, image_size=(1200, 600))
    b = from_scale(20.0, floor_v_px=490.0, left_wall_u_px=100.0, image_size=(1200, 600))
    for cal in (a, b):
        assert cal.px_per_cm == pytest.approx(20.0)
        x, h = cal.px_to_cm(np.array([100.0, 550.0]), np.array([490.0, 270.0]))
        np.testing.assert_allclose(x, [0, 22.5], atol=1e-9)
        np.testing.assert_allclose(h, [0, 11.0], atol=1e-9)
    assert a.method == "corners" and b.method == "scale"
    assert math.isnan(a.uncertainty_cm)  # unknown for clicked corners
    c = from_corners(corners, uncertainty_px=2.0)
    assert c.uncertainty_cm == pytest.approx(0.1)


def test_longer_side_is_45_cm_unless_told():
    tall = np.array([[0.0, 0.0], [220.0, 0.0], [220.0, 450.0], [0.0, 450.0]])
    assert (from_corners(tall).cell_w_cm, from_corners(tall).cell_h_cm) == (22.0, 45.0)
    g = from_corners(tall, cell_size_cm=(45, 22), size_order="given")
    assert (g.cell_w_cm, g.cell_h_cm) == (45.0, 22.0)


def test_json_roundtrip(tmp_path):
    r = _render("640x360-glass-glare")
    cal = find_cell(r.image, response="srgb", source="glass.jpg")
    p = tmp_path / "cal.json"
    cal.to_json(p)
    back = Calibration.from_json(p)
    np.testing.assert_array_equal(back.corners_px, cal.corners_px)
    np.testing.assert_allclose(back.H_cm2px, cal.H_cm2px)
    for f in ("cell_w_cm", "cell_h_cm", "image_size", "method", "version", "uncertainty_cm",
              "source"):
        assert getattr(back, f) == getattr(cal, f)
    m = from_corners(cal.corners_px)
    assert math.isnan(Calibration.from_json(m.to_json()).uncertainty_cm)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="bad.json"):
        Calibration.from_json(tmp_path / "bad.json")


def test_invalid_arguments():
    with pytest.raises(ValueError, match="corners_px"):
        Calibration(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="convex"):  # TL and TR swapped
        from_corners([[10, 0], [0, 0], [10, 10], [0, 10]])
    with pytest.raises(ValueError, match="px_per_cm"):
        from_scale(0, 10, 10)
    with pytest.raises(ValueError, match="image"):
        find_cell(np.zeros((0, 0), np.uint8))


def test_calibration_must_fit_the_image():
    cal = from_corners([[10, 10], [90, 10], [90, 50], [10, 50]], image_size=(100, 60))
    cal.check_image((60, 100))
    with pytest.raises(CalibrationError, match="100x60"):
        cal.check_image((720, 1280), "frame.png")


@pytest.mark.parametrize("value, match", [(255, "uniform"), (0, "black")])
def test_uniform_frames_fail_clearly(value, match):
    img = np.full((360, 640, 3), value, np.uint8)
    with pytest.raises(CalibrationError, match=match) as e:
        find_cell(img, source="sugar.jpg")
    assert "no backlit cell found in sugar.jpg" in str(e.value)


def test_small_bright_region_reports_its_share():
    img = np.full((360, 640), 20, np.uint8)
    img[150:190, 300:360] = 230  # ~1 % of the image
    with pytest.raises(CalibrationError, match=r"brightest region covers 1 % of the image"):
        find_cell(img, source="sugar.jpg")


def test_pile_covering_most_of_the_floor_still_calibrates():
    # a big, flat pile: the bottom-left corner and most of the floor are hidden
    r = render(Scene(material="sand", angle_deg=25.0, h_m_cm=12.0, x_p_cm=3.0,
                     model="wedge"), Camera(width=960, height=540), seed=5)
    cal = find_cell(r.image, response="srgb")
    assert np.hypot(*(cal.corners_px - r.truth.corners_px).T).max() < 0.5


def test_thin_tail_on_the_floor_does_not_tilt_the_floor_line():
    """A tall BCRE pile's tail thins over centimetres beyond its visible foot; floor-edge
    points there sit a fraction of a pixel high. Without a margin they tilted the floor line
    and put the hidden BL corner 0.32 px off (0.43 px at 1080p, v 1.7 % low on a smaller
    pile measured with that calibration); with TAIL_MARGINS_CM it is 0.07 px."""
    r = render(Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, h_m_cm=15.0),
               Camera(width=1280, height=720), seed=3)
    cal = find_cell(r.image, response="srgb")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert err.max() < 0.15, f"corner errors {err} px"


@pytest.mark.parametrize("seed", [0, 1])
def test_a_long_tail_over_the_floor_is_corrected_for(seed):
    """a = v/gamma = 1.5 cm (l_e 1.85 cm): beyond the margin the floor still carries a
    sub-pixel layer of the tail, which tilted the straight floor line: the hidden corner
    2.6-2.8 px off (stated 0.16), v -5.4 % (z -2.7 on 8 seeds of 8), unflagged. The floor
    line is now fitted with the tail's lift: corner within 1 px, v within 2.5 % and within
    its (larger) stated error."""
    from pilevision.pipeline import analyze_image

    r = render(Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, v_cm_s=30.0),
               Camera(width=640, height=360), seed=seed)
    t = r.truth
    cal = find_cell(r.image, response="srgb")
    err = np.hypot(*(cal.corners_px - t.corners_px).T)
    assert err.max() < 1.0, err
    assert cal.uncertainty_cm * cal.px_per_cm > 0.15        # the correction's own doubt
    res = analyze_image(r.image, material="sand", response="srgb")
    assert abs(res.fit.v_cm_s / 30.0 - 1) < 0.025
    assert abs(res.fit.v_cm_s - 30.0) < 2 * res.fit.v_err_cm_s


def test_a_short_tail_gets_no_lift():
    """The lift model is kept only on evidence counted with the independent points the
    correlated floor edge amounts to, and not at the longest decay allowed (a tilt): on a
    normal sugar pile (l_e 0.5 cm, nothing left of it beyond the margin) at 800x600 it had
    moved the hidden corner 0.33 px, v +1.3 %."""
    r = render(Scene(), Camera(width=800, height=600), seed=2)
    cal = find_cell(r.image, response="srgb")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert err.max() < 0.1, err


def test_pile_covering_most_of_the_floor():
    """Peak mid-cell, the tail reaching the far wall: the little bare floor left is next
    to the tail. Keeping the floor points away from it (a shorter baseline rather than the
    tail's points) took the BR corner from 2.26 to 0.19 px (v from -7 % to +1 %), and the
    calibration's uncertainty, larger on a short baseline, reaches v's error. A pile that
    leaves less than MIN_FLOOR_FRACTION of the floor clear: its bottom corners are
    inferred (tests/calibrate/test_hidden.py), within their stated errors."""
    from pilevision.fit.flank import fit_profile
    from pilevision.profile.surface import extract_profile

    r = render(Scene(x_p_cm=26.0), Camera(width=1280, height=720), seed=0)
    cal = find_cell(r.image, response="srgb")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert err.max() < 0.4, f"corner errors {err} px"
    fit = fit_profile(extract_profile(r.image, cal, response="srgb"), flank="toward",
                      gamma_per_s=23.0)
    assert abs(fit.v_cm_s - 11.5) < max(3 * fit.v_err_cm_s, 0.02 * 11.5)
    big = render(Scene(x_p_cm=22.5, h_m_cm=18.0), Camera(width=1280, height=720), seed=0)
    cal = find_cell(big.image, response="srgb")        # the bottom corners inferred
    assert cal.corners_inferred == (False, False, True, True)
    d = cal.corners_px - big.truth.corners_px
    assert np.all(np.abs(d) < 2 * cal.corners_err_px + 0.05), (d, cal.corners_err_px)


def test_a_frame_nearly_as_bright_as_the_backlight_is_not_taken_for_the_cell():
    """A translucent (or overexposed) frame: the dark-to-bright step at the cell's inner
    edge is weak and the frame's outer edge was taken instead (px/cm 17 % high, no
    error). Its aspect gives it away: refused, saying why."""
    from pilevision.io.response import decode, encode

    r = render(Scene(), Camera(width=1280, height=720), seed=0)
    t = r.truth
    rows, cols = r.image.shape[:2]
    vv, uu = np.mgrid[0:rows, 0:cols].astype(float)
    Hi = np.linalg.inv(np.asarray(t.H_cm2px, float))
    w = Hi[2, 0] * uu + Hi[2, 1] * vv + Hi[2, 2]
    x = (Hi[0, 0] * uu + Hi[0, 1] * vv + Hi[0, 2]) / w
    h = (Hi[1, 0] * uu + Hi[1, 1] * vv + Hi[1, 2]) / w
    frame = ((x > -2.5) & (x < 47.5) & (h > -2.5) & (h < 24.5)
             & ~((x >= 0) & (x <= 45) & (h >= 0) & (h <= 22)))
    lin = decode(r.image / 255.0, "srgb")
    lin[frame] = np.maximum(lin[frame], 0.45)
    img = np.round(encode(lin, "srgb") * 255).astype(np.uint8)
    with pytest.raises(CalibrationError, match="aspect"):
        find_cell(img, response="srgb")
    cal = find_cell(r.image, response="srgb")          # the same scene with a dark frame
    assert np.hypot(*(cal.corners_px - t.corners_px).T).max() < 0.2


def test_compiled_homography_gives_the_same_floats_as_numpy():
    """Long 1-D arrays go through the compiled pass; it must give numpy's floats, bit for
    bit (the profile's x and h are compared across executors to the last digit)."""
    from pilevision.calibrate import apply_h as _apply_h
    rng = np.random.default_rng(2)
    for _ in range(20):
        H = rng.normal(size=(3, 3))
        H[2] = [rng.normal() * 1e-3, rng.normal() * 1e-3, 1.0 + 0.1 * rng.normal()]
        x, y = rng.uniform(0, 2000, 500), rng.uniform(0, 1100, 500)
        (a, b, c), (d, e, f), (g, h, i) = H.tolist()
        w = g * x + h * y + i
        X, Y = _apply_h(H, x, y)
        np.testing.assert_array_equal(X, (a * x + b * y + c) / w)
        np.testing.assert_array_equal(Y, (d * x + e * y + f) / w)
        X2, Y2 = _apply_h(H, x[:, None], y[:, None])      # 2-D: the numpy path
        np.testing.assert_array_equal(X2[:, 0], X)


def _distorted(k1, scene, camera, seed):
    """A render seen through a lens with radial distortion: the linear image resampled at
    (1 + k1 rho^2) times each pixel's offset from the centre (rho: over the half-diagonal),
    before the optics' blur and the noise."""
    import cv2

    def warp(lin):
        h, w = lin.shape[:2]
        cx, cy = (w - 1) / 2, (h - 1) / 2
        R = math.hypot(cx, cy)
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        xd, yd = (u - cx) / R, (v - cy) / R
        g = 1 + k1 * (xd ** 2 + yd ** 2)
        return cv2.remap(lin, (xd * g * R + cx).astype(np.float32),
                         (yd * g * R + cy).astype(np.float32), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    return render_through(warp, scene, camera, seed)


@pytest.mark.parametrize("k1", [0.005, -0.005])
def test_lens_distortion_is_measured_from_the_edges_and_corrected(k1):
    """Radial distortion of 0.5 % of the half-diagonal at the image's corners (an ordinary
    lens) bows the cell's straight edges (0.5 px here) and put v 2 % off, 4-6 of its
    errors, unflagged. The calibration now finds k1 from the bow (the edges are plumb
    lines) and maps through it: corners and v as without the lens, said on the frame. An
    undistorted render gets k1 = 0 and no such flag."""
    from pilevision.pipeline import analyze_image
    sc = Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=10, x_p_cm=6,
               h_m_cm=14)
    cam = Camera(width=960, height=540)
    r = _distorted(k1, sc, cam, 1)
    bent = analyze_image(r.image, material="sand", response="srgb")
    cal = bent.calibration
    assert 0.35 < cal.bow_px < 0.9 and cal.bow_after_px < 0.1
    assert cal.k1 == pytest.approx(k1, rel=0.15)
    assert np.abs(cal.corners_px - r.truth.corners_px).max() < 0.3
    assert abs(bent.fit.v_cm_s / 10.0 - 1) < 0.008 and abs(bent.fit.angle_deg - 39) < 0.02
    assert any(f.startswith("lens distortion corrected") for f in bent.flags)
    from pilevision.tables import FLAG_SEPARATOR
    assert not any(FLAG_SEPARATOR in f for f in bent.flags)
    assert not any(f.startswith("cell edges bow") for f in bent.flags)
    straight = analyze_image(render(sc, cam, seed=1).image, material="sand", response="srgb")
    assert straight.calibration.k1 == 0.0 and straight.calibration.bow_px < 0.1
    assert not any("bow" in f or "lens" in f for f in straight.flags)
    back = type(cal).from_json(cal.to_json())
    assert (back.k1, back.bow_px, back.bow_after_px) == (cal.k1, cal.bow_px, cal.bow_after_px)
    # the two mappings invert each other through the lens
    x, h = np.linspace(0, 45, 50), np.linspace(0, 22, 50)
    u, v = cal.cm_to_px(x, h)
    x2, h2 = cal.px_to_cm(u, v)
    np.testing.assert_allclose(np.r_[x2, h2], np.r_[x, h], atol=1e-9)
    assert np.abs(np.array(cal.cm_to_px(0.0, 22.0)) - cal.corners_image_px[0]).max() < 1e-9


@pytest.mark.parametrize("k1", [0.06, -0.045])
def test_a_strong_lens_distortion_is_corrected_with_the_curved_outline(k1):
    """Under a strong distortion the cell's edges bow by several px: the segmentation's
    interior and the working crop follow the curved outline (a straight polygon through
    the corners cut off the bowed floor: v +3.5 % at k1 = 0.06; the crop from the
    undistorted corners missed the image's corners at -0.05, which also raised a false
    banded-backlight flag)."""
    from pilevision.pipeline import analyze_image
    from pilevision.tables import FLAG_SEPARATOR
    sc = Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=10, x_p_cm=6,
               h_m_cm=14)
    r = _distorted(k1, sc, Camera(width=960, height=540), 1)
    res = analyze_image(r.image, material="sand", response="srgb")
    cal = res.calibration
    assert cal.k1 == pytest.approx(k1, rel=0.03)
    assert abs(res.fit.v_cm_s / 10.0 - 1) < 0.008
    assert not any("banded" in f or "strong lens" in f for f in res.flags)
    assert not any(FLAG_SEPARATOR in f for f in res.flags)
    u0, v0, u1, v1 = cal.bbox_px()
    o = cal.outline_image_px
    assert u0 <= o[:, 0].min() and o[:, 0].max() < u1 and v0 <= o[:, 1].min()


@pytest.mark.parametrize("seed, k1", [(3, -0.03), (2, -0.03), (3, 0.03)])
def test_k1_is_estimated_from_the_whole_of_each_bowed_edge(seed, k1):
    """The plumb-line estimate of k1 sees each edge's points as a straight line through
    the bowed edge kept them (its 3-sigma trimming drops the bow's ends): k1 came out
    1.9-3.0 % small at a bow of 3 px (v up to 0.9 % low). Estimated again once the edges
    are straightened, it is within 1 %."""
    rng = np.random.default_rng(seed)
    sc = Scene(material="sand", angle_deg=39, gamma_per_s=20,
               v_cm_s=float(rng.uniform(6, 14)), x_p_cm=float(rng.uniform(4, 8)),
               h_m_cm=float(rng.uniform(9, 15)))
    cal = find_cell(_distorted(k1, sc, Camera(width=960, height=540), seed).image,
                    response="srgb")
    assert cal.bow_px > 2.5
    assert abs(cal.k1 / k1 - 1) < 0.01


def test_a_bow_left_uncorrected_is_flagged():
    """A calibration whose edges bow by more than BOW_FLAG_PX with nothing corrected (a
    JSON from elsewhere, a bow the lens model did not take away) is flagged per frame."""
    import dataclasses

    from pilevision.calibrate.calibration import BOW_FLAG_PX
    from pilevision.pipeline import analyze_image
    r = _render("640x360-glass-glare")
    cal = find_cell(r.image, response="srgb")
    bowed = dataclasses.replace(cal, bow_px=BOW_FLAG_PX + 0.2, H_cm2px=cal.H_cm2px)
    res = analyze_image(r.image, calibration=bowed, material="glass", response="srgb")
    assert any(f.startswith("cell edges bow by 0.50 px") for f in res.flags)
    from pilevision.tables import FLAG_SEPARATOR
    assert not any(FLAG_SEPARATOR in f for f in res.flags)
    res = analyze_image(r.image, calibration=cal, material="glass", response="srgb")
    assert not any("bow" in f for f in res.flags)
