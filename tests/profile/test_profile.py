"""Surface profile and segmentation against synth truth, and bad input.

Tolerances (issue 3): on 1920x1080 renders with the default camera, |h error| median
<= 0.25 px and 95th percentile <= 0.7 px over the measured surface, asserted in cm with the
true scale; noise-free PNG median <= 0.1 px; h_m within 1 mm with the stream present,
x_p within 3 mm. Other resolutions, materials and cameras are held to the same numbers.
"""

import functools

import cv2
import numpy as np
import pytest

from pilevision.calibrate.calibration import find_cell, from_corners
from pilevision.errors import CalibrationError, SegmentationError
from pilevision.io.images import to_linear
from pilevision.profile.segment import segment_pile
from pilevision.profile.surface import FLAG_NO_PILE, FLAG_TAIL_CUT, Profile, extract_profile
from pilevision.synth import Camera, Scene, render

CASES = {
    "1080p-default": (Scene(), Camera()),
    "1080p-png-noise-free": (Scene(), Camera(fmt="png", photons=0, noise=0.0,
                                             response="linear")),
    "720p-sand-grey-rot-3": (Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0,
                                   v_cm_s=10.0),
                             Camera(width=1280, height=720, rotation_deg=-3.0,
                                    keystone=(0.05, 0.03), colour=False, gradient=0.5)),
    "720p-pmma-16bit-linear": (Scene(material="pmma", angle_deg=37.0, h_m_cm=10.0,
                                     x_p_cm=6.0),
                               Camera(width=1280, height=720, rotation_deg=2.5, fmt="png",
                                      bit_depth=16, colour=False, response="linear",
                                      gradient=0.4)),
    "720p-glass-wedge-glare-nostream": (Scene(material="glass", angle_deg=30.0,
                                              model="wedge", h_m_cm=12.0, stream=False,
                                              glare=True),
                                        Camera(width=1280, height=720, keystone=(-0.04, 0.02),
                                               rotation_deg=0.5)),
    "4k-sugar": (Scene(material="sugar", h_m_cm=13.0, x_p_cm=5.0),
                 Camera(width=3840, height=2160, rotation_deg=-1.0)),
}


@functools.cache
def _render(name):
    scene, camera = CASES[name]
    return render(scene, camera, seed=11)


@functools.cache
def _measured(name):
    r = _render(name)
    resp = r.truth.camera["response"]
    cal = find_cell(r.image, response=resp)
    return cal, extract_profile(r.image, cal, response=resp)


def _h_error_px(r, prof):
    t = r.truth
    err_cm = prof.h_cm[prof.valid] - t.h_at(prof.x_cm[prof.valid])
    return np.abs(err_cm), 1.0 / t.px_per_cm  # |error| in cm, and cm per px


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n == "4k-sugar" else n
                                  for n in CASES])
def test_profile_matches_truth(name):
    r = _render(name)
    cal, prof = _measured(name)
    assert np.hypot(*(cal.corners_px - r.truth.corners_px).T)[:3].max() < 0.5
    err, cm_per_px = _h_error_px(r, prof)
    # most of the surface is measured (the stream and a few grains hide a little)
    x_true = r.truth.profile_x_cm
    assert prof.valid.sum() > 0.85 * prof.x_cm.size
    assert prof.x_cm.min() < 0.2 and prof.x_cm.max() > x_true.max() - 0.2
    med = 0.1 if "noise-free" in name else 0.25
    assert np.median(err) <= med * cm_per_px, f"median {np.median(err) / cm_per_px:.3f} px"
    assert np.percentile(err, 95) <= 0.7 * cm_per_px, \
        f"p95 {np.percentile(err, 95) / cm_per_px:.3f} px"
    assert abs(prof.h_m_cm - r.truth.h_m_cm) <= 0.1
    assert abs(prof.x_peak_cm - r.truth.x_p_cm) <= 0.3
    assert prof.away == 1
    assert np.all(np.diff(prof.x_cm) >= 0)
    assert np.all(np.isnan(prof.h_cm[~prof.valid])) and np.all(prof.quality[~prof.valid] == 0)


def test_stream_columns_are_dropped_not_guessed():
    r = _render("1080p-default")
    _, prof = _measured("1080p-default")
    t = r.truth
    hidden = np.abs(prof.x_cm - t.x_p_cm) < 0.5 * t.scene["stream_width_cm"]
    assert hidden.any() and not prof.valid[hidden].any()
    assert any("stream" in f for f in prof.flags)


def test_flanks_foot_and_frame():
    r = _render("1080p-default")
    _, prof = _measured("1080p-default")
    xa, ha = prof.flank("away")
    xt, ht = prof.flank("toward")
    assert np.all(xa > prof.x_peak_cm) and np.all(np.diff(xa) > 0)
    assert np.all(xt < prof.x_peak_cm) and np.all(np.diff(xt) < 0)
    # the foot: where the true surface has fallen to about half a pixel
    half_px = 0.5 / r.truth.px_per_cm
    x = r.truth.profile_x_cm
    x_true_foot = x[(x > r.truth.x_p_cm) & (r.truth.profile_h_cm <= half_px)][0]
    assert abs(prof.foot_x_cm - x_true_foot) < 1.0
    assert 0 < prof.noise_cm < 0.2 / r.truth.px_per_cm * 10
    df = prof.to_frame()
    assert list(df.columns) == ["x_cm", "h_cm", "quality", "valid", "on_floor"]
    # points flagged on the floor: where the true surface is within ~1.5 px of the floor
    x_floor = df.loc[df["on_floor"], "x_cm"].to_numpy()
    assert x_floor.size and np.all(r.truth.h_at(x_floor) * r.truth.px_per_cm < 2.0)
    xa_all, _ = prof.flank("away", floor=True)
    assert xa_all.size > xa.size and np.isin(x_floor, xa_all).all()
    assert len(df) == prof.x_cm.size
    assert isinstance(prof, Profile) and prof.calibration is not None


def test_srgb_response_matters():
    """Reading an sRGB JPEG as linear moves the edge; the response setting undoes it."""
    r = _render("720p-sand-grey-rot-3")
    cal, good = _measured("720p-sand-grey-rot-3")
    wrong = extract_profile(r.image, cal, response="linear")
    e_good, cpp = _h_error_px(r, good)
    e_wrong, _ = _h_error_px(r, wrong)
    assert np.median(e_wrong) > 2 * np.median(e_good)


def test_segmentation_mask_matches_truth():
    r = _render("720p-sand-grey-rot-3")
    cal, _ = _measured("720p-sand-grey-rot-3")
    seg = segment_pile(to_linear(r.image, "srgb"), cal)
    full = seg.full_mask(r.image.shape)
    # true pile mask at full resolution from the truth
    vv, uu = np.mgrid[0:r.image.shape[0], 0:r.image.shape[1]]
    x, h = cal.px_to_cm(uu.astype(float), vv.astype(float))
    inside = (x > 0) & (x < 45) & (h > 0) & (h < 22)
    truth = inside & (h < r.truth.h_at(np.clip(x, 0, 45)))
    disagree = (full != truth) & inside
    # working pixels are ~1.7 mm: away from the stream, mistakes lie within 2 working px
    # of the true boundary (which includes the cell walls and the floor)
    t8 = truth.astype(np.uint8)
    dist = np.minimum(np.where(truth, cv2.distanceTransform(t8, cv2.DIST_L2, 3),
                               cv2.distanceTransform(1 - t8, cv2.DIST_L2, 3)),
                      cv2.distanceTransform(inside.astype(np.uint8), cv2.DIST_L2, 3))
    far = disagree & (dist > 2 * seg.step_px) & (np.abs(x - r.truth.x_p_cm) > 0.6)
    assert far.sum() == 0, f"{far.sum()} px misclassified far from the boundary"
    assert disagree.sum() < 0.02 * inside.sum()
    assert not full[inside & (h > r.truth.h_m_cm + 0.5)].any()  # no stream, grains, funnel
    assert 0 < seg.pile_level < 0.2 * seg.backlight_level


def test_pile_reaching_the_right_wall_is_flagged():
    r = render(Scene(material="sand", model="wedge", angle_deg=20.0, h_m_cm=18.0,
                     x_p_cm=4.0), Camera(width=960, height=540), seed=2)
    cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
    prof = extract_profile(r.image, cal, response="srgb")
    assert FLAG_TAIL_CUT in prof.flags and np.isnan(prof.foot_x_cm)
    assert abs(prof.h_m_cm - 18.0) < 0.2


def _empty_cell_image():
    r = _render("720p-glass-wedge-glare-nostream")
    img = r.image.copy()
    cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
    u, v = cal.cm_to_px(np.array([30.0]), np.array([10.0]))
    lit = img[int(v[0]), int(u[0])].copy()
    vv, uu = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    x, h = cal.px_to_cm(uu.astype(float), vv.astype(float))
    img[(x > -0.05) & (x < 45.05) & (h > -0.05) & (h < 22.05)] = lit
    return img, cal


def test_all_white_cell_gives_no_pile_flag():
    img, cal = _empty_cell_image()
    prof = extract_profile(img, cal, response="srgb")
    assert FLAG_NO_PILE in prof.flags
    assert np.isnan(prof.h_m_cm) and prof.valid.sum() == 0


def test_all_black_frame_fails_clearly():
    _, cal = _empty_cell_image()
    img = np.zeros((720, 1280, 3), np.uint8)
    with pytest.raises(SegmentationError, match="no backlight") as e:
        extract_profile(img, cal, response="srgb", source="dark.jpg")
    assert "dark.jpg" in str(e.value)


def test_wrong_size_image_and_bad_arguments():
    _, cal = _empty_cell_image()
    with pytest.raises(CalibrationError, match="1280x720"):
        extract_profile(np.zeros((360, 640), np.uint8), cal, source="small.png")
    with pytest.raises(ValueError, match="response"):
        extract_profile(np.zeros((720, 1280), np.uint8), cal, response="sRGBish")
    with pytest.raises(ValueError, match="calibration"):
        extract_profile(np.zeros((720, 1280), np.uint8), None)


def test_thin_layer_on_the_floor_is_not_biased():
    """Where the tail is 1.5-8 px thick the band around the edge reaches the frame below
    the floor; the pile level must not be taken from the frame (that lifted the edge by
    0.15-0.2 px and v by 2-6 %)."""
    for cam in (Camera(width=960, height=540),
                Camera(photons=0, noise=0, response="linear", fmt="png", bit_depth=16,
                       colour=False)):
        r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=10,
                         h_m_cm=6), cam, seed=3)
        cal = find_cell(r.image, response=cam.response)
        prof = extract_profile(r.image, cal, response=cam.response)
        t = r.truth
        ok = prof.valid & (prof.x_cm > t.x_p_cm + 0.3)
        h_true_px = t.h_at(prof.x_cm[ok]) * t.px_per_cm
        err_px = (prof.h_cm[ok] - t.h_at(prof.x_cm[ok])) * t.px_per_cm
        thin = (h_true_px > 1.5) & (h_true_px < 8)
        assert thin.sum() >= 20
        assert abs(err_px[thin].mean()) < 0.08, err_px[thin].mean()


def test_peak_found_when_the_stream_hides_a_wide_gap():
    """At 640x360 the stream and its airborne grains hide ~1.3 cm around the apex; the
    peak still comes from the two flanks (it came out 4 mm low before the window grew)."""
    scene = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, v_cm_s=8.1,
                  h_m_cm=15.81)
    r = render(scene, Camera(width=640, height=360), seed=3)
    cal = find_cell(r.image, response="srgb")
    prof = extract_profile(r.image, cal, response="srgb")
    gap = ~prof.valid & (np.abs(prof.x_cm - scene.x_p_cm) < 1.0)
    assert gap.sum() * np.median(np.diff(prof.x_cm)) > 0.6        # a wide hidden stretch
    assert abs(prof.h_m_cm - scene.h_m_cm) <= 0.1
    assert abs(prof.x_peak_cm - scene.x_p_cm) <= 0.3
    assert not any("only one flank" in f for f in prof.flags)


def _profile_of(scene, width, height, seed):
    """The profile of a render, its cell found (sRGB camera)."""
    r = render(scene, Camera(width=width, height=height), seed=seed)
    return extract_profile(r.image, find_cell(r.image, response="srgb"), response="srgb")


@pytest.mark.parametrize("seed", [2, 9])
def test_peak_found_across_a_gap_wider_than_the_window(seed):
    """200 airborne grains at 640x360 hide 3-4 cm around the apex, more than the widest
    window centred on the highest point reaches: h_m was that point, 10-16 mm low (4 of 12
    seeds, flagged only 'one flank'). The flanks' lines next to the gap's ends, intersected,
    put it within 0.2 mm, flagged as extrapolated."""
    scene = Scene(airborne_grains=200)
    prof = _profile_of(scene, 640, 360, seed)
    assert abs(prof.h_m_cm - scene.h_m_cm) <= 0.02
    assert abs(prof.x_peak_cm - scene.x_p_cm) <= 0.1
    assert any("peak hidden over" in f for f in prof.flags)
    assert not any("only one flank" in f for f in prof.flags)


@pytest.mark.parametrize("n", [1, 3, 8, 9, 200, 1700])
def test_box_nanmean_equals_its_direct_definition(n):
    """The smoother of the profile levels equals the plain windowed mean."""
    from pilevision.profile._kernels import box_nanmean
    rng = np.random.default_rng(n)
    a = rng.normal(size=n)
    a[rng.random(n) < 0.3] = np.nan
    for size in (1, 4, 9):
        h = size // 2
        ref = np.full(n, np.nan)
        for i in range(n):
            w = a[max(0, i - h):i + h + 1]
            w = w[np.isfinite(w)]
            if w.size:
                ref[i] = w.mean()
        np.testing.assert_allclose(box_nanmean(a, h), ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("deg", [2, 3])
def test_backlight_normal_equations_equal_the_design_matrix_fit(deg):
    """The separable assembly of the backlight fit gives the plain least-squares answer
    (degree 3, the segmentation's, has its own evaluation loop)."""
    from pilevision.profile.backlight import _block_basis, _fit_backlight
    rng = np.random.default_rng(3)
    rows, cols = 60, 110
    yy, xx = np.mgrid[0:rows, 0:cols] / 50.0
    img = (0.8 + 0.1 * xx - 0.05 * yy * yy + 0.02 * xx * yy).astype(np.float32)
    img += rng.normal(0, 0.01, img.shape).astype(np.float32)
    use = np.ones((rows, cols), bool)
    use[35:, 20:70] = False                          # a pile hides part of the cell
    got = _fit_backlight(img, use, deg=deg)
    b = 5
    rb, cb = rows // b, cols // b
    w = use[:rb * b, :cb * b].reshape(rb, b, cb, b).mean(axis=(1, 3))
    v = (img * use)[:rb * b, :cb * b].reshape(rb, b, cb, b).mean(axis=(1, 3))
    ok = w > 0.8
    ri, ci = np.nonzero(ok)
    py, px = _block_basis(rows, cols, b, deg)
    A = (py[ri][:, :, None] * px[ci][:, None, :]).reshape(ri.size, -1)
    coef = np.linalg.lstsq(A, v[ok] / w[ok], rcond=None)[0].reshape(deg + 1, deg + 1)
    ty, tx = np.linspace(-1, 1, rows), np.linspace(-1, 1, cols)
    by, bx = (np.stack([t ** k for k in range(deg + 1)], 1) for t in (ty, tx))
    ref = by @ coef @ bx.T
    np.testing.assert_allclose(got, ref, rtol=2e-5)
    assert np.abs(got - img).max() < 0.05             # and it is the backlight


def test_otsu_threshold_equals_opencvs():
    """The segmentation's compiled threshold is cv2's Otsu threshold of the interior's
    every third pixel on an 8-bit scale up to 1.5 (150 random cases, bimodal and uniform,
    the interior full or with holes)."""
    import cv2

    from pilevision.profile._segment_kernels import otsu_threshold
    rng = np.random.default_rng(0)
    for k in range(150):
        rows, cols = (int(v) for v in rng.integers(12, 160, 2))
        if k % 3:
            norm = rng.uniform(0, 1.7, (rows, cols))
        else:
            pile = rng.random((rows, cols)) < 0.4
            norm = np.where(pile, rng.normal(0.1, 0.05, pile.shape),
                            rng.normal(1.0, 0.08, pile.shape))
        norm = norm.astype(np.float32)
        inner = np.ones((rows, cols), bool) if k % 5 == 0 else rng.random((rows, cols)) < 0.9
        sub = np.clip(norm[::3, ::3][inner[::3, ::3]] * (255.0 / 1.5), 0, 255)
        t, _ = cv2.threshold(sub.astype(np.uint8).reshape(-1, 1), 0, 255,
                             cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        thr = float(np.clip((t + 0.5) * 1.5 / 255.0, 0.2, 0.8))
        assert otsu_threshold(norm, inner, 3, 1.5, 0.2, 0.8) == thr, k


@pytest.mark.parametrize("seed", [4, 7])
def test_a_cloud_of_grains_on_the_flank_is_not_the_surface(seed):
    """200 airborne grains at 640x360: a cloud resting on the upper flank (no lit pixel
    between it and the pile) was traced as the surface, 6-17 mm high, and taken for the
    peak: h_m 13 mm low, x_p 2 cm off. It is lighter than the packed pile (contrast 0.4-0.8
    of the surface's): dropped, h_m within 0.1 mm."""
    scene = Scene(airborne_grains=200)
    r = render(scene, Camera(width=640, height=360), seed=seed)
    prof = extract_profile(r.image, find_cell(r.image, response="srgb"), response="srgb")
    ok = prof.valid
    assert np.max(prof.h_cm[ok] - r.truth.h_at(prof.x_cm[ok])) < 0.05     # grains: 0.6-1.7
    assert abs(prof.h_m_cm - scene.h_m_cm) <= 0.01
    assert abs(prof.x_peak_cm - scene.x_p_cm) <= 0.05


@pytest.mark.parametrize("seed", [1, 3])
def test_peak_under_a_wide_stream_at_the_wall(seed):
    """A 1.5 cm stream at x_p = 1.5 cm hides the wall-side flank: h_m was the highest
    measured point, 7-12 mm low (flagged 'one flank'). The pile peaks where the grains
    land: x_p at the stream's middle, h_m the visible flank's line there, within 2 mm."""
    scene = Scene(x_p_cm=1.5, stream_width_cm=1.5)
    prof = _profile_of(scene, 1280, 720, seed)
    assert abs(prof.h_m_cm - scene.h_m_cm) <= 0.2
    assert abs(prof.x_peak_cm - scene.x_p_cm) <= 0.3
    assert any("stream's middle" in f for f in prof.flags)
    assert not any("only one flank" in f or "intersection" in f for f in prof.flags)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("response", ["srgb", "linear", 2.2])
def test_band_gather_equals_take_then_linearise(dtype, response):
    """The compiled band of a grey frame is exactly np.take of the band's pixels through
    the linearising table (the path colour and float images still take)."""
    from pilevision.io.images import _lut
    from pilevision.profile._kernels import band_gather
    from pilevision.profile.surface import _linearise
    rng = np.random.default_rng(5)
    bits = 8 * np.dtype(dtype).itemsize
    img = rng.integers(0, 2 ** bits, (120, 300)).astype(dtype)
    w = 9
    u = np.arange(3, 290)
    base = rng.integers(w, 120 - w, u.size)
    idx = ((base - w) * 300 + u)[:, None] + (np.arange(2 * w + 1) * 300)[None, :]
    want = _linearise(np.take(img.reshape(-1), idx, axis=0), response)
    got = band_gather(img, base, u, w, _lut(response, bits))
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, want)


def _banded(amplitude, period_px, scene, camera, seed):
    """A render under a backlight banded along its rows (a PWM-dimmed LED panel filmed with
    a rolling shutter): linear light times 1 + A sin(2 pi row / period), before the blur
    and the noise."""
    from support import render_through

    def bands(lin):
        t = np.arange(lin.shape[0], dtype=np.float32)
        return lin * (1 + amplitude * np.sin(2 * np.pi * t / period_px))[:, None, None]

    return render_through(bands, scene, camera, seed)


@pytest.mark.parametrize("amplitude, period", [(0.05, 20), (0.2, 300)])
def test_a_backlight_banded_along_its_rows_is_flagged(amplitude, period):
    """Bands of 5 % every 20 px, or 20 % every 300 px, move the edges with them (v 2-9 %
    low on the audit's renders) and nothing said so. The row means of the lit cell over
    the smooth backlight model now show them (and not a strong smooth vignetting, which
    the column means show as much)."""
    from pilevision.pipeline import analyze_image
    from pilevision.profile.segment import FLAG_BANDS
    sc = Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=10, x_p_cm=6,
               h_m_cm=14)
    cam = Camera(width=960, height=540)
    res = analyze_image(_banded(amplitude, period, sc, cam, 1).image, material="sand",
                        response="srgb")
    assert any(f.startswith(FLAG_BANDS) for f in res.flags)
    from pilevision.tables import FLAG_SEPARATOR
    assert not any(FLAG_SEPARATOR in f for f in res.flags)
    for camera in (cam, Camera(width=960, height=540, gradient=0.6, vignetting=0.6,
                               photons=300.0)):
        clean = analyze_image(render(sc, camera, seed=1).image, material="sand",
                              response="srgb")
        assert not any(f.startswith(FLAG_BANDS) for f in clean.flags)


@pytest.mark.parametrize("rotation", [180.0, 178.0])
def test_an_upside_down_image_says_so(rotation):
    """An image upside down (not turned upright) showed the pile hanging from the top,
    and the frame failed with "the cell looks empty" alone, which misleads."""
    from pilevision.pipeline import analyze_image
    r = render(Scene(material="sand", angle_deg=39, x_p_cm=6, h_m_cm=14),
               Camera(width=960, height=540, rotation_deg=rotation), seed=1)
    res = analyze_image(r.image, material="sand", response="srgb")
    assert not res.ok and "upside down" in res.message


@pytest.mark.parametrize("step", [2, 3, 5, 6, 9])
def test_working_image_of_8_bit_grey_equals_opencvs_resize(step):
    """The compiled 8-bit working image is OpenCV's INTER_LINEAR reduction, then the tone
    curve's table, to the bit (on a strided crop, as the profile passes it)."""
    import cv2

    from pilevision.io.images import _lut
    from pilevision.profile._kernels import working_grey8
    rng = np.random.default_rng(step)
    img = np.clip(rng.normal(120, 70, (40 * step + 7, 61 * step + 5)), 0, 255).astype(np.uint8)
    crop = img[3:3 + 37 * step, 2:2 + 58 * step]
    ref = cv2.resize(crop, (58, 37), interpolation=cv2.INTER_LINEAR)
    lut = _lut("srgb", 8)
    np.testing.assert_array_equal(working_grey8(crop, step, lut), lut[ref])


def test_nan_pixels_of_a_float_image_are_left_out():
    """Dead pixels marked NaN in a float (linear) image, in the lit cell and in the pile:
    the backlight, the levels and the medians leave them out (before, one NaN in the lit
    cell failed the frame with "too few lit pixels"; one in a band made every column
    invalid), and the surface away from them is measured as without them."""
    from pilevision.io.images import to_linear
    r = _render("720p-sand-grey-rot-3")
    cal = find_cell(r.image, response=r.truth.camera["response"])
    lin = np.ascontiguousarray(to_linear(r.image, r.truth.camera["response"]), np.float32)
    if lin.ndim == 3:
        lin = np.ascontiguousarray(lin.mean(axis=2), np.float32)
    ref = extract_profile(lin, cal, response="linear")
    bad = lin.copy()
    u, v = cal.cm_to_px(np.array([35.0, ref.x_peak_cm]), np.array([15.0, ref.h_m_cm / 3]))
    for uu, vv in zip(u.astype(int), v.astype(int)):       # one in the cell, one in the pile
        bad[vv - 20:vv + 20, uu - 20:uu + 20] = np.nan
    segs = []
    prof = extract_profile(bad, cal, response="linear", segmentation_out=segs)
    assert np.isfinite(segs[0].pile_level) and np.isfinite(segs[0].backlight_level)
    assert prof.valid.sum() >= ref.valid.sum() - 40   # (bands through the patch: unmeasured)
    # away from the pile's patch the surface is as without it (next to it the coarse
    # segmentation takes the patch for lit: not measured there, or off by ~1 mm)
    far = prof.valid & ref.valid & (np.abs(prof.x_cm - ref.x_peak_cm) > 1.5)
    assert far.sum() > 0.8 * ref.valid.sum()
    assert np.max(np.abs(prof.h_cm[far] - ref.h_cm[far])) < 0.02
