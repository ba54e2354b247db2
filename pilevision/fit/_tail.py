"""Tail or not: the wedge and the tail model compared by AIC on the same points."""

from __future__ import annotations

import math

import numpy as np

from ._core import _aic_bic, _fit_core
from ._kernels import LOSS_CODES, wedge_line
from .result import _NAN, _replace

TAIL_DELTA_AIC = 10.0   # AIC(wedge) - AIC(tail) above which the tail is real


def _with_tail_test(result, mdl, main, x, h, seg, dirs, h_m, t_fixed, t_start, est_noise,
                    loss, orth):
    """Fit the alternative and compare wedge and tail by AIC on the same points.

    The points are those the tail fit uses; the wedge, clipped at the floor, is refitted
    on exactly those points (so the tail's points beyond the wedge's foot count against it).
    """
    prob = main["prob"]
    if mdl.has_tail:
        tail_fit = main
    else:
        tail_fit = _fit_core(x, h, seg, dirs, h_m, True, t_fixed, t_start, prob.sigma, False,
                             loss, orth, straight=prob.straight)
        if tail_fit is None:
            return result
    idx = tail_fit["state"]["active"]
    start = None if mdl.has_tail else main["p"].copy()  # None: the wedge's own guess
    wedge_aic = _NAN
    if start is None and len(dirs) == 1 and t_fixed is None:
        got = _wedge_irls(x[idx], h[idx], dirs[0], h_m, prob.f, loss)
        if got is not None:
            start, cost = got
            t_lo, t_hi = main["lo"][len(dirs)], main["hi"][len(dirs)]
            if orth and math.isfinite(cost) and t_lo <= start[1] <= t_hi:
                # the polish converged on the general LM's fixed point (same cost, weights
                # and clip), where that LM would stop at its first step: its AIC is this.
                # (Not with the angle beyond the LM's 1-85 deg: the LM's first step goes
                # to the bound, where the clipped wedge's cost may be lower.)
                wedge_aic = _aic_bic(idx.size, cost, 2)[0]
    if not math.isfinite(wedge_aic):
        wedge_fit = _fit_core(x, h, seg, dirs, h_m, False, t_fixed, t_start, prob.sigma,
                              False, loss, orth, p0=start, fixed=idx, quick=True)
        if wedge_fit is None:
            return _no_wedge(result)
        wedge_aic = wedge_fit["aic"]
    delta = wedge_aic - tail_fit["aic"]
    if not math.isfinite(delta):     # one of the two kept no points: no verdict
        return result
    has_tail = bool(delta > TAIL_DELTA_AIC)
    changes = {"delta_aic_tail": float(delta), "has_tail": has_tail}
    if mdl.has_tail and not has_tail:
        changes["success"] = False
        changes["flags"] = tuple(sorted(set(result.flags) | {"no_tail"}))
        changes["message"] = (f"no tail: the flank is straight within the noise (delta AIC "
                              f"{delta:.1f} <= {TAIL_DELTA_AIC:g}); fit model='wedge' "
                              f"(values kept for diagnosis)")
    return _replace(result, **changes)


def _no_wedge(result):
    """The tail model's result when the wedge finds no starting values on the points (its
    guess gives no angle: they do not fall away from the peak as a flank does, as a flat
    layer's do) and the tail test has no alternative: a failed fit, flag ``bad_input``
    (as the wedge model's own fit is there), the values kept for diagnosis."""
    return _replace(result, success=False,
                    flags=tuple(sorted(set(result.flags) | {"bad_input"})),
                    message="no starting values for the wedge of the tail test: the points "
                            "do not look like a flank (values kept for diagnosis)")


def _wedge_irls(x, h, d, h_m, f, loss, n_iter=3):
    """Near-optimal start ``[x_p, t_r, 0]`` for the robust wedge on one flank, and its
    robust cost (slope-weighted residuals; NaN unless the polish converged); None when the
    points give no wedge.

    Above the floor the wedge ``h = h_m - t_r d (x - x_p)`` is linear in ``(beta, c)`` with
    ``h - h_m = beta x + c``, and its slope weight is one constant, so a few passes of
    iteratively reweighted linear least squares (the loss's weights, the floor clip's
    points held at h = 0) come near the optimum, and a two-parameter Levenberg-Marquardt
    lands on it (:func:`pilevision.fit._kernels.wedge_line`); the general LM then confirms it
    in one evaluation instead of five, or is not needed (the wedge-versus-tail AIC takes the
    polish's cost).
    """
    ok, beta, c, cost, converged = wedge_line(
        np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(h, dtype=float),
        float(h_m), float(f), LOSS_CODES[loss], n_iter)
    t_r = -d * beta
    if not (ok and np.isfinite(t_r) and t_r > 0):
        return None
    return np.array([c / (t_r * d), t_r, 0.0]), (float(cost) if converged else _NAN)
