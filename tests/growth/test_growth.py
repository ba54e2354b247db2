"""Tests of pilevision.growth.analysis against frames tables generated from a known truth.

Truth law (the renderer's): v^2/2 = c0 + g_eff * max(H - H_star, 0), Gaussian noise of
known sigma on v, the same sigma given as v_err; a few failed rows (NaN, status failed).
"""

import numpy as np
import pandas as pd
import pytest

from pilevision.growth.analysis import (
    add_growth_columns,
    fit_energy_vs_H,
    front_position,
    front_velocity,
    v_vs_H_table,
)
from pilevision.tables import FRAME_COLUMNS, V_VS_H_COLUMNS

C0, G_EFF, H_STAR = 30.0, 4.0, 8.0        # cm^2/s^2, cm/s^2, cm
SIGMA_V = 0.15                             # cm/s


def make_frames(*, n=40, seed=0, hinge=True, sigma_v=SIGMA_V, failed=(5, 17, 30),
                u_cm_s=0.0, dh_dt=0.85, x_p0=4.0, sigma_x=0.0, away=1, funnel_h=21.0):
    """Frames table (full FRAME_COLUMNS) of a growing pile from the truth law."""
    rng = np.random.default_rng(seed)
    t = 1.0 + 0.5 * np.arange(n)
    h_m = 1.0 + dh_dt * t
    H = funnel_h - h_m
    if hinge:
        half_v2 = C0 + G_EFF * np.maximum(H - H_STAR, 0.0)
    else:  # the straight line, no plateau
        half_v2 = 14.0 + G_EFF * H
    v = np.sqrt(2 * half_v2) + rng.normal(0.0, sigma_v, n)
    x_p = x_p0 + away * u_cm_s * t + rng.normal(0.0, sigma_x, n) if sigma_x else \
        x_p0 + away * u_cm_s * t
    df = pd.DataFrame({c: np.nan for c in FRAME_COLUMNS}, index=range(n))
    df["source"] = "growth.mp4"
    df["frame"] = np.arange(n)
    df["time_s"] = t
    df["status"] = "ok"
    df["error"] = ""
    df["h_m_cm"] = h_m
    df["x_peak_cm"] = x_p
    df["x_p_fit_cm"] = x_p
    df["angle_deg"] = 39.0
    df["a_cm"] = v / 20.0
    df["v_cm_s"] = v
    df["v_err_cm_s"] = sigma_v
    df["H_cm"] = H
    df["n_points"] = 300.0
    df["has_tail"] = pd.Series([True] * n, dtype=object)
    df["px_per_cm"] = 40.0
    fail = list(failed)
    num = [c for c in FRAME_COLUMNS if c not in ("source", "frame", "time_s", "status",
                                                 "error")]
    df.loc[fail, num] = np.nan
    df.loc[fail, "status"] = "failed"
    df.loc[fail, "error"] = "SegmentationError: no pile found"
    return df


# ------------------------------------------------------------------ energy fit

def _fit(df):
    tab = v_vs_H_table(df)
    return fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"], tab["v_err_cm_s"])


def test_v_vs_H_table_columns_and_ok_rows_only():
    df = make_frames()
    tab = v_vs_H_table(df)
    assert tuple(tab.columns) == V_VS_H_COLUMNS
    assert len(tab) == len(df) - 3
    assert not tab["frame"].isin([5, 17, 30]).any()
    np.testing.assert_allclose(tab["half_v2_cm2_s2"], 0.5 * tab["v_cm_s"] ** 2)
    assert (tab["source"] == "growth.mp4").all()


def test_v_vs_H_table_tells_two_inputs_apart():
    a, b = make_frames(seed=2), make_frames(seed=3)
    b["source"] = "day2/cam.mkv"
    tab = v_vs_H_table(pd.concat([b, a], ignore_index=True))
    # frame numbers repeat across the inputs: source says which is which, rows by source
    assert list(tab["source"].unique()) == ["day2/cam.mkv", "growth.mp4"]
    for src, df in (("growth.mp4", a), ("day2/cam.mkv", b)):
        sub = tab[tab["source"] == src]
        ok = df[df["status"] == "ok"]
        np.testing.assert_array_equal(sub["frame"], ok["frame"])
        np.testing.assert_array_equal(sub["v_cm_s"], ok["v_cm_s"])


def test_hinge_recovers_slope_and_H_star():
    fit = _fit(make_frames(seed=1))
    assert fit.success and fit.model == "hinge" and fit.levels_off
    # expected 1-sigma slope error from the noise: sigma(v^2/2) = v sigma_v ~ 1.2-1.8
    # cm^2/s^2 over ~21 rising points spread over ~11 cm of H -> ~0.08 cm/s^2 (2 %).
    # Tolerance: 4 sigma and 6 %.
    assert fit.slope_err_cm_s2 < 0.12
    assert abs(fit.slope_cm_s2 - G_EFF) < max(4 * fit.slope_err_cm_s2, 0.0)
    assert abs(fit.slope_cm_s2 - G_EFF) / G_EFF < 0.06
    # H_star: 68 % profile interval is ~ +-0.2 cm here; allow 4 x its half-width, <= 1 cm
    assert fit.H_star_err_cm < 0.5
    assert abs(fit.H_star_cm - H_STAR) < min(4 * fit.H_star_err_cm + 0.05, 1.0)
    assert fit.H_star_ci95_cm[0] < fit.H_star_cm < fit.H_star_ci95_cm[1]
    assert abs(fit.c0_cm2_s2 - C0) < 4 * fit.c0_err_cm2_s2
    assert fit.delta_aic > 10 and fit.f_pvalue < 1e-4
    assert abs(fit.intercept_cm2_s2 - (C0 - G_EFF * H_STAR)) < 4 * fit.intercept_err_cm2_s2


def test_reported_errors_match_scatter_over_seeds():
    """The stated slope and H_star errors agree with the seed-to-seed scatter (x0.6-1.6;
    40 seeds estimate a standard deviation to ~11 %)."""
    fits = [_fit(make_frames(seed=s)) for s in range(40)]
    g = np.array([f.g_eff_cm_s2 for f in fits])
    hs = np.array([f.H_star_cm for f in fits])
    g_err = np.median([f.g_eff_err_cm_s2 for f in fits])
    hs_err = np.median([f.H_star_err_cm for f in fits])
    assert abs(np.mean(g) - G_EFF) < 3 * np.std(g) / np.sqrt(len(g))   # unbiased
    assert 0.6 < np.std(g, ddof=1) / g_err < 1.6
    assert 0.6 < np.std(hs, ddof=1) / hs_err < 1.6
    # the 95 % profile interval of H_star covers the truth in about 95 % of the seeds
    cover = np.mean([f.H_star_ci95_cm[0] < H_STAR < f.H_star_ci95_cm[1] for f in fits])
    assert cover >= 0.85


def _ar1(n, rho, sd, seed):
    """n AR(1) errors of marginal sd ``sd`` and correlation ``rho`` from one to the next."""
    rng = np.random.default_rng(seed)
    e = np.zeros(n)
    e[0] = rng.normal(0, sd)
    for i in range(1, n):
        e[i] = rho * e[i - 1] + rng.normal(0, sd * np.sqrt(1 - rho ** 2))
    return e


def test_errors_do_not_shrink_when_the_frames_deviate_together():
    """A run of frames off together (errors correlated in time: the stream, the peak's
    position) moves the slope without adding scatter, and the per-frame errors are
    conservative: half the deviation they state, with correlation 0.85 from frame to frame.
    Scaled down by the small reduced chi-square, the slope's and H_star's errors were 3x too
    small (rms z 3.4, 2-sigma coverage 45 %); from the stated errors they cover."""
    def streaky(seed, rho=0.85, sd=0.5 * SIGMA_V):
        df = make_frames(seed=seed, sigma_v=0.0)
        df["v_cm_s"] = df["v_cm_s"] + _ar1(len(df), rho, sd, 1000 + seed)
        df.loc[df["v_cm_s"].notna(), "v_err_cm_s"] = SIGMA_V    # twice the deviation's sd
        return df

    fits = [_fit(streaky(s)) for s in range(60)]
    assert all(f.success and f.levels_off and f.redchi_hinge < 1 for f in fits)
    for val, err, truth in (("slope_cm_s2", "slope_err_cm_s2", G_EFF),
                            ("H_star_cm", "H_star_err_cm", H_STAR)):
        z = np.array([(getattr(f, val) - truth) / getattr(f, err) for f in fits])
        assert np.sqrt(np.mean(z ** 2)) < 1.3 and np.mean(np.abs(z) < 2) >= 0.88


def _ar1_table(seed, rho=0.8, hinge=True):
    """v_vs_H table of make_frames with AR(1) v errors (correlation rho from one frame to
    the next), stated as their marginal sd."""
    df = make_frames(seed=seed, sigma_v=0.0, hinge=hinge)
    df["v_cm_s"] = df["v_cm_s"] + _ar1(len(df), rho, SIGMA_V, 2000 + seed)
    df.loc[df["v_cm_s"].notna(), "v_err_cm_s"] = SIGMA_V
    return v_vs_H_table(df)


def test_errors_cover_when_frames_are_correlated_in_time():
    """Errors correlated from frame to frame (AR(1), rho = 0.8), stated at their true sd:
    taken as independent, the slope's errors covered the truth in 36 % / 63 % of 100 runs
    (1 / 2 sigma) and H*'s 95 % interval in 60 %; widened by the residuals' lag-1
    correlation they cover 63 % / 90 % and 93 %. (Binomial sd at 100: 5 %.)"""
    fits = [fit_energy_vs_H(t["H_cm"], t["v_cm_s"], t["v_err_cm_s"])
            for t in map(_ar1_table, range(100))]
    assert all(f.success and f.levels_off for f in fits)
    z = np.abs([(f.slope_cm_s2 - G_EFF) / f.slope_err_cm_s2 for f in fits])
    assert np.mean(z < 1) >= 0.55 and np.mean(z < 2) >= 0.85
    assert np.mean([f.H_star_ci95_cm[0] < H_STAR < f.H_star_ci95_cm[1] for f in fits]) >= 0.85
    taus = np.array([f.serial_tau for f in fits])
    assert np.median(taus) > 3 and np.all(taus >= 1)
    assert 0.5 < np.median([f.serial_rho1 for f in fits]) < 0.95


@pytest.mark.slow
def test_correlated_errors_do_not_make_a_levelling_off():
    """On straight-line runs with AR(1) errors (rho = 0.8) a levelling off was found in
    3 of 150 taken as independent (nominal alpha 1 %); with the F statistic and the AIC
    widened for the correlation, in none."""
    calls = [fit_energy_vs_H(t["H_cm"], t["v_cm_s"], t["v_err_cm_s"]).levels_off
             for t in (_ar1_table(s, hinge=False) for s in range(150))]
    assert sum(calls) <= 1


def test_serial_factor_stays_near_one_for_independent_errors():
    """Independent errors: tau about 1 (median < 1.15 over 40 runs, none above 3), so the
    errors are not widened for nothing; serial=False leaves them as they were."""
    fits = [_fit(make_frames(seed=s)) for s in range(40)]
    taus = np.array([f.serial_tau for f in fits])
    assert np.median(taus) < 1.15 and taus.max() < 3
    tab = v_vs_H_table(make_frames(seed=3))
    plain = fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"], tab["v_err_cm_s"], serial=False)
    assert plain.serial_tau == 1.0 and np.isnan(plain.serial_rho1)
    wide = fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"], tab["v_err_cm_s"])
    assert wide.slope_cm_s2 == pytest.approx(plain.slope_cm_s2, rel=1e-12)
    assert wide.slope_err_cm_s2 == pytest.approx(plain.slope_err_cm_s2
                                                 * np.sqrt(wide.serial_tau), rel=1e-9)


def test_serial_correlation_pairs_frames_of_one_source_only():
    """Residuals of two sources are not paired across the boundary: two identical rising
    ramps read together as one would pair the first ramp's top with the second's bottom."""
    from pilevision.growth.analysis import _serial_factor
    ramp = np.linspace(-1.0, 1.0, 12)
    psi = np.concatenate([ramp, ramp])
    together = _serial_factor(psi, np.zeros(24, int), 2)
    apart = _serial_factor(psi, np.repeat([0, 1], 12), 2)
    assert apart[1] > together[1] + 0.05 and apart[0] > together[0]
    with pytest.raises(ValueError, match="groups"):
        fit_energy_vs_H([1, 2, 3], [1, 2, 3], groups=["a", "b"])


def test_pure_line_shows_no_levelling_off():
    for seed in range(5):
        fit = _fit(make_frames(seed=seed, hinge=False))
        assert fit.success and not fit.levels_off and fit.model == "line", fit.message
        assert abs(fit.slope_cm_s2 - G_EFF) < 4 * fit.slope_err_cm_s2
        assert abs(fit.slope_cm_s2 - G_EFF) / G_EFF < 0.05
        assert fit.f_pvalue > 0.01


def test_false_levelling_off_rate_is_small():
    """On pure-line data the hinge is called in <= 3 % of 200 seeds (nominal alpha 1 %)."""
    rng = np.random.default_rng(7)
    H = np.linspace(3.0, 19.0, 37)
    v_true = np.sqrt(2 * (14.0 + G_EFF * H))
    calls = sum(fit_energy_vs_H(H, v_true + rng.normal(0, SIGMA_V, H.size),
                                np.full(H.size, SIGMA_V)).levels_off for _ in range(200))
    assert calls <= 6


def test_an_outlier_frame_is_left_out():
    """One frame with a wrong peak (H 4 cm too high on the rising part: v^2/2 off by 16
    cm^2/s^2, ~8 sigma) is rejected and the slope stays within 4 sigma of the truth."""
    df = make_frames(seed=4)
    tab = v_vs_H_table(df)
    assert 10 < tab.loc[8, "H_cm"] < 16
    tab.loc[8, "H_cm"] += 4.0
    fit = fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"], tab["v_err_cm_s"])
    assert fit.rejected_index == (8,) and "outliers_rejected" in fit.flags
    assert fit.n_points == len(tab) - 1 and fit.levels_off
    assert abs(fit.slope_cm_s2 - G_EFF) < 4 * fit.slope_err_cm_s2
    raw = fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"], tab["v_err_cm_s"], clip=None)
    assert raw.rejected_index == () and raw.redchi_hinge > 2 * fit.redchi_hinge
    clean = _fit(make_frames(seed=4))
    assert clean.rejected_index == ()


def test_too_few_points_is_a_failed_result_not_an_exception():
    fit = fit_energy_vs_H([1.0, 2.0], [3.0, 4.0], [0.1, 0.1])
    assert not fit.success and not fit and "at least 3" in fit.message
    assert fit.summary()["slope_cm_s2"] is None
    fit = fit_energy_vs_H([1.0, 2.0, 3.0, 4.0], [3.0, 4.0, 5.0, 5.5], [0.1] * 4)
    assert fit.success and fit.model == "line" and "too_few_points_for_hinge" in fit.flags
    fit = fit_energy_vs_H([np.nan] * 8, [1.0] * 8)
    assert not fit.success


def test_missing_errors_unweighted_and_bad_arguments():
    df = make_frames(seed=3)
    tab = v_vs_H_table(df)
    fit = fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"])
    assert fit.success and "unweighted" in fit.flags and not fit.weighted
    assert abs(fit.g_eff_cm_s2 - G_EFF) / G_EFF < 0.08
    ve = tab["v_err_cm_s"].to_numpy().copy()
    ve[:4] = np.nan
    fit = fit_energy_vs_H(tab["H_cm"], tab["v_cm_s"], ve)
    assert "some_v_err_missing" in fit.flags
    with pytest.raises(ValueError, match="v_err_cm_s"):
        fit_energy_vs_H([1, 2, 3], [1, 2, 3], [1, 2])
    with pytest.raises(ValueError, match="H_cm"):
        fit_energy_vs_H([1, 2, 3], [1, 2])


def test_summary_is_json_ready():
    import json

    s = _fit(make_frames()).summary()
    text = json.dumps(s, allow_nan=False)
    assert '"H_star_cm"' in text and s["levels_off"] is True


def test_without_a_levelling_off_no_H_star_is_stated():
    """A run that never levels off (a straight line in v^2/2 against H): the hinge's best
    H* sits at the lowest H with a tight error and a 95 % interval that says nothing about
    the truth. It was written to summary.json, report.html and Fig. 3b as measured
    (H* 8.05 +- 0.13 cm, 95 % [8.00, 8.31], for a truth of 3 cm below the data); now only
    the height below which a levelling off may still hide is."""
    import json

    import matplotlib
    matplotlib.use("Agg")

    from pilevision.report.build import render_html
    from pilevision.report.plots import plot_energy_vs_H
    H = np.linspace(17.0, 6.5, 36)
    v = np.sqrt(2 * (10 + 2 * H))
    ve = 0.005 * v
    fit = fit_energy_vs_H(H, v + np.random.default_rng(0).normal(0, 1, 36) * ve, ve)
    assert fit.success and not fit.levels_off and fit.model == "line"
    s = json.loads(json.dumps(fit.summary(), allow_nan=False))
    for k in ("H_star_cm", "H_star_err_cm", "H_star_ci95_cm", "c0_cm2_s2", "g_eff_cm_s2"):
        assert s[k] is None, k
        assert k in s["hinge_not_preferred"]
    assert 6.5 <= s["H_star_upper_cm"] < 8.0
    assert abs(s["slope_cm_s2"] - 2.0) < 3 * s["slope_err_cm_s2"]
    page = render_html({"energy_fit": s}, {}, pd.DataFrame(columns=list(V_VS_H_COLUMNS)),
                       pd.DataFrame(columns=list(FRAME_COLUMNS)), "t")
    assert "not established" in page and "may still hide below" in page
    assert "plateau c0" not in page
    table = pd.DataFrame({"H_cm": H, "v_cm_s": v, "v_err_cm_s": ve, "gamma_per_s": 20.0})
    ax = plot_energy_vs_H(table, fit)
    labels = " ".join(ax.get_legend_handles_labels()[1])
    assert "H* =" not in labels and "may hide below" in labels
    # a run that does level off keeps its H*
    lev = _fit(make_frames()).summary()
    assert lev["levels_off"] and lev["H_star_cm"] is not None and lev["H_star_upper_cm"] is None


def test_a_levelling_off_favoured_by_aic_but_not_significant_is_said_so():
    """Truth 32 + 4 max(H - 9, 0) with 5 % v errors: on this seed delta AIC is 4.9 but the
    F-test p 0.012 misses alpha = 0.01, so the line is kept, its slope 4 sigma low. The
    message read "straight line preferred" and nothing was flagged; now it says the
    levelling off is favoured but not significant and that the slope may be biased."""
    H = np.linspace(17, 6.5, 36)
    vt = np.sqrt(2 * (32 + 4 * np.clip(H - 9, 0, None)))
    ve = 0.05 * vt
    fit = fit_energy_vs_H(H, vt + np.random.default_rng(3).normal(size=36) * ve, ve)
    assert fit.model == "line" and not fit.levels_off
    assert fit.delta_aic > 2 and fit.f_pvalue >= 0.01
    assert "levelling_off_weak" in fit.flags
    assert "not significant" in fit.message and "biased" in fit.message
    clean = fit_energy_vs_H(H, np.sqrt(2 * (10 + 2 * H)), None)   # a line: no such flag
    assert "levelling_off_weak" not in clean.flags


# ------------------------------------------------------------------ front velocity

@pytest.mark.parametrize("away", [1, -1])
def test_u_of_a_translating_flank(away):
    """A flank shape fixed in time, shifted by u t (sigma 0.05 cm on x_p): u within
    0.05 cm/s (a 5-frame regression over 2 s: sigma_u ~ 0.05/sqrt(10 * 0.25) ~ 0.03)."""
    u_true = 0.6
    df = make_frames(u_cm_s=u_true, dh_dt=0.0, sigma_x=0.05, away=away, seed=2)
    df["h_m_cm"] = np.where(df["status"] == "ok", 12.0, np.nan)
    df["a_cm"] = np.where(df["status"] == "ok", 0.5, np.nan)
    df["direction"] = away            # frames.csv's column: the fitted flank's side
    u = front_velocity(df)
    ok = df["status"] == "ok"
    assert u[~ok].isna().all()
    assert np.isfinite(u[ok]).all()
    assert np.abs(u[ok] - u_true).max() < 0.1
    assert abs(np.median(u[ok]) - u_true) < 0.03
    if away < 0:    # without the column the flank is taken to run to +x: u came out wrong
        assert np.abs(front_velocity(df.drop(columns="direction"))[ok] - u_true).max() > 0.1


def test_u_of_a_growing_pile_at_fixed_peak():
    """x_p fixed, h_m rising at dh/dt: at fixed height the curve moves at
    dh/dt (1 + a/h_m)/t_r (exact for fixed a); checked to 1 %."""
    df = make_frames(dh_dt=0.3, sigma_v=0.0)
    df["a_cm"] = np.where(df["status"] == "ok", 0.5, np.nan)
    t_r = np.tan(np.radians(39.0))
    u = front_velocity(df, window=3, h_ref_cm=0.8)
    ok = (df["status"] == "ok").to_numpy()
    truth = 0.3 * (1 + 0.5 / df["h_m_cm"]) / t_r
    # a centred 3-frame regression of the slightly curved x(t): 1 %; the end frames use
    # a one-sided window (slope at its middle, half a frame away): 5 %
    idx = np.flatnonzero(ok)
    inner, ends = idx[1:-1], idx[[0, -1]]
    np.testing.assert_allclose(u.iloc[inner], truth.iloc[inner], rtol=0.01)
    np.testing.assert_allclose(u.iloc[ends], truth.iloc[ends], rtol=0.05)


def test_u_needs_enough_ok_frames_and_keeps_index():
    df = make_frames(n=6, failed=(1, 2, 3, 4), u_cm_s=0.5)
    u = front_velocity(df, min_frames=3)
    assert u.isna().all()
    df = make_frames(u_cm_s=0.5, dh_dt=0.0)
    df["a_cm"] = np.where(df["status"] == "ok", 0.5, np.nan)   # shape fixed: pure shift
    df = df.sample(frac=1.0, random_state=0)                    # shuffled rows
    out = add_growth_columns(df)
    assert list(out.index) == list(df.index)
    ok = out["status"] == "ok"
    np.testing.assert_allclose(out.loc[ok, "u_cm_s"], 0.5, atol=1e-9)
    np.testing.assert_allclose(out.loc[ok, "u_over_v"], 0.5 / out.loc[ok, "v_cm_s"])
    assert out.loc[~ok, "u_over_v"].isna().all()


def test_front_position_formula_and_arguments():
    df = make_frames(n=3, failed=())
    x = front_position(df, 2.0, direction=1)
    t_r = np.tan(np.radians(39.0))
    a, hm = df["a_cm"], df["h_m_cm"]
    np.testing.assert_allclose(x, df["x_p_fit_cm"] + (hm - 2.0) / t_r
                               + (a / t_r) * np.log(hm / 2.0))
    with pytest.raises(ValueError, match="direction"):
        front_position(df, 2.0, direction=0)
    with pytest.raises(ValueError, match="window"):
        front_velocity(df, window=1)
    with pytest.raises(ValueError, match="h_ref_cm"):
        front_velocity(df, h_ref_cm=-1.0)


def test_one_frame_below_H_star_says_why_the_line_is_kept():
    """The evidence favours a levelling off but only one frame lies below the best H*:
    the line is kept, and the message says that rather than "no significant levelling
    off" next to a p-value of 5e-5 (1e-3 with the errors widened for the residuals'
    frame-to-frame correlation, tau 1.7 here)."""
    fit = _fit(make_frames(seed=0, funnel_h=26.2, failed=(), sigma_v=0.05))
    assert fit.model == "line" and not fit.levels_off and fit.n_below_H_star == 1
    assert fit.f_pvalue < 0.01 and fit.delta_aic > 2       # the evidence: both tests pass
    assert "few_points_below_H_star" in fit.flags
    assert fit.message.startswith("levelling off not established: 1 frame(s) below")
    assert "no significant" not in fit.message


def test_serial_correlation_is_not_read_where_it_cannot_be_measured():
    """Fewer than 10 pairs of consecutive frames of one source, or residuals at round-off,
    carry no measure of the correlation: tau is 1 and rho1 NaN there. (The k / n term
    alone read tau 17 on 5 frames and 1.9 with one frame per source; exact data, whose
    residuals are round-off, read tau 5-39.)"""
    rng = np.random.default_rng(5)
    H = np.linspace(3.0, 19.0, 30)
    v_true = np.sqrt(2 * (14.0 + G_EFF * H))
    v = v_true + rng.normal(0, SIGMA_V, H.size)
    ve = np.full(H.size, SIGMA_V)
    each = fit_energy_vs_H(H, v, ve, groups=np.arange(H.size))      # no pair at all
    assert each.serial_tau == 1.0 and np.isnan(each.serial_rho1)
    few = fit_energy_vs_H(H[:9], v[:9], ve[:9])                     # 8 pairs
    assert few.serial_tau == 1.0 and np.isnan(few.serial_rho1)
    exact = fit_energy_vs_H(H, v_true, ve)
    assert exact.serial_tau == 1.0 and np.isnan(exact.serial_rho1)
    exact_u = fit_energy_vs_H(H, v_true)                             # unweighted
    assert exact_u.serial_tau == 1.0
    measured = fit_energy_vs_H(H, v, ve)
    assert np.isfinite(measured.serial_rho1)
