"""analyze_image: the pure per-frame function, on arrays, against synth truth."""

import math
import re

import numpy as np
import pytest

from pilevision.pipeline import ROW_COLUMNS, analyze_frame_row, analyze_image
from pilevision.synth import Camera, Scene, render
from pilevision.tables import FRAME_COLUMNS


@pytest.fixture(scope="module")
def sand():
    return render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0, h_m_cm=12),
                  Camera(width=1280, height=720, rotation_deg=-2.0), seed=21)


def test_array_in_result_out(sand):
    t = sand.truth
    res = analyze_image(sand.image, material="sand", response="srgb",
                        funnel_outlet_cm=23.0)
    assert res.ok, res.message
    row = res.to_row()
    assert tuple(row) == ROW_COLUMNS
    assert set(ROW_COLUMNS) | {"source", "frame", "time_s", "u_cm_s", "u_over_v"} \
        == set(FRAME_COLUMNS)
    assert abs(row["v_cm_s"] - 9.0) < 0.03 * 9.0
    assert abs(row["angle_deg"] - 39.0) < 0.3
    assert abs(row["h_m_cm"] - 12.0) < 0.1
    assert row["H_cm"] == pytest.approx(23.0 - row["h_m_cm"])
    assert res.funnel_outlet_assumed is False
    assert abs(row["px_per_cm"] - t.px_per_cm) < 0.005 * t.px_per_cm
    assert set(res.timings_s) >= {"decode", "calibrate", "profile", "fit"}
    s = res.summary()
    assert s["gamma_per_s"] == 20.0 and s["fit"]["model"] == "bcre"


def test_calibration_reuse_gives_same_answer(sand):
    first = analyze_image(sand.image, material="sand", response="srgb")
    again = analyze_image(sand.image, material="sand", response="srgb",
                          calibration=first.calibration)
    assert again.to_row()["v_cm_s"] == pytest.approx(first.to_row()["v_cm_s"], rel=1e-9)


def test_frame_row_carries_decimated_profile(sand):
    out = analyze_frame_row(sand.image, None, material="sand", response="srgb")
    prof = out["profile"]
    assert prof.shape[1] == 3 and 100 <= len(prof) <= 400
    fitted = np.isfinite(prof[:, 2])
    assert not fitted[prof[:, 0] < sand.truth.x_p_cm - 0.1].any()  # only the fitted flank
    assert fitted.sum() > 0.5 * len(prof)
    err = prof[fitted, 2] - sand.truth.h_at(prof[fitted, 0])
    assert np.median(np.abs(err)) < 0.02  # the fitted curve lies on the true surface
    from pilevision.batch.sinks import on_grid
    assert on_grid(prof)          # profiles.csv writes it with six decimals, exactly


@pytest.mark.parametrize("kw, match", [
    (dict(model="cone"), "model"), (dict(flank="up"), "flank"),
    (dict(gamma_per_s=-1.0), "gamma"), (dict(angle_deg=95.0), "angle_deg"),
])
def test_invalid_arguments_raise(sand, kw, match):
    with pytest.raises(ValueError, match=match):
        analyze_image(sand.image, **kw)


def test_degenerate_data_is_a_failed_result():
    res = analyze_image(np.full((360, 640), 255, np.uint8))
    assert res.status == "failed" and "<array>" in res.message
    row = res.to_row()
    assert math.isnan(row["v_cm_s"]) and row["error"]
    res = analyze_image(np.zeros((0, 0), np.uint8))
    assert res.status == "failed"


def test_reported_v_errors_are_honest_on_images():
    """z = (v - v_true) / v_err over independent renders: errors neither too small (the
    edge residuals are correlated along the contour) nor decoratively large."""
    z = []
    for seed in range(8):
        v_true = 7.0 + 0.5 * seed
        r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=v_true,
                         h_m_cm=10 + 0.4 * seed),
                   Camera(width=960, height=540, rotation_deg=seed - 3.5), seed=100 + seed)
        f = analyze_image(r.image, material="sand", response="srgb").fit
        assert f.success
        z.append((f.v_cm_s - v_true) / f.v_err_cm_s)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.2 < rms < 2.0, z


def test_16_bit_colour_file_is_measured_at_16_bits(tmp_path):
    """A 16-bit linear colour PNG (scientific cameras): read with every bit, measured."""
    from pilevision.io.images import read_image

    r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0, h_m_cm=12),
               Camera(width=1280, height=720, fmt="png", bit_depth=16, colour=True,
                      response="linear"), seed=5)
    p = tmp_path / "pile16.png"
    p.write_bytes(r.encoded)
    img = read_image(p)
    assert img.dtype == np.uint16 and img.ndim == 3
    np.testing.assert_array_equal(img, r.image)
    res = analyze_image(p, material="sand", response="linear")
    assert res.ok, res.message
    assert abs(res.fit.v_cm_s - 9.0) < max(4 * res.fit.v_err_cm_s, 0.01 * 9.0)
    assert abs(res.fit.angle_deg - 39.0) < 0.3


@pytest.fixture(scope="module")
def small_sugar():
    return render(Scene(), Camera(width=640, height=360), seed=0)


@pytest.mark.parametrize("make, match", [
    (lambda im: np.where((np.arange(im.shape[1]) == 300)[:, None], np.nan, im / 255.0),
     "NaN"),
    (lambda im: im.astype(np.float32), r"values in \[0, 1\].*divide by 255"),
    (lambda im: np.zeros((4, 5, 3, 2)), "expected a grey"),
    (lambda im: im > 100, "integers or floats"),
])
def test_unusable_arrays_are_a_failed_read_naming_the_problem(small_sugar, make, match):
    res = analyze_image(make(small_sugar.image), response="srgb", source="cam7")
    assert res.status == "failed" and res.message.startswith("read: cam7:"), res.message
    assert re.search(match, res.message), res.message


def test_single_channel_and_grey_alpha_arrays_are_grey(small_sugar):
    grey = small_sugar.image.mean(axis=2).round().astype(np.uint8)
    ref = analyze_image(grey, response="srgb", gamma_per_s=23.0)
    for arr in (grey[..., None], np.dstack([grey, np.full_like(grey, 255)])):
        res = analyze_image(arr, response="srgb", gamma_per_s=23.0)
        assert res.ok and res.fit.v_cm_s == ref.fit.v_cm_s


def test_no_pile_is_a_failed_profile_not_a_fit_error(small_sugar):
    res = analyze_image(np.ascontiguousarray(small_sugar.image[::-1]), response="srgb")
    assert res.status == "failed" and res.message.startswith("profile:"), res.message
    assert "no pile" in res.message


def test_saturated_backlight_is_flagged(small_sugar):
    """Twice the exposure clips the backlight: the edges move by about a pixel and nothing
    else tells; the frame is flagged (a normal exposure is not)."""
    from pilevision.io.response import decode, encode
    from pilevision.profile.segment import FLAG_SATURATED

    img = small_sugar.image
    over = np.round(encode(np.clip(decode(img / 255.0, "srgb") * 2.0, 0, 1), "srgb") * 255)
    res = analyze_image(over.astype(np.uint8), response="srgb", gamma_per_s=23.0)
    assert any(f.startswith(FLAG_SATURATED) for f in res.flags), res.flags
    normal = analyze_image(img, response="srgb", gamma_per_s=23.0)
    assert not any(f.startswith(FLAG_SATURATED) for f in normal.flags)


def test_an_uncertain_calibration_is_flagged_and_reaches_v_error():
    """The stream right against the left wall: the left wall's edge is found on a few
    noisy points and the bottom-left corner is ~2 px off (stated +-0.66 px). The frame is
    flagged, and the corner uncertainty is in v's error (v stays within it)."""
    r = render(Scene(x_p_cm=0.5), Camera(width=1280, height=720), seed=0)
    res = analyze_image(r.image, response="srgb", gamma_per_s=23.0)
    assert res.ok, res.message
    assert any(f.startswith("calibration uncertain") for f in res.flags), res.flags
    assert abs(res.fit.v_cm_s - 11.5) < 2 * res.fit.v_err_cm_s
    ok = analyze_image(render(Scene(), Camera(width=1280, height=720), seed=0).image,
                       response="srgb", gamma_per_s=23.0)
    assert not any(f.startswith("calibration uncertain") for f in ok.flags)


def test_default_response_suits_8_bit_camera_images_and_16_bit_linear_data(sand):
    """auto: an ordinary camera's 8-bit image is sRGB, 16-bit data linear. Read with the
    wrong curve the sand pile's v is ~1 % low (several sigma); auto gets each right."""
    auto = analyze_image(sand.image, material="sand")
    srgb = analyze_image(sand.image, material="sand", response="srgb")
    wrong = analyze_image(sand.image, material="sand", response="linear")
    assert auto.options["response"] == "srgb" and auto.calibration.response == "srgb"
    assert auto.fit.v_cm_s == srgb.fit.v_cm_s
    assert abs(auto.fit.v_cm_s - 9.0) < 2 * auto.fit.v_err_cm_s
    assert wrong.fit.v_cm_s < 9.0 - 2 * wrong.fit.v_err_cm_s      # what the default was
    r16 = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0,
                       h_m_cm=12),
                 Camera(width=1280, height=720, fmt="png", bit_depth=16, colour=False,
                        response="linear"), seed=22)
    assert r16.image.dtype == np.uint16
    a16 = analyze_image(r16.image, material="sand")
    assert a16.options["response"] == "linear"
    assert abs(a16.fit.v_cm_s - 9.0) < 2 * a16.fit.v_err_cm_s
    with pytest.raises(ValueError, match="response"):
        analyze_image(sand.image, response="srbg")


def test_bt709_response_is_the_video_camera_curve():
    """Video follows Rec. 709: undoing sRGB instead leaves a blurred edge a little high
    (v +0.45 % at 2 px blur here, +0.11-0.19 % with bt709, over two seeds)."""
    from pilevision.io.response import decode, encode
    x = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(decode(encode(x, "bt709"), "bt709", np.float64), x,
                               atol=1e-12)
    lo, hi = encode(np.array([0.0180539, 0.0180541]), "bt709")     # the pieces meet
    assert hi - lo < 1e-6 and lo == pytest.approx(0.0812, abs=1e-4)
    scene = Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0, h_m_cm=12,
                  stream=False)
    r = render(scene, Camera(width=1280, height=720, fmt="png", response="bt709",
                             blur_px=2.0, photons=0, noise=0.0), seed=3)
    right = analyze_image(r.image, material="sand", response="bt709").fit
    srgb = analyze_image(r.image, material="sand", response="srgb").fit
    # bt709: the known +0.15 % of a 2 px blur (benchmarks/accuracy.py --blur); srgb: +0.45 %
    assert abs(right.v_cm_s / 9.0 - 1) < 0.0025
    assert srgb.v_cm_s - right.v_cm_s > 0.002 * 9.0


@pytest.mark.slow
def test_wedge_angle_errors_include_the_calibration():
    """A straight flank (spherical glass, wedge) pins its angle to ~0.0003 deg, but the
    corners' own uncertainty tilts the cell's frame by ~0.001 deg: without it the angle's
    z-scores had rms 3.1 over 12 renders (1.0 with the true corners). Now the fit adds it
    (Calibration.slope_angle_error_deg)."""
    scene = Scene(material="glass-spherical", model="wedge", angle_deg=30.0)
    z, z_true = [], []
    for seed in range(6):
        r = render(scene, Camera(width=1280, height=720), seed=40 + seed)
        f = analyze_image(r.image, material="glass-spherical", response="srgb").fit
        assert f.success and f.model == "wedge"
        z.append((f.angle_deg - 30.0) / f.angle_err_deg)
        cal = r.truth.corners_px
        ft = analyze_image(r.image, material="glass-spherical", response="srgb",
                           corners=cal).fit
        z_true.append((ft.angle_deg - 30.0) / ft.angle_err_deg)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.2 < rms < 1.5, z
    # given corners carry no uncertainty: the statistical error alone, which suits them
    assert float(np.sqrt(np.mean(np.square(z_true)))) < 2.0, z_true


def test_the_fork_servers_warm_up_loads_every_kernel_a_frame_calls(sand):
    """Workers forked after :func:`pilevision._numba.warm` (the process executor's fork
    server runs it) must not load or compile anything at their first frame: the warm-up
    passes the argument types the stages pass, so a frame adds no signature."""
    from pilevision import _numba as K
    from pilevision.batch.sinks import profile_csv_text

    kernels = {n: f for n, f in vars(K).items() if hasattr(f, "signatures")}
    if not kernels:
        pytest.skip("NUMBA_DISABLE_JIT: nothing compiled")
    K.warm()
    before = {n: len(f.signatures) for n, f in kernels.items()}
    grey = np.ascontiguousarray(sand.image.mean(axis=2).round().astype(np.uint8))
    for image, flank in ((sand.image, "away"), (sand.image, "both"), (grey, "away")):
        row = analyze_frame_row(image, flank=flank, material="sand")
        assert row["row"]["status"] == "ok"
        profile_csv_text("x.mp4", 0, row["profile"])       # the batch layer's kernel
    assert {n: len(f.signatures) for n, f in kernels.items()} == before


def test_a_flank_ending_at_the_wall_gets_no_foot_inset():
    """The toward flank of a pile poured 4 cm from the wall meets the wall 11 cm up: it has
    no foot in the cell (its wedge foot is 11 cm beyond the wall, where the inset zoomed
    before, on nothing); the away flank's foot is magnified."""
    import matplotlib
    matplotlib.use("Agg")
    from pilevision.report.overlay import plot_fit_overlay
    r = render(Scene(material="sugar", h_m_cm=15.0, x_p_cm=4.0),
               Camera(width=960, height=540), seed=3)
    for flank, n_insets in (("toward", 0), ("away", 1)):
        res = analyze_image(r.image, material="sugar", response="srgb", flank=flank,
                            model="wedge")
        assert res.ok, res.message
        fig = plot_fit_overlay(r.image, res)
        insets = [a for ax in fig.axes for a in ax.child_axes
                  if a.get_title() == "foot of the flank (zoom)"]
        assert len(insets) == n_insets, flank
        if insets:
            x0, x1 = insets[0].get_xlim()
            assert x0 < r.truth.x_p_cm + 15.0 < x1      # the away flank's wedge foot


def test_a_cell_standing_on_its_side_is_flagged():
    """A camera on its side (image not turned upright): the 45 x 22 cm cell is taller than
    wide in the image, and was silently taken as a 22 x 45 cm cell with the pile on a side
    wall (ok, 64.6 deg for 39, v 183 cm/s, on this render). Said on the frame now; a tall
    cell given as such (--cell-size 22 45) is not flagged."""
    sc = Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=10, x_p_cm=6,
               h_m_cm=14)
    r = render(sc, Camera(width=1280, height=720, rotation_deg=90, fill=0.5), seed=2)
    res = analyze_image(r.image, material="sand", response="srgb", gamma_per_s=20)
    assert (res.calibration.cell_w_cm, res.calibration.cell_h_cm) == (22.0, 45.0)
    assert any("cell taller than wide" in f for f in res.flags)
    assert "cell taller than wide" in res.to_row()["flags"]
    from pilevision.tables import FLAG_SEPARATOR
    assert not any(FLAG_SEPARATOR in f for f in res.flags)
    told = analyze_image(r.image, material="sand", response="srgb", gamma_per_s=20,
                         cell_size_cm=(22.0, 45.0))
    assert not any("cell taller than wide" in f for f in told.flags)
    upright = render(sc, Camera(width=640, height=360), seed=2)
    for size in ((45.0, 22.0), (22.0, 45.0)):      # "longer": either order, upright
        res = analyze_image(upright.image, material="sand", response="srgb", gamma_per_s=20,
                            cell_size_cm=size)
        assert res.ok and not any("taller" in f for f in res.flags), size


def test_the_row_says_which_side_the_fitted_flank_runs_to(sand):
    """frames.csv's direction column: the front velocity follows the fitted flank, which
    runs to -x for a pile poured at the right wall (taken as +x before: u off by up to
    2-3 % per frame, and v = gamma a + u with it under bcre-growth)."""
    right = np.ascontiguousarray(sand.image[:, ::-1])
    for image, d in ((sand.image, 1), (right, -1)):
        row = analyze_image(image, material="sand", response="srgb").to_row()
        assert row["status"] == "ok" and row["direction"] == d
    row = analyze_image(sand.image, material="sand", response="srgb", flank="toward").to_row()
    assert row["direction"] == -1


def test_options_object_and_keywords_agree(sand):
    """analyze_image takes a FrameOptions, keywords, or both (the keywords change it)."""
    from pilevision.options import FrameOptions
    kw = analyze_image(sand.image, material="sand", response="srgb")
    obj = analyze_image(sand.image, FrameOptions(material="sand", response="srgb"))
    both = analyze_image(sand.image, FrameOptions(material="sand"), response="srgb")
    assert kw.to_row() == obj.to_row() == both.to_row()
    assert kw.options == obj.options == both.options
