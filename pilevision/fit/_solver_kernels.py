"""The fit's solver compiled whole: the Levenberg-Marquardt iteration
(:func:`lm_solve`) and the sandwich covariance (:func:`sandwich_cov`), each in one call.

They take the same steps as their Python loops over the small kernels
(:func:`pilevision.fit._lsq._lm_py`, :func:`pilevision.fit._covariance._sandwich_py`), to
the bit, a few times faster per call; compiling them costs about 20 s of one core, so they
are compiled only ahead of time (``pilevision compile``) and run when numba's cache holds
them (:func:`pilevision.fit._lsq.solver_engine`). Flags passed as ``np.bool_``: a constant
would compile a copy of the callee per value. Apart from :mod:`pilevision.fit._kernels`
so that the commands compile the small kernels without these.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from .._numba import jit
from ._cov_kernels import (
    _abs_eig_range,
    _flank_order,
    _free_indices,
    _gauss_jordan_inv,
    _sandwich_product,
    lagged_meat,
    noise_correlation,
    residual_acf,
)
from ._kernels import (
    _i8,
    _x,
    assemble,
    lm_trial,
    normal_equations,
    omega1,
    omega_derivatives,
    omega_refine,
    weigh,
)

# ----------------------------------------------------------------------------- the LM's state
#: One flank fit as the compiled LM takes it (:class:`pilevision.fit._lsq._Problem`): the
#: points ``x``, their observed heights ``h_obs``, flank indices ``seg`` and directions
#: ``dpt``; ``K`` flanks; the peak height ``h_m``; ``tail`` (a fitted) and the per-point
#: mask ``tailed`` of the tailed flanks (``has_tailed``: some flanks are straight); a
#: ``fixed`` set of points (``has_fixed``; else the cut at ``h_cut`` follows the fit);
#: ``clip`` the curve at the floor; slope-weighted residuals (``orth``); the loss ``code``
#: and its scale ``f`` (cm); omega on ``fixed`` from the last evaluation (``w_warm``,
#: used when ``warm``).
LMProblem = namedtuple("LMProblem", [
    "x", "h_obs", "seg", "dpt", "K", "h_m", "tail", "tailed", "has_tailed", "fixed",
    "has_fixed", "clip", "h_cut", "orth", "code", "f", "w_warm", "warm"])
#: The parameters' start ``p0``, which are ``free`` and their bounds ``lo``, ``hi``.
LMParams = namedtuple("LMParams", ["p0", "free", "lo", "hi"])
#: The iteration's settings: at most ``max_iter`` steps, the tolerances ``xtol`` (on the
#: parameters, relative) and ``ftol`` (on the cost, relative), and the Marquardt damping's
#: start ``lam0`` and its factors on a success (``lam_down``) and a failure (``lam_up``).
LMSettings = namedtuple("LMSettings", ["max_iter", "xtol", "ftol", "lam0", "lam_down",
                                       "lam_up"])
#: The state at ``p`` on the active points: the curve's Jacobian ``J0``, residuals ``dh``
#: and slopes ``m``; the slope-weighted residuals ``r`` and Jacobian ``J``, the slope
#: weights ``wts``, the loss's ``rho1`` (rho') and ``dpsi`` (psi') and the ``cost``.
LMState = namedtuple("LMState", ["J0", "dh", "m", "r", "J", "wts", "rho1", "dpsi", "cost"])
#: Where an iteration stands: parameters ``p``, active points ``act``, the state there,
#: the damping ``lam``, omega of the last evaluation ``w`` (``w_ok``: on ``act``).
LMIter = namedtuple("LMIter", ["p", "act", "st", "lam", "w", "w_ok"])
#: The LM's outcome: parameters ``p``, active points ``act`` and the state there
#: (:data:`LMState`), the ``iterations`` taken, ``converged``, and omega of the last
#: evaluation ``w`` (``w_ok``: on the final ``act``).
LMResult = namedtuple("LMResult", ["p", "act", "st", "iterations", "converged", "w",
                                   "w_ok"])


@jit(inner=True)
def _lm_active(prob, p):
    """:meth:`pilevision.fit._lsq._Problem.active` without a fixed set."""
    K, h_m, h_cut = prob.K, prob.h_m, prob.h_cut
    n = prob.x.size
    out = np.empty(n, np.int64)
    if h_cut >= h_m:
        return out[:0]
    a = p[K + 1] if prob.tail else 0.0
    s_cut = (h_m - h_cut) / p[K]
    s_tail = s_cut
    if a > 0:
        s_tail = s_cut + a / p[K] * math.log(h_m / h_cut)
        if not prob.has_tailed:
            s_cut = s_tail
    k = 0
    for i in range(n):
        s = prob.dpt[i] * (prob.x[i] - p[prob.seg[i]])
        lim = s_tail if (a > 0 and prob.has_tailed and prob.tailed[i]) else s_cut
        if s <= lim:
            out[k] = i
            k += 1
    return out[:k]


@jit(inner=True)
def _lm_tail_curve(prob, sa, t, a, act, w_prev, warm):
    """The tail's curve ``h = a omega`` and its derivatives at ``s = sa`` (straight on the
    flanks without a tail): ``(h, dh_ds, dh_dt, dh_da, w)``, omega ``w`` warm-started from
    ``w_prev`` when ``warm``."""
    n = sa.size
    h_m = prob.h_m
    lnq = math.log(h_m / a)
    z = np.empty(n)
    for j in range(n):
        z[j] = lnq + (h_m - sa[j] * t) / a
    ok = False
    w = np.empty(0)
    if warm and w_prev.size == n:
        ok, w = omega_refine(z, w_prev)
    if not ok:
        w = np.empty(n)
        for j in range(n):
            w[j] = omega1(z[j])
    h, dh_ds, dh_dt, dh_da = omega_derivatives(sa, z, w, lnq, a, t)
    if prob.has_tailed:
        for j in range(n):
            if not prob.tailed[act[j]]:
                h[j] = h_m - t * sa[j]
                dh_ds[j] = -t
                dh_dt[j] = -sa[j]
                dh_da[j] = 0.0
    return h, dh_ds, dh_dt, dh_da, w


@jit(inner=True)
def _lm_curve(prob, p, act, w_prev, warm):
    """The curve and its Jacobian on the points ``act`` at ``p``
    (:meth:`pilevision.fit._lsq._Problem.state` before the weights): ``(J0, dh, m, w, has_w)``,
    ``w`` omega there (warm-started from ``w_prev`` when ``warm``)."""
    K, h_m = prob.K, prob.h_m
    n = act.size
    t = p[K]
    a = p[K + 1] if prob.tail else 0.0
    sa = np.empty(n)
    seg_a = np.empty(n, np.int64)
    d_a = np.empty(n)
    h_a = np.empty(n)
    for j in range(n):
        i = act[j]
        seg_a[j] = prob.seg[i]
        d_a[j] = prob.dpt[i]
        h_a[j] = prob.h_obs[i]
        sa[j] = prob.dpt[i] * (prob.x[i] - p[prob.seg[i]])
    has_w = False
    w = np.empty(0)
    if a > 0:
        h, dh_ds, dh_dt, dh_da, w = _lm_tail_curve(prob, sa, t, a, act, w_prev, warm)
        has_w = True
    else:
        h, dh_ds, dh_dt, dh_da = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        for j in range(n):
            h[j] = h_m - t * sa[j]
            dh_ds[j] = -t
            dh_dt[j] = -sa[j]
            dh_da[j] = math.log(h_m / h[j]) if (prob.tail and h[j] > 0) else 0.0
    if prob.clip:
        for j in range(n):
            if h[j] < 0:
                h[j] = 0.0
                dh_ds[j] = 0.0
                dh_dt[j] = 0.0
                dh_da[j] = 0.0
    J0, dh, m = assemble(seg_a, d_a, h_a, h, dh_ds, dh_dt, dh_da, K)
    return J0, dh, m, w, has_w


@jit(inner=True)
def _lm_weigh(prob, J0, dh, m, wts, fresh):
    """:func:`weigh` of the curve ``(J0, dh, m)`` as an :data:`LMState`."""
    r, J, wts, rho1, dpsi, cost = weigh(dh, J0, m, wts, fresh, prob.orth, prob.code, prob.f)
    return LMState(J0, dh, m, r, J, wts, rho1, dpsi, cost)


@jit(inner=True)
def _lm_state(prob, p, act, w_prev, warm):
    """The state at ``p`` on ``act`` with fresh slope weights: ``(LMState, w, has_w)``."""
    J0, dh, m, w, has_w = _lm_curve(prob, p, act, w_prev, warm)
    return _lm_weigh(prob, J0, dh, m, np.empty(0), np.bool_(True)), w, has_w


@jit(inner=True)
def _lm_within(a, b, scale, xtol):
    """Whether every ``|a - b|`` is within ``xtol (|scale| + xtol)`` (NaN counts as within)."""
    for q in range(a.size):
        if abs(a[q] - b[q]) > xtol * (abs(scale[q]) + xtol):
            return False
    return True


@jit(inner=True)
def _lm_same(a, b):
    """Whether the index arrays ``a`` and ``b`` are equal."""
    if a.size != b.size:
        return False
    for j in range(a.size):
        if a[j] != b[j]:
            return False
    return True


@jit(inner=True)
def _lm_moved(prob, it, p, act, J0, dh, m, w, w_ok):
    """After an accepted step to ``p`` (curve ``J0, dh, m`` on ``act``): the tail cut at
    ``p`` (frozen after 11 iterations, so that a point sitting on the threshold cannot make
    the iteration cycle) and the state there with fresh slope weights. Returns
    ``(act, st, same, w, w_ok)``, ``same`` when the cut did not change."""
    if prob.has_fixed or it >= 12:
        same = True
        new_act = act
    else:
        new_act = _lm_active(prob, p)
        same = _lm_same(new_act, act)
    if same:
        return act, _lm_weigh(prob, J0, dh, m, np.empty(0), np.bool_(True)), True, w, w_ok
    st, w_new, has_w = _lm_state(prob, p, new_act, np.empty(0), np.bool_(False))
    if has_w:
        w = w_new
    return new_act, st, False, w, has_w


@jit(inner=True)
def _lm_step(prob, par, cfg, it, cur):
    """One iteration of :func:`lm_solve` from ``cur`` (:data:`LMIter`): the damping raised
    until a step lowers the cost. Returns ``(cur, accepted, converged, g)``, ``g`` the
    gradient at the start."""
    p, act, st, lam, w, w_ok = cur
    g, A = normal_equations(st.J, st.r, st.rho1, st.dpsi, par.free)
    while lam < 1e12:
        ok, trial, pred = lm_trial(A, g, lam, p, par.free, par.lo, par.hi)
        if not ok:
            lam *= 10.0
            continue
        if 0.0 <= pred <= cfg.ftol * st.cost:
            # the step cannot lower the cost by more than ftol: converged
            return LMIter(p, act, st, lam, w, w_ok), True, True, g
        cJ0, cdh, cm, cw, chas = _lm_curve(prob, trial, act, w, w_ok)
        if chas:
            w = cw
            w_ok = True
        cand = _lm_weigh(prob, cJ0, cdh, cm, st.wts, np.bool_(False))
        if math.isfinite(cand.cost) and cand.cost <= st.cost:
            small = _lm_within(trial, p, trial, cfg.xtol)
            dcost = st.cost - cand.cost
            act, st_new, same, w, w_ok = _lm_moved(prob, it, trial, act, cJ0, cdh, cm, w,
                                                   w_ok)
            lam = max(lam / cfg.lam_down, 1e-12)
            converged = (small or dcost <= cfg.ftol * cand.cost) and same
            return LMIter(trial, act, st_new, lam, w, w_ok), True, converged, g
        if 0.0 <= pred <= cfg.ftol * st.cost or _lm_within(trial, p, p, cfg.xtol):
            # a step this small that does not lower the cost: the optimum is reached
            return LMIter(p, act, st, lam, w, w_ok), False, True, g
        lam *= cfg.lam_up
    return LMIter(p, act, st, lam, w, w_ok), False, False, g


@jit(warm=lambda: [_lm_solve_args()])
def lm_solve(prob, par, cfg):
    """:func:`pilevision.fit._lsq._lm` in one call (see there for the iteration): the
    projected, iteratively reweighted Levenberg-Marquardt of the flank fit, of the problem
    ``prob`` (:data:`LMProblem`) from ``par`` (:data:`LMParams`) with the settings ``cfg``
    (:data:`LMSettings`). Returns an :data:`LMResult`."""
    p = par.p0.copy()
    act = prob.fixed if prob.has_fixed else _lm_active(prob, p)
    st, w, has_w = _lm_state(prob, p, act, prob.w_warm, prob.warm)
    cur = LMIter(p, act, st, cfg.lam0, w if has_w else prob.w_warm, has_w or prob.warm)
    it = 0
    converged = False
    for it in range(1, cfg.max_iter + 1):
        if cur.act.size < 2:
            break
        cur, accepted, converged, g = _lm_step(prob, par, cfg, it, cur)
        if not accepted or converged:
            if not converged and not accepted:
                gn = 0.0
                for q in range(g.size):
                    gn += g[q] * g[q]
                converged = math.sqrt(gn) <= 1e-8 * (1.0 + cur.st.cost)
            break
    return LMResult(cur.p, cur.act, cur.st, it, converged, cur.w, cur.w_ok)


def _lm_solve_args():
    x, free = _x(), np.ones(3, np.bool_)
    p0 = np.array([0.0, 1.0, 0.5])
    prob = LMProblem(x, 2.0 - x, _i8(8), x * 0 + 1.0, 1, 2.0, True, np.zeros(0, np.bool_),
                     False, np.zeros(0, np.int64), False, False, 0.01, True, 1, 0.05,
                     np.zeros(0), False)
    return (prob, LMParams(p0, free, p0 - 1.0, p0 + 1.0),
            LMSettings(2, 1e-10, 1e-13, 1e-3, 5.0, 4.0))


# ----------------------------------------------------------------------------- covariance
@jit(warm=lambda: [(np.ones((8, 3)), _x(), _x(), _x(), np.ones(3, np.bool_), _x(), _i8(8), 1)])
def sandwich_cov(J_all, r, rho1, dpsi, free, xa, sa, K):
    """:func:`pilevision.fit._covariance._sandwich_py` in one call: ``(ok, C)``, the robust sandwich
    covariance of the free parameters with the residuals' correlation along each flank
    (``xa``, ``sa``: the active points' x and flank index)."""
    idx = _free_indices(free)
    k = idx.size
    n = r.size
    C = np.zeros((k, k))
    if n <= k:
        return False, C
    J = np.empty((n, k))
    for i in range(n):
        for a in range(k):
            J[i, a] = J_all[i, idx[a]]
    A = np.zeros((k, k))
    for i in range(n):
        for a in range(k):
            ja = J[i, a] * dpsi[i]
            for b in range(k):
                A[a, b] += ja * J[i, b]
    psi = np.empty(n)
    for i in range(n):
        psi[i] = rho1[i] * r[i]
    ordered = K == 1
    if ordered:
        for i in range(1, n):
            if xa[i] < xa[i - 1]:
                ordered = False
                break
    if not ordered:       # along each flank: by flank, then x (stable, as np.lexsort)
        order = _flank_order(sa, xa)
        Js = np.empty((n, k))
        ps = np.empty(n)
        ss = np.empty(n, np.int64)
        for i in range(n):
            for a in range(k):
                Js[i, a] = J[order[i], a]
            ps[i] = psi[order[i]]
            ss[i] = sa[order[i]]
        J, psi, s_sorted = Js, ps, ss
    else:
        s_sorted = sa
    n_runs = 1
    for i in range(1, n):
        if s_sorted[i] != s_sorted[i - 1]:
            n_runs += 1
    starts = np.empty(n_runs, np.int64)
    stops = np.empty(n_runs, np.int64)
    starts[0] = 0
    q = 0
    for i in range(1, n):
        if s_sorted[i] != s_sorted[i - 1]:
            stops[q] = i
            q += 1
            starts[q] = i
    stops[n_runs - 1] = n
    maxlag = max(2, min(200, n // 8))
    rho, delta = noise_correlation(residual_acf(psi, starts, stops, maxlag), n, k)
    B = np.zeros((k, k))
    s2 = 0.0
    for i in range(n):
        s2 += psi[i] * psi[i]
        for a in range(k):
            ga = J[i, a] * psi[i]
            for b in range(k):
                B[a, b] += ga * J[i, b] * psi[i]
    s2 /= n
    L = lagged_meat(J, starts, stops, rho)
    for a in range(k):
        for b in range(k):
            B[a, b] = (B[a, b] + s2 * L[a, b]) / (1.0 - delta)
    for a in range(k):
        for b in range(k):
            if not math.isfinite(A[a, b]):
                return False, C
    ev_min, ev_max = _abs_eig_range(A)
    if not (ev_min > 0 and ev_max <= 1e13 * ev_min):
        return False, C
    ok, Ai = _gauss_jordan_inv(A)
    if not ok:
        return False, C
    C = _sandwich_product(Ai, B)
    for a in range(k):
        if not C[a, a] >= 0:
            return False, C
        for b in range(k):
            if not math.isfinite(C[a, b]):
                return False, C
    return True, C
