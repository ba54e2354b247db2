"""The moving-block bootstrap of a flank fit: refits of resamples of blocks of
neighbouring points along each flank, whose spread replaces the covariance errors."""

from __future__ import annotations

import math

import numpy as np

from ._core import _derived, _errs
from ._covariance import _along_flanks, _residual_correlation
from ._lsq import F_SCALE_SIGMA, _lm, _Problem
from .result import _Z95, Param, _replace


def _block_length(main) -> int:
    """Moving-block length for the bootstrap: twice the number of lags over which the
    main fit's residuals stay correlated (1 for independent noise)."""
    prob, st, free = main["prob"], main["state"], main["free"]
    n, k = st["active"].size, int(free.sum())
    if n <= k + 2:
        return 1
    _, psi, runs = _along_flanks(prob, st, st["J"], st["rho1"] * st["r"])
    rho, _ = _residual_correlation(psi, runs, n, k)
    return max(1, 2 * int(rho.size))


def _block_resample(rng, seg: np.ndarray, x: np.ndarray, b: int) -> np.ndarray:
    """Indices of a moving-block resample along each flank (blocks of ``b`` neighbours)."""
    out = []
    for k in np.unique(seg):
        idx = np.flatnonzero(seg == k)
        idx = idx[np.argsort(x[idx], kind="stable")]
        n = idx.size
        bb = min(b, n)
        starts = rng.integers(0, n - bb + 1, -(-n // bb))
        out.append(idx[(starts[:, None] + np.arange(bb)[None, :]).ravel()[:n]])
    return np.concatenate(out)


def _bootstrap(result, mdl, main, x, h, seg, dirs, h_m, gamma, u, t_fixed, n_boot, seed,
               loss, orth):
    """Moving-block bootstrap along each flank: refit resamples from the best fit, report
    their spread and percentiles, with the edge tracer's systematic (if any) added in
    quadrature (resampling cannot see a shift common to all points). Blocks of neighbouring
    points keep the residuals' correlation along the contour (:func:`_block_length`)."""
    rng = np.random.default_rng(0 if seed is None else seed)
    K = len(dirs)
    prob = main["prob"]
    free, lo, hi = main["free"], main["lo"], main["hi"]
    der0 = _derived(mdl, main["p"], K, h_m, gamma, u)
    keys = list(der0)
    b = _block_length(main)
    samples, fails = [], 0
    for _ in range(n_boot):
        i = _block_resample(rng, seg, x, b) if b > 1 else rng.integers(0, x.size, x.size)
        bp = _Problem(x[i], h[i], seg[i], dirs, h_m, mdl.has_tail, prob.sigma, loss, orth,
                      F_SCALE_SIGMA, prob.straight)
        p, _, info = _lm(bp, main["p"], free, lo, hi)
        if not info["converged"]:
            fails += 1
            continue
        d = _derived(mdl, p, K, h_m, gamma, u)
        samples.append([d[k][0] for k in keys])
    flags = set(result.flags) | {"bootstrap"}
    if fails > 0.1 * n_boot:
        flags.add("bootstrap_failures")
    if len(samples) < 2:
        return _replace(result, flags=tuple(sorted(flags)))
    S = np.array(samples)
    # the systematic's share of each error: the rank-one term the covariance carries
    sys_err = (_errs(der0, np.nan_to_num(main["C"] - main["C_stat"])) if "C_stat" in main
               else dict.fromkeys(keys, 0.0))
    sd, lo95, hi95 = {}, {}, {}
    for j, key in enumerate(keys):
        val = der0[key][0]
        var_sys = sys_err[key] ** 2
        col = S[:, j]
        sd[key] = math.sqrt(float(np.var(col, ddof=1)) + var_sys)
        lo_b, hi_b = np.percentile(col, [2.5, 97.5])
        w_sys = _Z95 * math.sqrt(var_sys)
        lo95[key] = val - math.hypot(val - lo_b, w_sys)
        hi95[key] = val + math.hypot(hi_b - val, w_sys)
    name_map = {"x_p_cm": "x_p_0", "x_p_toward_cm": "x_p_1"}
    params = {}
    for name, prm in result.params.items():
        key = name_map.get(name, name)
        if prm.free and key in sd and np.isfinite(sd[key]):
            prm = Param(prm.value, float(sd[key]), (float(lo95[key]), float(hi95[key])),
                        prm.free, prm.at_bound, prm.unit)
        params[name] = prm

    def e(key, old):
        return float(sd[key]) if key in sd and np.isfinite(sd[key]) else old

    return _replace(
        result, params=params, uncertainty="bootstrap", flags=tuple(sorted(flags)),
        angle_err_deg=e("angle_deg", result.angle_err_deg) if t_fixed is None else 0.0,
        a_err_cm=e("a_cm", result.a_err_cm), tail_length_err_cm=e("l_e_cm",
                                                                  result.tail_length_err_cm),
        v_err_cm_s=e("v_cm_s", result.v_err_cm_s), x_p_err_cm=e("x_p_0", result.x_p_err_cm),
        R_m_err_cm=e("R_m_cm", result.R_m_err_cm))
