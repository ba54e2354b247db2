"""The edge and the peak whatever the grains (pilevision.profile.texture, the backlit peak)."""

import dataclasses

import numpy as np
import pytest

from pilevision.calibrate.calibration import from_corners
from pilevision.fit.flank import fit_profile
from pilevision.profile import surface as S
from pilevision.profile._kernels import band_edges
from pilevision.profile.texture import ROUGH_PX, surface_average, surface_course
from pilevision.synth.grains import TEXTURES, Grains
from pilevision.synth.scenes import Camera, Scene, render

SCENE = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, v_cm_s=10.0)


def _step_band(n=240, w=9, seed=0):
    """Columns of a backlit band (1 above, 0.1 below) whose step lies at a sloped, curved
    course plus grain-sized bumps, as many up as down (by the same amounts) in every 19
    columns: the course is both their mean and their median."""
    rng = np.random.default_rng(seed)
    col = np.arange(n)
    course = 40.0 + 0.35 * col + 4e-4 * (col - n / 2) ** 2
    half = rng.uniform(-1.5, 1.5, 9)
    pattern = rng.permutation(np.r_[half, -half, 0.0])
    bump = np.tile(pattern, n // 19 + 1)[:n]
    step = course + bump
    base = np.rint(course).astype(np.int64)
    rows = (base - w)[:, None] + np.arange(2 * w + 1)[None, :]
    # area coverage of each pixel (centre at its row) by the dark part below the step
    cover = np.clip(rows + 0.5 - step[:, None], 0.0, 1.0)
    band = (1.0 - 0.9 * cover).astype(np.float32)
    return band, base, course, step, w


def test_the_band_averaged_along_the_surface_steps_at_the_mean_surface():
    band, base, course, step, w = _step_band()
    n = band.shape[0]
    level = np.full(n, 0.55)
    found1, _, v1 = band_edges(band, level, base, w)
    # column by column the edge follows the grains' bumps ...
    assert np.max(np.abs(v1 - course)[found1]) > 1.0
    ref = surface_course(v1, found1, 9)
    mean = surface_average(band, base, np.zeros(n, bool), ref, 9)
    found, _, v2 = band_edges(mean, level, base, w)
    inner = found & found1 & (np.arange(n) > 20) & (np.arange(n) < n - 20)
    # ... averaged along the surface it is the mean surface (to what the course through
    # the bumpy edges allows)
    rms1 = np.sqrt(np.mean((v1 - course)[inner] ** 2))
    rms2 = np.sqrt(np.mean((v2 - course)[inner] ** 2))
    assert rms2 < 0.4 * rms1
    assert abs(np.mean((v2 - course)[inner])) < 0.1


def test_a_smooth_silhouette_is_traced_column_by_column():
    # the renderer's own piles: their edge is far smoother than ROUGH_PX, so the averaging
    # never runs on them (their accuracy is the README's)
    r = render(SCENE, Camera(width=640, height=360), seed=4)
    cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
    got = []
    orig = S.edge_roughness_px

    def spy(*a):
        got.append(orig(*a))
        return got[-1]

    S.edge_roughness_px = spy
    try:
        S.extract_profile(r.image, cal, response="srgb")
    finally:
        S.edge_roughness_px = orig
    assert got and got[0] < ROUGH_PX / 2


def _measure(grains, seed, camera):
    r = render(dataclasses.replace(SCENE, grains=grains), camera, seed=seed)
    t = r.truth
    cal = from_corners(t.corners_px, image_size=t.image_size)
    prof = S.extract_profile(r.image, cal, response="srgb")
    return r, t, cal, prof


@pytest.mark.slow
def test_loose_grains_at_the_apex_do_not_count_as_pile():
    cam = Camera(width=1280, height=720)
    err, err_window = [], []
    for seed in range(3):
        _, t, cal, prof = _measure(Grains(splash=60), seed, cam)
        gap = max(3.0 / cal.px_per_cm_x, 0.03)
        _, h_window, _ = S._peak(prof.x_cm, prof.h_cm, prof.valid, gap)
        err.append(prof.h_m_cm - t.h_m_cm)
        err_window.append(h_window - t.h_m_cm)
    # the lines within the window lean towards the mound the grains make (+4 mm)
    assert np.mean(err_window) > 0.2
    assert abs(np.mean(err)) < 0.15 and abs(np.mean(err)) < 0.4 * np.mean(err_window)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["mono round 1 mm", "angular 1 mm", "elongated 1.2 mm",
                                  "bidisperse 1.2 mm"])
def test_coarse_grains_keep_v_and_h_m_near_the_truth(name):
    # what holds today over 3 seeds at 1280x720 (benchmarks/texture_bias.py): h_m within
    # 0.6 mm and v within 5 % (the goal, 0.1 mm and 0.5 %, is not reached: see the
    # validation page)
    cam = Camera(width=1280, height=720)
    dv, dh = [], []
    for seed in range(3):
        _, t, _, prof = _measure(TEXTURES[name], seed, cam)
        fit = fit_profile(prof, model="bcre", gamma_per_s=SCENE.gamma_per_s)
        dv.append(fit.v_cm_s / SCENE.v_cm_s - 1)
        dh.append(prof.h_m_cm - t.h_m_cm)
    assert abs(np.mean(dh)) < 0.06
    assert abs(np.mean(dv)) < 0.05


@pytest.mark.parametrize("win", [5, 19, 31])
def test_course_quadratic_is_savitzky_golay(win):
    """The course's local quadratic is scipy's Savitzky-Golay filter (mode "interp", its
    ends fitted by a quadratic over the last window), to rounding, on a curved course with
    noise; and the landing-clear peak's line is np.polyfit's."""
    from scipy.signal import savgol_filter

    from pilevision._stats import line_fit
    from pilevision.profile.texture import _quadratic_smooth

    rng = np.random.default_rng(win)
    x = np.arange(400.0)
    v = 50 + 0.3 * x + 2e-3 * (x - 150) ** 2 + rng.normal(0, 0.5, x.size)
    want = savgol_filter(v, win, 2, mode="interp")
    np.testing.assert_allclose(_quadratic_smooth(v, win), want, rtol=0, atol=1e-9)
    m, c = line_fit(x[:win], v[:win])
    np.testing.assert_allclose((m, c), np.polyfit(x[:win], v[:win], 1), rtol=1e-9)
