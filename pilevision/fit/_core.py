"""The core of the flank fit: one robust fit of the offsets, ``t_r`` and ``a`` with its
covariance, the quantities derived from it, the edge tracer's systematic, and the
:class:`~pilevision.fit.result.FitResult` built from it (see :mod:`pilevision.fit.flank`
for the method).
"""

from __future__ import annotations

import math

import numpy as np

from .._stats import median
from ._covariance import _sandwich
from ._kernels import edge_shift
from ._lsq import _NO_MASK, F_SCALE_SIGMA, _lm, _Problem
from .models import guess_shape
from .result import _NAN, _Z95, FitResult, Param

_A_MIN_REL = 1e-7       # lower bound of a, relative to h_m


def _aic_bic(n, cost, k):
    """AIC and BIC of a fit of ``k`` parameters to ``n`` points with robust ``cost``
    (equal to RSS/2 for inliers)."""
    if n <= k:          # nothing left to compare: no evidence either way
        return _NAN, _NAN
    rss = max(2.0 * cost, 1e-300)
    base = n * math.log(rss / n)
    return base + 2 * k, base + k * math.log(n)


def _fit_core(x, h, seg, dirs, h_m, tail, t_fixed, t_start, sigma, est_noise, loss, orth,
              p0=None, fixed=None, quick=False, straight=()):
    """One robust fit. ``quick``: the auxiliary fits (the wedge-versus-tail AIC, the edge
    systematic's shift) need the optimum to ~1e-7 and no covariance. ``straight``: flanks
    (indices) fitted straight at the shared t_r (see :func:`pilevision.fit.flank._ends_at_wall`)."""
    K = len(dirs)
    prob = _Problem(x, h, seg, dirs, h_m, tail, sigma, loss, orth, F_SCALE_SIGMA, straight)
    if fixed is not None:
        prob.fixed, prob.clip = fixed, not tail
    lo = np.full(K + 2, -np.inf)
    hi = np.full(K + 2, np.inf)
    # a free angle is kept within 1-85 deg; a fixed one is what the caller gave
    lo[K], hi[K] = ((t_fixed, t_fixed) if t_fixed is not None else
                    (math.tan(math.radians(1.0)), math.tan(math.radians(85.0))))
    a_min = _A_MIN_REL * h_m
    lo[K + 1], hi[K + 1] = (a_min, 20.0 * h_m) if tail else (0.0, 0.0)
    if p0 is None:
        xps, ts, as_ = [], [], []
        for k, d in enumerate(dirs):
            xk, hk = (x, h) if K == 1 else (x[seg == k], h[seg == k])
            g = guess_shape(xk, hk, h_m=h_m, direction=d,
                            t_r=t_fixed if t_fixed is not None else t_start,
                            tail=tail and k not in straight, h_min=3.0 * sigma)
            xps.append(g[0])
            ts.append(g[1])
            as_.append(g[2])
        # the shape from the first flank (flank="both": the away flank, the long one): a
        # short flank against a wall gives wild guesses (t_r 15 and a 196 cm from 13
        # points), and their mean started the joint fit in a false minimum (63 deg)
        t0 = t_fixed if t_fixed is not None else ts[0]
        fin = [v for v in as_ if math.isfinite(v)]
        a_first = as_[0] if math.isfinite(as_[0]) else (sum(fin) / len(fin) if fin else 0.0)
        a0 = max(a_first, 1e-3 * h_m)
        p0 = np.array(xps + [t0, a0 if tail else 0.0], dtype=float)
        if not all(math.isfinite(v) for v in p0.tolist()):
            return None
        p0[K] = min(max(p0[K], lo[K]), hi[K])
    free = np.ones(K + 2, dtype=bool)
    free[K] = t_fixed is None
    free[K + 1] = tail
    tol = {"xtol": 1e-7, "ftol": 1e-9} if quick else {}
    p, st, info = _lm(prob, np.asarray(p0, dtype=float), free, lo, hi, **tol)
    iters = info["iterations"]
    if est_noise:
        for _ in range(3):
            n, k = st["active"].size, int(free.sum())
            if n <= k:
                break
            s_new = float(1.4826 * median(np.abs(st["r"])) * math.sqrt(n / (n - k)))
            if not (s_new > 0) or abs(s_new / prob.sigma - 1.0) < 0.05:
                break
            prob.set_sigma(s_new)
            p, st, info = _lm(prob, p, free, lo, hi, **tol)
            iters += info["iterations"]
    at_bound = free & ((p <= lo * (1 + 1e-9) + 1e-15) | (p >= hi * (1 - 1e-9)))
    fcov = free & ~at_bound
    i_cov = np.flatnonzero(fcov)
    if quick:  # no covariance wanted: leave it NaN
        cov = None
    else:
        cov = _sandwich(prob, st, fcov) if i_cov.size else np.zeros((0, 0))
    C = np.zeros((K + 2, K + 2))
    i_free = np.flatnonzero(free)
    C[i_free[:, None], i_free] = np.nan
    if cov is not None and i_cov.size == i_free.size:
        # (with a parameter pinned at a bound the others' errors would be conditional on
        # it: they stay unknown)
        C[i_cov[:, None], i_cov] = cov
    aic, bic = _aic_bic(st["active"].size, st["cost"], int(free.sum()))
    return {"p": p, "C": C, "cov_ok": cov is not None, "state": st, "prob": prob,
            "free": free, "at_bound": at_bound, "lo": lo, "hi": hi,
            "converged": info["converged"], "iterations": iters, "aic": aic, "bic": bic}


def _derived(model, p, K, h_m, gamma, u):
    """Derived quantities and their gradients with respect to p = [x_p.., t_r, a]."""
    P = K + 2
    t, a = p[K], p[K + 1]
    out = {}

    def put(name, val, idx_grad):
        g = np.zeros(P)
        for i, v in idx_grad:
            g[i] = v
        out[name] = (float(val), g)

    put("angle_deg", math.degrees(math.atan(t)), [(K, math.degrees(1.0) / (1 + t * t))])
    for k in range(K):
        put(f"x_p_{k}", p[k], [(k, 1.0)])
    if model.has_tail:
        put("a_cm", a, [(K + 1, 1.0)])
        put("l_e_cm", a / t, [(K, -a / t**2), (K + 1, 1.0 / t)])
        if model.needs_gamma:
            if np.isfinite(gamma):
                put("v_cm_s", a * gamma + u, [(K + 1, gamma)])
                if model.name == "bcre-growth":
                    put("R_m_cm", u * h_m / (a * gamma), [(K + 1, -u * h_m / (a * a * gamma))])
            else:
                out["v_cm_s"] = (_NAN, np.zeros(P))
    else:
        put("a_cm", 0.0, [])
        put("l_e_cm", 0.0, [])
    return out


def _errs(der, C):
    """Standard errors of the derived quantities ``{name: (value, gradient)}`` from the
    covariance ``C`` of p (NaN where a gradient touches an unknown entry of C)."""
    names = list(der)
    G = np.array([der[k][1] for k in names])
    unknown = np.isnan(C)
    if unknown.any():
        var = ((G @ np.where(unknown, 0.0, C)) * G).sum(axis=1)
        nz = (G != 0).astype(float)
        touched = ((nz @ unknown.astype(float)) * nz).sum(axis=1) > 0
    else:
        var = ((G @ C) * G).sum(axis=1)
        touched = np.zeros(len(names), bool)
    out = {}
    for k, v, t in zip(names, var.tolist(), touched.tolist()):
        out[k] = _NAN if t or not v >= 0 else math.sqrt(v)
    return out


def _add_edge_systematic(main, delta):
    """Add the rank-one covariance of a height systematic ``delta`` common to all points.

    Every height and h_m (measured on the same edges) move by ``delta``; the optimum moves
    by ``dp = -A^-1 sum psi' J dr/ddelta * delta`` (first order in delta, ``A`` the robust
    Gauss-Newton Hessian), which agrees with a full refit of the shifted data to ~2 %.
    """
    prob, st, free, p = main["prob"], main["state"], main["free"], main["p"]
    K = prob.K
    act = st["active"]
    if act.size <= int(free.sum()):
        return
    a = float(p[K + 1]) if prob.tail else 0.0
    # dh/dh_m at fixed s from t_r s = h_m - h + a ln(h_m/h): (1 + a/h_m) h/(h + a) (a
    # straight flank moves with h_m one to one); then the Gauss-Newton step, compiled
    tailed = prob.tailed
    ok, step = edge_shift(st["J"], free, st["wts"], st["dpsi"], st["rho1"],
                          np.ascontiguousarray(prob.h_obs[act], dtype=float), st["dh"], a,
                          float(prob.h_m),
                          _NO_MASK if tailed is None else np.ascontiguousarray(tailed[act]),
                          tailed is not None)
    if not ok:
        return
    dp = np.zeros_like(p)
    dp[free] = -step * delta
    if not np.all(np.isfinite(dp)):
        return
    main["C_stat"] = main["C"].copy()
    main["C"] = main["C"] + np.outer(dp, dp)


def _build(mdl, fit, x, h, seg, dirs, h_m, gamma, u, flags, common, edge_systematic_cm=0.0):
    K = len(dirs)
    p, C, st, prob = fit["p"], fit["C"], fit["state"], fit["prob"]
    flags = set(flags)
    msgs = []
    if not fit["converged"]:
        flags.add("no_convergence")
        msgs.append("Levenberg-Marquardt did not converge")
    if not fit["cov_ok"]:
        flags.add("no_covariance")
        msgs.append("covariance singular: stderr NaN")
    if fit["at_bound"].any():
        flags.add("at_bound")
        names = ["t_r" if i == K else "a" if i == K + 1 else "x_p" for i in
                 np.flatnonzero(fit["at_bound"])]
        msgs.append(f"{', '.join(names)} at a bound: the errors are NaN")
    # a free angle at its bound (1 or 85 deg), or a tail length at its upper bound (20 h_m),
    # is no optimum but where the search stopped: a failed fit (it was reported as a
    # success: 85 deg and v 2911 cm/s on a badly calibrated frame, rms residual 12 mm)
    stuck = []
    if fit["free"][K] and fit["at_bound"][K]:
        stuck.append(f"the angle at its bound ({math.degrees(math.atan(p[K])):.0f} deg)")
    if mdl.has_tail and fit["at_bound"][K + 1] and p[K + 1] >= 0.5 * fit["hi"][K + 1]:
        stuck.append(f"the tail's a at its bound ({p[K + 1]:.3g} cm)")
    if stuck:
        msgs.insert(0, f"no optimum: {' and '.join(stuck)}; the points are not a flank at "
                       "an angle of repose (check the calibration, the flank and --angle)")
    der = _derived(mdl, p, K, h_m, gamma, u)
    err = _errs(der, C)
    if mdl.needs_gamma and not np.isfinite(gamma):
        flags.add("no_gamma")
        msgs.append("v not computed: gamma_per_s not given (a_cm, tail_length_cm are)")
        err["v_cm_s"] = _NAN
    if mdl.name == "bcre-growth" and np.isfinite(gamma) and "v_cm_s" in der \
            and der["v_cm_s"][0] <= u:
        msgs.append("v <= u: the growth model needs v > u")
    angle_free = bool(fit["free"][K])
    atb = fit["at_bound"]

    def par(name, unit, free, bound=False):
        v = der[name][0]
        e = err[name] if free else 0.0
        return Param(v, e, (v - _Z95 * e, v + _Z95 * e), free, bool(bound), unit)

    params = {"x_p_cm": par("x_p_0", "cm", True)}
    if K > 1:
        params["x_p_toward_cm"] = par("x_p_1", "cm", True)
    params["angle_deg"] = par("angle_deg", "deg", angle_free, atb[K])
    if mdl.has_tail:
        params["a_cm"] = par("a_cm", "cm", True, atb[K + 1])
        if mdl.name == "alonso-herrmann":
            params["l_e_cm"] = par("l_e_cm", "cm", True, atb[K + 1])
        if mdl.needs_gamma:
            params["v_cm_s"] = par("v_cm_s", "cm/s", True, atb[K + 1])
            params["gamma_per_s"] = Param(gamma, 0.0, (gamma, gamma), False, False, "1/s")
        if mdl.name == "bcre-growth":
            params["u_cm_s"] = Param(u, 0.0, (u, u), False, False, "cm/s")
    params["h_m_cm"] = Param(h_m, 0.0, (h_m, h_m), False, False, "cm")
    n_used = int(st["active"].size)
    k = int(fit["free"].sum())
    r = st["r"]
    rss = float(r @ r)
    rm = der.get("R_m_cm", (_NAN, None))[0]
    return FitResult(
        model=mdl.name, params=params,
        angle_deg=der["angle_deg"][0], angle_err_deg=params["angle_deg"].stderr,
        t_r=float(p[K]), a_cm=der["a_cm"][0], a_err_cm=err["a_cm"] if mdl.has_tail else 0.0,
        tail_length_cm=der["l_e_cm"][0],
        tail_length_err_cm=err["l_e_cm"] if mdl.has_tail else 0.0,
        v_cm_s=der.get("v_cm_s", (_NAN,))[0], v_err_cm_s=err.get("v_cm_s", _NAN),
        gamma_per_s=gamma, u_cm_s=u if mdl.name == "bcre-growth" else _NAN,
        R_m_cm=rm, R_m_err_cm=err.get("R_m_cm", _NAN),
        x_p_cm=float(p[0]), x_p_err_cm=err["x_p_0"], h_m_cm=h_m, noise_cm=prob.sigma,
        rms_residual_cm=math.sqrt(rss / r.size) if r.size else _NAN,
        redchi=rss / prob.sigma**2 / max(n_used - k, 1),
        aic=fit["aic"], bic=fit["bic"], n_points=common["n_points"], n_used=n_used,
        success=fit["converged"] and not stuck, message="; ".join(msgs) if msgs else "ok",
        flags=tuple(sorted(flags)), direction=dirs[0], flank=common["flank"],
        stderr_covariance={k2: (p2.stderr if p2.free else 0.0) for k2, p2 in params.items()},
        n_iterations=fit["iterations"],
        curves=tuple((int(d), float(p[i]), mdl.has_tail and i not in fit["prob"].straight)
                     for i, d in enumerate(dirs)),
        edge_systematic_cm=edge_systematic_cm)
