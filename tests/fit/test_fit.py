"""Oracle tests of pilevision.fit.flank on exact model profiles plus seeded noise."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pilevision.fit.flank import FitFlag, FitResult, fit_flank, fit_profile
from pilevision.fit.models import MODEL_NAMES, h_of_s, h_of_x, s_of_h, slope_of_x


def flank(rng, *, h_m, angle_deg, a, x_p=4.0, direction=1, sigma=0.01, n=2000,
          h_end=None, outliers=0, vertical=False):
    """Exact model flank from the peak to where h = h_end, with normal (or vertical)
    Gaussian noise sigma (cm), plus ``outliers`` points displaced by 0.5-2 cm."""
    t_r = math.tan(math.radians(angle_deg))
    h_end = 0.3 * sigma if h_end is None else h_end
    s_end = float(s_of_h(h_end, h_m=h_m, t_r=t_r, a=a)) if a > 0 else (h_m - h_end) / t_r
    x = x_p + direction * np.linspace(0.0, s_end, n)
    h = h_of_x(x, x_p=x_p, h_m=h_m, t_r=t_r, a=a, direction=direction)
    m = slope_of_x(x, x_p=x_p, h_m=h_m, t_r=t_r, a=a, direction=direction)
    scale = 1.0 if vertical else np.sqrt(1 + m * m)
    hn = h + sigma * scale * rng.normal(size=n)
    if outliers:
        i = rng.choice(n, outliers, replace=False)
        hn[i] += rng.choice([-1, 1], outliers) * rng.uniform(0.5, 2.0, outliers)
    return x, hn


def _case(i):
    """Random case i: model, truth, data, fit keywords."""
    rng = np.random.default_rng(1000 + i)
    model = MODEL_NAMES[i % 4]
    h_m = rng.uniform(5.0, 20.0)
    angle = rng.uniform(25.0, 50.0)
    t_r = math.tan(math.radians(angle))
    gamma = rng.uniform(10.0, 30.0)
    a = 0.0 if model == "wedge" else rng.uniform(0.2, 1.0)
    u = rng.uniform(0.0, 5.0) if model == "bcre-growth" else 0.0
    sigma = math.exp(rng.uniform(math.log(0.005), math.log(0.05)))
    n = int(rng.integers(300, 4001))
    direction = int(rng.choice([-1, 1]))
    x_p = rng.uniform(-5.0, 10.0)
    x, h = flank(rng, h_m=h_m, angle_deg=angle, a=a, x_p=x_p, direction=direction,
                 sigma=sigma, n=n)
    truth = {"angle_deg": angle, "tail_length_cm": a / t_r, "a_cm": a, "x_p_cm": x_p,
             "v_cm_s": a * gamma + u}
    kw = dict(h_m_cm=h_m, direction=direction, model=model, gamma_per_s=gamma, u_cm_s=u,
              noise_cm=sigma if i % 2 else None)
    return truth, x, h, kw, sigma, n


def test_random_cases_recovered_and_intervals_calibrated():
    """200 seeded cases over all models: recovery within noise-derived tolerances and
    95 % intervals covering the truth in 90-99 % of cases (binomial sd at 200: 1.5 %)."""
    inside = {"angle_deg": [], "tail_length_cm": [], "v_cm_s": []}
    for i in range(200):
        truth, x, h, kw, sigma, n = _case(i)
        r = fit_flank(x, h, **kw)
        assert r.success, (i, r.message)
        assert r.model == kw["model"]
        # angle: a straight flank of height h_m sampled by n points with noise sigma has a
        # slope error ~ sigma*sqrt(12)/(L sqrt(n)); allow 10x that (the tail adds some)
        t_r = math.tan(math.radians(truth["angle_deg"]))
        L = kw["h_m_cm"] * math.sqrt(1 + 1 / t_r**2)
        tol_deg = 10 * math.degrees(sigma * math.sqrt(12) / (L * math.sqrt(n)))
        assert abs(r.angle_deg - truth["angle_deg"]) < max(tol_deg, 5 * r.angle_err_deg), i
        assert abs(r.angle_deg - truth["angle_deg"]) < 5 * r.angle_err_deg, i
        assert abs(r.x_p_cm - truth["x_p_cm"]) < 5 * r.x_p_err_cm + 1e-9, i
        # noise estimate (when not given) within 15 % of the truth
        assert abs(r.noise_cm / sigma - 1) < 0.15, (i, r.noise_cm, sigma)
        for k in inside:
            if k == "angle_deg":
                lo, hi = r.params["angle_deg"].ci95
            elif k == "tail_length_cm":
                if kw["model"] == "wedge":
                    continue
                lo = r.tail_length_cm - 1.959964 * r.tail_length_err_cm
                hi = r.tail_length_cm + 1.959964 * r.tail_length_err_cm
                assert abs(r.a_cm - truth["a_cm"]) < 0.2 * truth["a_cm"], i
            else:
                if kw["model"] not in ("bcre", "bcre-growth"):
                    continue
                lo, hi = r.params["v_cm_s"].ci95
            inside[k].append(lo <= truth[k] <= hi)
    for k, v in inside.items():
        frac = float(np.mean(v))
        assert 0.90 <= frac <= 0.99, (k, frac, len(v))


SUGAR = dict(h_m=15.0, angle_deg=45.0, a=11.5 / 23.0)


def test_paper_sugar_case_v_within_2_percent():
    rng = np.random.default_rng(7)
    x, h = flank(rng, sigma=0.01, n=2000, **SUGAR)
    fixed = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, angle_deg=45.0, noise_cm=0.01)
    free = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, angle_guess_deg=40.0)
    for r in (fixed, free):
        assert r.success and r.has_tail, r.message
        assert abs(r.v_cm_s / 11.5 - 1) < 0.02
        assert abs(r.a_cm - 0.5) < 0.01
        assert r.gamma_per_s == 23.0
    # the paper's way (angle fixed) and the fitted angle agree within uncertainty
    dv = abs(fixed.v_cm_s - free.v_cm_s)
    assert dv < 3 * math.hypot(fixed.v_err_cm_s, free.v_err_cm_s)
    assert fixed.params["angle_deg"].free is False and fixed.angle_err_deg == 0.0
    assert free.params["angle_deg"].free is True and 0 < free.angle_err_deg < 0.05
    assert abs(free.angle_deg - 45.0) < 5 * free.angle_err_deg


def test_wedge_without_tail_and_sugar_with_one():
    rng = np.random.default_rng(3)
    xg, hg = flank(rng, h_m=12.0, angle_deg=30.0, a=0.0, sigma=0.015, n=1500)
    glass = fit_flank(xg, hg, h_m_cm=12.0, model="wedge")
    assert glass.success and glass.has_tail is False and glass.delta_aic_tail < 10
    assert abs(glass.angle_deg - 30.0) < 5 * glass.angle_err_deg
    xs, hs = flank(rng, sigma=0.015, n=1500, **SUGAR)
    sugar = fit_flank(xs, hs, h_m_cm=15.0, model="wedge")
    assert sugar.has_tail is True and sugar.delta_aic_tail > 100
    # a tail asked for on a straight flank: failed, with the reason
    r = fit_flank(xg, hg, h_m_cm=12.0, model="bcre", gamma_per_s=23.0)
    assert not r.success and "no_tail" in r.flags and "straight" in r.message
    assert FitFlag.NO_TAIL in r.flag_bits


def test_far_tail_and_outliers_do_not_drag_the_fit():
    rng = np.random.default_rng(11)
    x, h = flank(rng, sigma=0.02, n=3000, outliers=40, **SUGAR)
    # the tracer clamps at the floor: the far tail is h >= 0 noise, not the model
    h = np.where(h < 0.02, np.abs(h), h)
    x = np.concatenate([x, x[-1] + np.linspace(0.01, 5.0, 300)])
    h = np.concatenate([h, np.abs(0.02 * rng.normal(size=300))])
    r = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, noise_cm=0.02)
    assert r.success, r.message
    assert abs(r.v_cm_s / 11.5 - 1) < 0.03
    assert abs(r.angle_deg - 45.0) < 0.1
    lin = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, noise_cm=0.02, loss="linear")
    assert abs(r.v_cm_s - 11.5) < abs(lin.v_cm_s - 11.5)  # the robust loss is what helps


def test_covariance_agrees_with_bootstrap():
    rng = np.random.default_rng(5)
    x, h = flank(rng, h_m=10.0, angle_deg=38.0, a=0.4, sigma=0.03, n=800)
    r = fit_flank(x, h, h_m_cm=10.0, gamma_per_s=20.0, bootstrap=150, seed=1)
    assert r.uncertainty == "bootstrap" and "bootstrap" in r.flags
    for name in ("angle_deg", "v_cm_s", "x_p_cm"):
        cov, boot = r.stderr_covariance[name], r.params[name].stderr
        assert 0.75 < boot / cov < 1.33, (name, boot, cov)   # 150 draws: sd of sd ~6 %
        lo, hi = r.params[name].ci95
        assert lo < r.params[name].value < hi
    assert r.v_err_cm_s == r.params["v_cm_s"].stderr
    again = fit_flank(x, h, h_m_cm=10.0, gamma_per_s=20.0, bootstrap=150, seed=1)
    assert again.v_err_cm_s == r.v_err_cm_s


def test_bootstrap_keeps_the_edge_systematic_and_is_reproducible():
    """Resampling cannot see a shift common to all heights: the edge systematic is added
    to the bootstrap spread, as to the covariance; no seed given: the same errors."""
    rng = np.random.default_rng(8)
    x, h = flank(rng, h_m=15.0, angle_deg=45.0, a=0.5, sigma=0.01, n=800)
    kw = dict(h_m_cm=15.0, gamma_per_s=23.0, noise_cm=0.01, bootstrap=60)
    plain = fit_flank(x, h, **kw)
    sys_ = fit_flank(x, h, edge_systematic_cm=0.01, **kw)
    # v's systematic alone, from the covariance with and without it
    cov_sys = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, noise_cm=0.01,
                        edge_systematic_cm=0.01)
    cov_0 = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, noise_cm=0.01)
    v_sys = math.sqrt(cov_sys.v_err_cm_s ** 2 - cov_0.v_err_cm_s ** 2)
    assert v_sys > 2 * plain.v_err_cm_s           # the systematic dominates here
    assert sys_.v_err_cm_s == pytest.approx(math.hypot(plain.v_err_cm_s, v_sys), rel=1e-6)
    lo, hi = sys_.params["v_cm_s"].ci95
    assert hi - lo > 2 * 1.9 * v_sys
    assert fit_flank(x, h, **kw).v_err_cm_s == plain.v_err_cm_s


def test_bootstrap_blocks_follow_the_residuals_correlation():
    from scipy.ndimage import gaussian_filter1d

    import pilevision.fit._bootstrap as B

    rng = np.random.default_rng(9)
    x = np.linspace(0.0, 20.0, 600)
    h0 = h_of_s(x, h_m=15.0, t_r=1.0, a=0.5)
    lengths = {}
    for smooth in (0, 3):
        w = rng.normal(size=800)
        w = gaussian_filter1d(w, smooth) if smooth else w
        h = h0 + 0.02 * w[100:700] / w[100:700].std()
        seen = []

        def spy(main, seen=seen, orig=B._block_length):
            seen.append(orig(main))
            return seen[-1]

        orig = B._block_length
        B._block_length = spy
        try:
            fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, bootstrap=5)
        finally:
            B._block_length = orig
        lengths[smooth] = seen[0]
    assert lengths[0] <= 10 and lengths[3] >= 12, lengths    # white noise: about pairs
    idx = B._block_resample(np.random.default_rng(0), np.r_[np.zeros(50, int), np.ones(30, int)],
                            np.arange(80.0), 8)
    assert idx.size == 80 and np.all(idx[:50] < 50) and np.all(idx[50:] >= 50)
    assert np.all(np.diff(idx[:8]) == 1)              # a block is a run of neighbours


def test_unknown_gamma_gives_nan_v_with_reason():
    rng = np.random.default_rng(2)
    x, h = flank(rng, sigma=0.01, n=1000, **SUGAR)
    r = fit_flank(x, h, h_m_cm=15.0, model="bcre")
    assert r.success and math.isnan(r.v_cm_s) and math.isnan(r.v_err_cm_s)
    assert "no_gamma" in r.flags and "gamma" in r.message
    assert abs(r.a_cm - 0.5) < 0.02 and abs(r.tail_length_cm - 0.5) < 0.02
    assert np.isfinite(r.tail_length_err_cm)


def test_growth_model_reports_u_and_R_m():
    rng = np.random.default_rng(4)
    gamma, v, u = 20.0, 10.0, 2.0
    a = (v - u) / gamma
    x, h = flank(rng, h_m=12.0, angle_deg=39.0, a=a, sigma=0.01, n=2000)
    r = fit_flank(x, h, h_m_cm=12.0, model="bcre-growth", gamma_per_s=gamma, u_cm_s=u)
    assert r.success, r.message
    assert abs(r.v_cm_s - v) < 5 * r.v_err_cm_s
    assert r.u_cm_s == u and r.params["u_cm_s"].free is False
    R_m = u * 12.0 / (v - u)
    assert abs(r.R_m_cm - R_m) < 5 * r.R_m_err_cm


def test_mirrored_flank_and_h_fit():
    rng = np.random.default_rng(8)
    x, h = flank(rng, x_p=30.0, direction=-1, sigma=0.01, n=1500, **SUGAR)
    r = fit_flank(x, h, h_m_cm=15.0, direction=-1, gamma_per_s=23.0)
    assert r.success and r.direction == -1
    assert abs(r.x_p_cm - 30.0) < 5 * r.x_p_err_cm
    xt = np.linspace(20.0, 30.0, 50)
    truth = h_of_x(xt, x_p=30.0, h_m=15.0, t_r=1.0, a=0.5, direction=-1)
    assert np.max(np.abs(r.h_fit(xt) - truth)) < 0.01


@pytest.mark.parametrize("x, h, why", [
    (np.arange(3.0), np.array([3.0, 2.0, 1.0]), "points"),
    (np.full(100, np.nan), np.full(100, np.nan), "points"),
    (np.linspace(0, 5, 100), np.full(100, -1.0), "noise"),
    (np.linspace(0, 5, 100), np.zeros(100), "noise"),
])
def test_degenerate_input_gives_failed_result(x, h, why):
    r = fit_flank(x, h, h_m_cm=10.0, gamma_per_s=23.0, noise_cm=0.01)
    assert isinstance(r, FitResult) and not r.success and not r
    assert why in r.message
    assert math.isnan(r.v_cm_s) and math.isnan(r.angle_deg)
    assert np.all(np.isnan(r.h_fit([1.0, 2.0])))
    assert json.loads(json.dumps(r.summary()))["success"] is False


def test_nan_peak_height_is_a_failed_result():
    x = np.linspace(0, 10, 200)
    r = fit_flank(x, 10 - x, h_m_cm=float("nan"))
    assert not r.success and "h_m_cm" in r.message and "bad_input" in r.flags


@pytest.mark.parametrize("kw, name", [
    (dict(model="parabola"), "model"),
    (dict(gamma_per_s=-1.0), "gamma_per_s"),
    (dict(angle_deg=95.0), "angle_deg"),
    (dict(angle_guess_deg=0.0), "angle_guess_deg"),
    (dict(loss="l2"), "loss"),
    (dict(bootstrap=-3), "bootstrap"),
    (dict(direction=0), "direction"),
    (dict(noise_cm=-0.1), "noise_cm"),
])
def test_bad_arguments_raise_naming_them(kw, name):
    x = np.linspace(0, 10, 200)
    with pytest.raises(ValueError, match=name):
        fit_flank(x, 10 - x, h_m_cm=10.0, **kw)


def test_summary_is_json_ready():
    rng = np.random.default_rng(9)
    x, h = flank(rng, sigma=0.01, n=500, **SUGAR)
    r = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0)
    d = json.loads(json.dumps(r.summary()))
    assert d["model"] == "bcre" and d["params"]["v_cm_s"]["unit"] == "cm/s"
    assert "gamma" in d["v_note"] and d["has_tail"] is True
    assert set(d["params"]) >= {"x_p_cm", "angle_deg", "a_cm", "v_cm_s", "h_m_cm"}
    assert d["params"]["h_m_cm"]["free"] is False


def _profile(rng, away=1):
    """A stand-in for pilevision.profile.surface.Profile: a symmetric-ish sugar pile."""
    xa, ha = flank(rng, x_p=10.0, direction=away, sigma=0.01, n=1200, **SUGAR)
    xt, ht = flank(rng, x_p=9.5, direction=-away, sigma=0.01, n=400, h_end=8.0, **SUGAR)
    sides = {"away": (xa, ha), "toward": (xt, ht)}
    return SimpleNamespace(h_m_cm=15.0, x_peak_cm=9.8, away=away, noise_cm=0.01,
                           flank=lambda which: sides[which])


@pytest.mark.parametrize("away", [1, -1])
def test_fit_profile_away_toward_both(away):
    rng = np.random.default_rng(12)
    prof = _profile(rng, away)
    ra = fit_profile(prof, gamma_per_s=23.0)
    assert ra.success and ra.direction == away and abs(ra.x_p_cm - 10.0) < 0.01
    rt = fit_profile(prof, flank="toward", gamma_per_s=23.0, angle_deg=45.0,
                     compare_tail=False)
    assert rt.success and rt.direction == -away and abs(rt.x_p_cm - 9.5) < 0.01
    rb = fit_profile(prof, flank="both", gamma_per_s=23.0)
    assert rb.success and rb.flank == "both"
    assert abs(rb.params["x_p_toward_cm"].value - 9.5) < 0.01
    assert abs(rb.v_cm_s - 11.5) < 5 * rb.v_err_cm_s
    assert rb.v_err_cm_s <= ra.v_err_cm_s * 1.01  # more points, shared shape
    xs = np.array([9.75, 15.0, 5.0])
    assert np.all(np.isfinite(rb.h_fit(xs)))
    assert rb.h_fit([9.75])[0] <= 15.0 + 0.3
    with pytest.raises(ValueError, match="flank"):
        fit_profile(prof, flank="left")


@pytest.mark.parametrize("n_toward", [0, 2, 5, 12])
def test_both_flanks_with_a_pile_against_the_wall_fits_the_away_flank(n_toward):
    """A toward flank of a few points (the pile against a wall) cannot be fitted: the away
    flank alone is, with a flag and a message saying so, not a failed frame."""
    rng = np.random.default_rng(4)
    xa, ha = flank(rng, x_p=10.0, direction=1, sigma=0.01, n=1200, **SUGAR)
    xt = 10.0 - np.linspace(0.0, 0.3 * n_toward / 40, n_toward)
    ht = h_of_x(xt, x_p=10.0, h_m=15.0, t_r=1.0, a=0.5, direction=-1) \
        + 0.01 * rng.normal(size=n_toward)
    sides = {"away": (xa, ha), "toward": (xt, ht)}
    prof = SimpleNamespace(h_m_cm=15.0, x_peak_cm=10.0, away=1, noise_cm=0.01,
                           flank=lambda which: sides[which])
    alone = fit_profile(prof, gamma_per_s=23.0)
    rb = fit_profile(prof, flank="both", gamma_per_s=23.0)
    if n_toward == 12 and "toward_flank_dropped" not in rb.flags:
        assert rb.success and "x_p_toward_cm" in rb.params     # enough to fit jointly
        return
    assert rb.success, rb.message
    assert "toward_flank_dropped" in rb.flags and "toward flank dropped" in rb.message
    assert FitFlag.TOWARD_FLANK_DROPPED in rb.flag_bits
    assert "x_p_toward_cm" not in rb.params
    assert rb.v_cm_s == pytest.approx(alone.v_cm_s, rel=1e-12)
    assert abs(rb.v_cm_s - 11.5) < 5 * rb.v_err_cm_s


@pytest.mark.parametrize("angle", [86.0, 89.0])
def test_a_fixed_angle_is_kept_as_given(angle):
    """A fixed angle outside the free fit's 1-85 deg range is used as given."""
    rng = np.random.default_rng(5)
    t_r = math.tan(math.radians(angle))
    x, h = flank(rng, h_m=15.0, angle_deg=angle, a=0.5, sigma=0.01, n=800)
    r = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, angle_deg=angle, noise_cm=0.01)
    assert r.angle_deg == pytest.approx(angle, abs=1e-9) and r.t_r == pytest.approx(t_r)
    assert r.success, r.message
    assert abs(r.v_cm_s - 11.5) < 5 * r.v_err_cm_s


def test_a_fixed_angle_far_too_low_is_a_failed_fit_not_an_exception():
    rng = np.random.default_rng(6)
    x, h = flank(rng, h_m=15.0, angle_deg=45.0, a=0.5, sigma=0.02, n=600)
    for angle in (10.0, 2.0):
        r = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, angle_deg=angle)
        assert not r.success and "few_points" in r.flags, r.message


def test_an_angle_pinned_at_its_bound_has_no_error_bars():
    """A free angle stuck at 85 deg: the other errors would be conditional on it."""
    rng = np.random.default_rng(7)
    x, h = flank(rng, h_m=15.0, angle_deg=87.0, a=0.5, sigma=0.02, n=600)
    r = fit_flank(x, h, h_m_cm=15.0, gamma_per_s=23.0, compare_tail=False)
    assert "at_bound" in r.flags and r.angle_deg == pytest.approx(85.0)
    assert math.isnan(r.angle_err_deg) and math.isnan(r.v_err_cm_s)
    assert math.isnan(r.a_err_cm) and "errors are NaN" in r.message
    # where the search stopped is no result: a failed fit that says why (a badly
    # calibrated frame gave 85 deg and v 2911 cm/s as a success)
    assert not r.success and r.message.startswith("no optimum: the angle at its bound (85")


@pytest.mark.parametrize("L", [0, 3, 12, 40])
def test_lagged_meat_and_residual_acf_equal_the_direct_sums(L):
    from pilevision.fit._covariance import _lagged_meat, _residual_acf, _segments
    rng = np.random.default_rng(L)
    J = rng.normal(size=(300, 3))
    psi = rng.normal(size=300)
    seg = np.r_[np.zeros(120, int), np.ones(180, int)]
    runs = _segments(seg)
    assert runs == [(0, 120), (120, 300)]
    rho = rng.uniform(0, 1, L)
    B = np.zeros((3, 3))
    acf = np.zeros(max(L, 1))
    for lag in range(1, L + 1):
        same = seg[lag:] == seg[:-lag]          # never pair points of different flanks
        G = J[lag:][same].T @ J[:-lag][same]
        B += rho[lag - 1] * (G + G.T)
        acf[lag - 1] = (psi[lag:] * psi[:-lag])[same].sum() / (psi @ psi)
    np.testing.assert_allclose(_lagged_meat(J, runs, rho), B, atol=1e-10)
    if L:
        np.testing.assert_allclose(_residual_acf(psi, runs, L), acf, atol=1e-12)


def test_v_intervals_hold_with_noise_correlated_along_the_flank():
    """Edge noise correlated over neighbouring columns (blur, grains, JPEG blocks): the
    fit's residuals understate it, as the fit removes smooth components from them; the
    covariance corrects for this. 100 cases each of noise smoothed over 3 points (its
    autocorrelation falls to 0.1 at ~9 points; 15 effective points per cm) and over 10
    (~30 points: only ~15 effective points in the whole tail). Measured on these seeds,
    95 % coverage and rms of (v - truth)/v_err: 3 points 0.91 and 1.08 (the Newey-West
    estimate this replaced: 0.86 and 1.33); 10 points 0.82 and 1.32 (0.65 and 2.05).
    Binomial sd of a coverage at 100: 2.2 %."""
    from scipy.ndimage import gaussian_filter1d
    x = np.linspace(0.0, 20.0, 600)
    h0 = h_of_s(x, h_m=15.0, t_r=1.0, a=0.5)
    for smooth, min_cover, max_rms in ((3, 0.88, 1.2), (10, 0.75, 1.5)):
        rng = np.random.default_rng(smooth)
        z, cover = [], []
        for _ in range(100):
            w = gaussian_filter1d(rng.normal(size=800), smooth)[100:700]
            r = fit_flank(x, h0 + 0.02 * w / w.std(), h_m_cm=15.0, gamma_per_s=23.0,
                          edge_systematic_cm=0.0)
            assert r.success, r.message
            z.append((r.v_cm_s - 11.5) / r.v_err_cm_s)
            lo, hi = r.params["v_cm_s"].ci95
            cover.append(lo <= 11.5 <= hi)
        rms = float(np.sqrt(np.mean(np.square(z))))
        assert min_cover <= np.mean(cover) <= 0.99 and rms < max_rms, \
            (smooth, np.mean(cover), rms)


@pytest.mark.parametrize("direction", [1, -1])
def test_wedge_start_from_irls_reaches_the_same_wedge_optimum(direction, monkeypatch):
    """The wedge-versus-tail evidence must not depend on where the wedge fit started."""
    import pilevision.fit._tail as T
    import pilevision.fit.flank as F
    x = 4.0 + direction * np.linspace(0.05, 22.0, 1500)
    h = h_of_x(x, x_p=4.0, h_m=15.0, t_r=1.0, a=0.5, direction=direction)
    h = h + 0.01 * np.random.default_rng(3).normal(size=x.size)
    kw = dict(h_m_cm=15.0, direction=direction, gamma_per_s=23.0, noise_cm=0.01)
    fast = F.fit_flank(x, h, **kw)
    monkeypatch.setattr(T, "_wedge_irls", lambda *a, **k: None)   # the wedge's own guess
    slow = F.fit_flank(x, h, **kw)
    assert fast.has_tail and slow.has_tail
    assert fast.delta_aic_tail == pytest.approx(slow.delta_aic_tail, rel=1e-6, abs=1e-3)


def test_wedge_polish_beyond_85_deg_is_not_taken_for_the_wedges_optimum(monkeypatch):
    """A flank steeper than the fit's 85 deg bound: the wedge polish lands at 85.4 deg,
    where the general LM's first step goes to the bound and on to a lower cost (the
    wedge clipped at the floor is not convex). Its cost taken as the wedge's optimum gave
    a tail where the LM's wedge finds none (delta AIC 73 against -2)."""
    import pilevision.fit._tail as T
    import pilevision.fit.flank as F
    rng = np.random.default_rng(4)
    x = 5 + np.sort(rng.uniform(0, 8, 400))
    h = np.maximum(h_of_x(x, x_p=5, h_m=10, t_r=math.tan(math.radians(87)), a=2.0), 0)
    h = h + rng.normal(0, 0.02, 400)
    kw = dict(h_m_cm=10.0, model="bcre", gamma_per_s=20.0, loss="linear")
    fast = F.fit_flank(x, h, **kw)
    monkeypatch.setattr(T, "_wedge_irls", lambda *a, **k: None)   # the wedge's own guess
    slow = F.fit_flank(x, h, **kw)
    assert fast.has_tail == slow.has_tail
    assert fast.delta_aic_tail == pytest.approx(slow.delta_aic_tail, rel=1e-6, abs=1e-3)


def test_edge_systematic_term_matches_a_shifted_refit():
    """The rank-one systematic added to v's error equals the change of v when every height
    and h_m move by the systematic (to a few %)."""
    x = np.linspace(4.05, 26.0, 1500)
    h = h_of_x(x, x_p=4.0, h_m=15.0, t_r=1.0, a=0.5)
    h = h + 0.005 * np.random.default_rng(5).normal(size=x.size)
    kw = dict(gamma_per_s=23.0, noise_cm=0.005, compare_tail=False)
    d = 0.003
    base = fit_flank(x, h, h_m_cm=15.0, **kw)
    with_sys = fit_flank(x, h, h_m_cm=15.0, edge_systematic_cm=d, **kw)
    shifted = fit_flank(x, h + d, h_m_cm=15.0 + d, **kw)
    dv = shifted.v_cm_s - base.v_cm_s
    assert with_sys.v_cm_s == base.v_cm_s and with_sys.edge_systematic_cm == d
    extra = math.sqrt(with_sys.v_err_cm_s ** 2 - base.v_err_cm_s ** 2)
    assert extra == pytest.approx(abs(dv), rel=0.05)


@pytest.mark.parametrize("direction", [1, -1])
def test_wedge_polish_lands_on_the_general_lm_optimum(direction):
    """The written-out two-parameter LM of the wedge's start has the general LM's fixed
    point (held slope weights, clip at the floor), so the latter only confirms it."""
    import pilevision.fit._core as C
    import pilevision.fit._tail as T
    x = 4.0 + direction * np.linspace(0.05, 22.0, 900)
    h = h_of_x(x, x_p=4.0, h_m=15.0, t_r=1.0, a=0.5, direction=direction)
    h = h + 0.01 * np.random.default_rng(5).normal(size=x.size)
    seg = np.zeros(x.size, int)
    idx = np.arange(x.size)
    ref = C._fit_core(x, h, seg, [direction], 15.0, False, None, None, 0.01, False,
                      "soft_l1", True, fixed=idx)          # full tolerance, its own guess
    start, cost = T._wedge_irls(x, h, direction, 15.0, ref["prob"].f, "soft_l1")
    np.testing.assert_allclose(start[:2], ref["p"][:2], rtol=1e-7)
    # and its cost is the general LM's cost there (the tail test's AIC takes it), no
    # higher than at the LM's own optimum
    assert cost == pytest.approx(ref["prob"].state(start)["cost"], rel=1e-12)
    assert cost <= ref["state"]["cost"] * (1 + 1e-12)


def test_wedge_start_is_the_general_lm_fixed_point_on_short_flanks_crossing_the_floor():
    """Few, noisy points whose wedge crosses the floor, with the Cauchy loss: the start's
    polish must hold each point's weight through a trial step as the general LM does (a
    point that crosses the floor between the line and the trial keeps its weight). With
    the weights taken from the trial line it stopped elsewhere on 1 in 10 such flanks (up
    to 47 % off) and the general LM needed 15 iterations to get back."""
    import pilevision.fit._core as C
    import pilevision.fit._tail as T
    rng = np.random.default_rng(1)
    off = []
    for _ in range(60):
        t, a, n = rng.uniform(0.3, 1.0), rng.uniform(0.2, 2.0), int(rng.integers(30, 120))
        x = 5 + np.sort(rng.uniform(0.0, 25.0, n))
        h = np.maximum(h_of_x(x, x_p=5.0, h_m=10.0, t_r=t, a=a), 0) + rng.normal(0, 0.03, n)
        start, _ = T._wedge_irls(x, h, 1, 10.0, 0.075, "cauchy")
        fit = C._fit_core(x, h, np.zeros(n, int), [1], 10.0, False, None, None, 0.03, False,
                          "cauchy", True, p0=start, fixed=np.arange(n))
        off.append(float(np.max(np.abs(fit["p"][:2] / start[:2] - 1))))
    # (one of the 60 moves by 1.2e-4, as it did before the polish was compiled)
    assert max(off) < 1e-3 and sum(o > 1e-6 for o in off) <= 1


def test_both_flanks_of_a_pile_near_the_wall_start_from_the_away_flanks_shape():
    """A pile peaking 2 cm from the wall (640x360): the toward flank is 13 points between
    the wall and the stream, whose shape guess is wild (t_r 15, a 196 cm). The joint fit's
    starting a was the mean of the flanks' guesses and it stopped in a false minimum
    (63 deg, v 179 cm/s, "no tail"), moving to 54-61 deg with h_m changed by one ulp."""
    from pilevision.calibrate.calibration import from_corners
    from pilevision.profile.surface import extract_profile
    from pilevision.synth import Camera, Scene, render
    r = render(Scene(x_p_cm=2.0), Camera(width=640, height=360), seed=5)
    prof = extract_profile(r.image, from_corners(r.truth.corners_px,
                                                 image_size=r.image.shape[1::-1]))
    rb = fit_profile(prof, flank="both", gamma_per_s=23.0)
    assert rb.success, rb.message
    assert abs(rb.angle_deg - 45.0) < 0.1 and abs(rb.v_cm_s / 11.5 - 1) < 0.02


@pytest.mark.parametrize("scene, seed, mirrored", [
    (dict(material="sugar", v_cm_s=6.5, angle_deg=39.3, h_m_cm=6.7, x_p_cm=8.0), 1, False),
    (dict(material="sugar", v_cm_s=3.0, h_m_cm=8.0, x_p_cm=5.0), 2, False),
    (dict(material="sugar", v_cm_s=3.0, h_m_cm=8.0, x_p_cm=5.0), 2, True)])
def test_both_flanks_fit_a_toward_flank_that_ends_at_the_wall_straight(scene, seed, mirrored):
    """The toward flank of a pile against the wall has no tail (the wall stops the rolling
    grains; the renderer draws it straight). Joined to the away flank's tail it was
    misfitted (rms residual 841 um against 34 um, v errors 20x the away flank's alone).
    Fitted straight at the shared angle, it sharpens the angle and so v."""
    from pilevision.pipeline import analyze_image
    from pilevision.synth import Camera, Scene, render
    sc = Scene(**scene)
    r = render(sc, Camera(width=640, height=360), seed=seed)
    image = np.ascontiguousarray(r.image[:, ::-1]) if mirrored else r.image  # right wall
    away, both = (analyze_image(image, material=sc.material, response="srgb",
                                gamma_per_s=sc.gamma_per_s, flank=f).fit for f in ("away", "both"))
    assert away.direction == (-1 if mirrored else 1)
    assert both.success, both.message
    assert both.rms_residual_cm < 1.2 * away.rms_residual_cm
    assert abs(both.v_cm_s / sc.v_cm_s - 1) < 0.03 and abs(both.angle_deg - sc.angle_deg) < 0.1
    assert both.v_err_cm_s <= away.v_err_cm_s
    assert "toward_flank_straight" in both.flags and FitFlag.TOWARD_FLANK_STRAIGHT in \
        both.flag_bits and "toward_flank_straight" not in away.flags
    # the drawn curve: straight on the toward side, the tail on the away side
    d = both.direction
    xt = both.params["x_p_toward_cm"].value - 2.0 * d
    assert both.h_fit([xt])[0] == pytest.approx(both.h_m_cm - 2.0 * both.t_r, rel=1e-12)
    xa = both.x_p_cm + 2.0 * d
    assert both.h_fit([xa])[0] == pytest.approx(float(h_of_x(
        xa, x_p=both.x_p_cm, h_m=both.h_m_cm, t_r=both.t_r, a=both.a_cm, direction=d)),
        rel=1e-12)


@pytest.mark.parametrize("toward_a", [0.5, 0.0])
def test_a_free_toward_flanks_shape_is_decided_by_its_data(toward_a):
    """A toward flank whose foot is free (no wall near it) shares the away flank's tail
    when it has one, and stands straight to a sharp foot when it is straight (as the
    renderer draws it); fitted with the tail regardless, a straight one was misfitted (rms
    400-1500 um against 36, v 8-26 % high)."""
    import pilevision.fit.flank as F
    rng = np.random.default_rng(8)
    xa, ha = flank(rng, x_p=10.0, direction=1, sigma=0.01, n=1200, **SUGAR)
    xt, ht = flank(rng, h_m=15.0, angle_deg=45.0, a=toward_a, x_p=10.0, direction=-1,
                   sigma=0.01, n=600)
    keep = ht > 0.02
    sides = {"away": (xa, ha), "toward": (xt[keep], ht[keep])}
    prof = SimpleNamespace(h_m_cm=15.0, x_peak_cm=10.0, away=1, noise_cm=0.01,
                           flank=lambda which: sides[which])
    assert not F._ends_at_wall(prof, xt)                   # no calibration: no wall known
    alone = fit_profile(prof, gamma_per_s=23.0)
    rb = fit_profile(prof, flank="both", gamma_per_s=23.0)
    assert rb.success, rb.message
    assert rb.rms_residual_cm < 1.2 * alone.rms_residual_cm
    assert abs(rb.v_cm_s - 11.5) < 3 * rb.v_err_cm_s and rb.v_err_cm_s <= alone.v_err_cm_s
    assert ("toward_flank_straight" in rb.flags) == (toward_a == 0.0)
    assert [c[2] for c in rb.curves] == [True, toward_a > 0]


def test_a_straight_free_toward_flank_with_the_noise_estimated(monkeypatch):
    """Noise estimated from the data (noise_cm None): the shared-tail misfit inflates it
    10x (0.099 for 0.01 cm), and the straight fit kept that level; it estimates its own
    now. If the straight fit cannot be made, the shared tail stays, flagged."""
    import pilevision.fit.flank as F
    rng = np.random.default_rng(8)
    xa, ha = flank(rng, x_p=10.0, direction=1, sigma=0.01, n=1200, **SUGAR)
    xt, ht = flank(rng, h_m=15.0, angle_deg=45.0, a=0.0, x_p=10.0, direction=-1,
                   sigma=0.01, n=600)
    keep = ht > 0.02
    sides = {"away": (xa, ha), "toward": (xt[keep], ht[keep])}
    prof = SimpleNamespace(h_m_cm=15.0, x_peak_cm=10.0, away=1, noise_cm=None,
                           flank=lambda which: sides[which])
    rb = fit_profile(prof, flank="both", gamma_per_s=23.0)
    assert "toward_flank_straight" in rb.flags and "noise_estimated" in rb.flags
    assert abs(rb.noise_cm / 0.01 - 1) < 0.2
    assert abs(rb.v_cm_s - 11.5) < 3 * rb.v_err_cm_s
    core = F._fit_core

    def no_straight(*a, **k):
        return None if k.get("straight") == (1,) else core(*a, **k)

    monkeypatch.setattr(F, "_fit_core", no_straight)
    ru = fit_profile(prof, flank="both", gamma_per_s=23.0)
    assert "toward_shape_undecided" in ru.flags and "toward_flank_straight" not in ru.flags
    assert FitFlag.TOWARD_SHAPE_UNDECIDED in ru.flag_bits


def test_a_toward_flank_that_reaches_the_floor_inside_the_cell_is_not_at_the_wall():
    """The renderer's toward flank reaching the floor 6 cm before the wall: not a walled
    flank, and its shape (straight, by the renderer) found from the data."""
    import pilevision.fit.flank as F
    from pilevision.calibrate.calibration import from_corners
    from pilevision.profile.surface import extract_profile
    from pilevision.synth import Camera, Scene, render
    r = render(Scene(x_p_cm=14.0, h_m_cm=8.0), Camera(width=640, height=360), seed=3)
    prof = extract_profile(r.image, from_corners(r.truth.corners_px,
                                                 image_size=r.image.shape[1::-1]))
    xt, _ = prof.flank("toward")
    assert xt.size > 50 and xt.min() > 4.0         # its foot is 6 cm from the wall
    assert not F._ends_at_wall(prof, xt)
    assert F._ends_at_wall(prof, np.array([2.0, 1.0, 0.5]))      # (from the peak outward)
    assert not F._ends_at_wall(prof, np.array([2.0, 1.1]))
    # a few stray grains by the wall beyond a foot 6 cm away are not the flank's end
    assert not F._ends_at_wall(prof, np.array([6.2, 6.1, 6.0, 0.7, 0.6, 0.5]))
    alone = fit_profile(prof, gamma_per_s=23.0)
    rb = fit_profile(prof, flank="both", gamma_per_s=23.0)
    assert rb.success, rb.message
    assert rb.rms_residual_cm < 1.2 * alone.rms_residual_cm
    assert abs(rb.v_cm_s / 11.5 - 1) < 0.03 and abs(rb.angle_deg - 45.0) < 0.1
    assert "toward_flank_straight" in rb.flags


@pytest.mark.parametrize("angle, v", [(45.0, 2.0), (33.0, 5.0), (52.0, 1.5)])
def test_a_start_away_from_the_angle_does_not_stop_the_fit_at_the_start(angle, v):
    """Sand's preset angle (39 deg) is only the start. From a start several degrees off,
    the first damped step of a small tail clips the tail length at its bound, and such a
    step's quadratic model can predict an increase; that negative prediction was taken for
    convergence, so the fit stopped where it started (one iteration, rms residual 4 mm,
    'no tail'): 32 of 48 sand and sugar renders at 33-52 deg and v 1.5-20 cm/s failed."""
    from pilevision.pipeline import analyze_image
    from pilevision.synth import Camera, Scene, render
    sc = Scene(material="sand", angle_deg=angle, v_cm_s=v)
    r = render(sc, Camera(width=640, height=360), seed=1)
    f = analyze_image(r.image, material="sand", response="srgb", gamma_per_s=sc.gamma_per_s).fit
    assert f.success, f.message
    assert abs(f.angle_deg - angle) < 0.3
    assert abs(f.v_cm_s / v - 1) < 0.05 and abs(f.v_cm_s - v) < 3 * f.v_err_cm_s


def test_a_toward_flank_at_the_wall_fitted_alone_gives_no_v():
    """flank='toward' on a pile poured 3 cm from the wall: that flank meets the wall 9 cm
    up and has no tail. A tail fitted on it was noise: on this render the frame was ok at
    51.4 deg (truth 45) with v = 60.8 cm/s, unflagged. Now it fails saying why; the wedge
    still gives that flank's angle; the away flank is untouched."""
    from pilevision.pipeline import analyze_image
    from pilevision.synth import Camera, Scene, render
    r = render(Scene(material="sugar", h_m_cm=12.0, x_p_cm=3.0),
               Camera(width=960, height=540), seed=2)

    def run(**kw):
        return analyze_image(r.image, material="sugar", response="srgb", **kw)

    res = run(flank="toward")
    assert not res.ok and "runs into the wall" in res.message
    assert "toward_flank_at_wall" in res.fit.flags
    assert FitFlag.TOWARD_FLANK_AT_WALL in res.fit.flag_bits
    wedge = run(flank="toward", model="wedge")
    assert wedge.ok, wedge.message
    assert abs(wedge.fit.angle_deg - 45.0) < 0.3 and "toward_flank_at_wall" in wedge.fit.flags
    away = run(flank="away")
    assert away.ok and "toward_flank_at_wall" not in away.fit.flags
    assert abs(away.fit.v_cm_s / 11.5 - 1) < 0.05


@pytest.mark.parametrize("model", ["bcre", "alonso-herrmann", "wedge"])
def test_a_flat_layer_gives_a_failed_fit_not_an_exception(model):
    """Points of a flat layer under a higher peak (no flank: a front-lit frame's profile
    traced on the wrong edge): the tail model finds a start, the wedge of the tail test
    none. That crashed the fit (TypeError in the tail test); it is a failed fit now, as
    the wedge model's is, with the values kept for diagnosis."""
    rng = np.random.default_rng(4)
    x = np.linspace(0.0, 20.0, 200)
    h = 4.0 + 0.05 * rng.normal(size=x.size)
    r = fit_flank(x, h, h_m_cm=6.0, gamma_per_s=20.0, noise_cm=0.05, model=model)
    assert not r.success and "bad_input" in r.flags
    assert "the points do not look like a flank" in r.message
    sides = {"away": (x, h), "toward": (-x, h)}
    prof = SimpleNamespace(h_m_cm=6.0, x_peak_cm=0.0, away=1, noise_cm=0.05,
                           flank=lambda which: sides[which])
    for which in ("away", "toward", "both"):
        r = fit_profile(prof, flank=which, gamma_per_s=20.0, model=model)
        assert not r.success and "bad_input" in r.flags, (which, r.message)


def test_compiled_solver_takes_the_python_loops_steps_to_the_bit(monkeypatch):
    """The compiled Levenberg-Marquardt (``_lm_compiled``) against its Python loop
    (``_lm_py``) on every problem the fits hand it: each model and direction, noise given
    and estimated, flank "both" (two offsets, a straight toward flank), the wedge-versus-tail
    comparison's fixed points with the wedge clipped at the floor, vertical residuals, the
    linear loss and bootstrap refits. The same iterations, convergence, parameters and
    state, to the bit; and the compiled sandwich covariance at each optimum, to the bit, as
    the Python one's (either runs, by what numba's cache holds: the results must not
    depend on it)."""
    import copy

    import pilevision.fit._bootstrap as B
    import pilevision.fit._core as C
    from pilevision.fit._covariance import _sandwich_compiled, _sandwich_py
    from pilevision.fit._lsq import _lm_compiled, _lm_py
    calls = []

    def recording(prob, p0, free, lo, hi, **kw):
        calls.append((copy.deepcopy(prob), p0.copy(), free.copy(), lo.copy(), hi.copy(), kw))
        return _lm_compiled(prob, p0, free, lo, hi, **kw)

    monkeypatch.setattr(C, "_lm", recording)    # the main and auxiliary fits
    monkeypatch.setattr(B, "_lm", recording)    # the bootstrap's refits
    for i in range(16):
        _, x, h, kw, _, _ = _case(i)
        fit_flank(x, h, **kw)
        if i < 4:
            fit_flank(x, h, **kw, residual="vertical", loss="linear")
    rng = np.random.default_rng(12)
    fit_profile(_profile(rng), flank="both", gamma_per_s=23.0)
    fit_profile(_profile(rng), flank="both", gamma_per_s=23.0, bootstrap=4, seed=1)
    xa, ha = flank(rng, x_p=10.0, direction=1, sigma=0.01, n=600, **SUGAR)
    xt, ht = flank(rng, x_p=9.5, direction=-1, sigma=0.01, n=300, h_end=6.0, a=0.0,
                   h_m=15.0, angle_deg=45.0)
    sides = {"away": (xa, ha), "toward": (xt, ht)}
    fit_profile(SimpleNamespace(h_m_cm=15.0, x_peak_cm=9.8, away=1, noise_cm=0.01,
                                flank=lambda w: sides[w]), flank="both", gamma_per_s=23.0)
    kinds = {(c[0].K, c[0].tail, c[0].fixed is not None, c[0].clip, c[0].tailed is not None,
              c[0].orth) for c in calls}
    assert {(2, True, False, False, True, True), (1, False, True, True, False, True),
            (1, True, False, False, False, False)} <= kinds, kinds
    n_cov = 0
    for prob, p0, free, lo, hi, kw in calls:
        qa, qb = copy.deepcopy(prob), copy.deepcopy(prob)
        pa, sa, ia = _lm_compiled(qa, p0, free, lo, hi, **kw)
        pb, sb, ib = _lm_py(qb, p0, free, lo, hi, **kw)
        assert ia == ib
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(sa["active"], sb["active"])
        for k in ("r", "J", "wts", "rho1", "dpsi", "dh", "m"):
            np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
        assert sa["cost"] == sb["cost"]
        # the warm start the next fit of the problem takes
        assert (qa._omega is None) == (qb._omega is None)
        if qa._omega is not None:
            np.testing.assert_array_equal(qa._omega[1], qb._omega[1])
        for fr in (free, free & (np.arange(free.size) != prob.K + 1)):
            if not fr.any():
                continue
            ca, cb = _sandwich_compiled(prob, sa, fr), _sandwich_py(prob, sa, fr)
            assert (ca is None) == (cb is None)
            if ca is not None:
                np.testing.assert_array_equal(ca, cb)
                n_cov += 1
    assert n_cov > 40


@pytest.mark.parametrize("i", [0, 3, 6, 9, 12, 15])
def test_fit_results_do_not_depend_on_the_solver_engine(monkeypatch, i):
    """A whole fit (its refits with the noise estimated, the model comparison, the
    covariance) gives the same result to the bit with the compiled solver and with the
    Python one."""
    from pilevision.fit import _lsq

    _, x, h, kw, _, _ = _case(i)
    out = []
    for name in ("compiled", "python"):
        monkeypatch.setattr(_lsq, "_ENGINE", [name])
        out.append(fit_flank(x, h, **kw))
    a, b = (json.dumps(r.summary(), sort_keys=True) for r in out)
    assert out[0].success
    assert a == b       # (floats written to the last bit)


def test_omega_matches_scipys_wright_omega():
    """The compiled Wright omega (the fit's curve h = a omega) against scipy's: within the
    problem's own conditioning (|z| + 1 ulp of z) from z = -800 to 1e300 (beyond 1e154 the
    asymptotic start overflowed to NaN)."""
    from scipy.special import wrightomega

    from pilevision.fit._kernels import omega1
    z = np.concatenate([np.linspace(-800, -650, 50), np.linspace(-50, 50, 4001),
                        np.geomspace(50, 1e300, 400), [-2.0, 1.0, np.nextafter(-2, -3),
                                                       np.nextafter(1, 2)]])
    w = np.array([omega1(v) for v in z])
    ref = np.real(wrightomega(z))
    tol = 4e-16 * (np.abs(z) + 1.0)
    rel = np.abs(w - ref) / np.where(ref > 0, ref, 1.0)
    assert np.all((w == ref) | (rel <= tol)), np.max(rel)
    assert omega1(np.inf) == np.inf and omega1(-np.inf) == 0.0 and np.isnan(omega1(np.nan))
