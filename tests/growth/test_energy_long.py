"""The v^2/2-against-H fit on a long run: the hinge's profile in blocks (memory
O(frames)) gives what one evaluation gives, and a 6000-frame run recovers the truth."""

import numpy as np

from pilevision.growth import analysis


def test_hinge_profile_in_blocks_is_the_same(monkeypatch):
    rng = np.random.default_rng(3)
    H = np.sort(rng.uniform(0, 20, 300))
    y = 30 + 4 * np.maximum(H - 8, 0) + rng.normal(0, 0.5, H.size)
    w = rng.uniform(0.5, 2, H.size)
    grid = np.linspace(0, 19, 500)
    whole = analysis._hinge_chi2(grid, H, y, w)
    monkeypatch.setattr(analysis, "_HINGE_BLOCK_VALUES", 7 * H.size)   # blocks of 7
    np.testing.assert_array_equal(analysis._hinge_chi2(grid, H, y, w), whole)


def test_a_long_run_recovers_the_levelling_off():
    rng = np.random.default_rng(4)
    n, c0, g, hs, sig = 6000, 30.0, 4.0, 8.0, 0.15
    H = np.linspace(20.0, 2.0, n)
    v = np.sqrt(2 * (c0 + g * np.maximum(H - hs, 0))) + rng.normal(0, sig, n)
    fit = analysis.fit_energy_vs_H(H, v, np.full(n, sig))
    assert fit.success and fit.levels_off and fit.model == "hinge"
    assert abs(fit.H_star_cm - hs) < 4 * fit.H_star_err_cm
    assert abs(fit.g_eff_cm_s2 - g) < 4 * fit.g_eff_err_cm_s2
    assert abs(fit.c0_cm2_s2 - c0) < 4 * fit.c0_err_cm2_s2
