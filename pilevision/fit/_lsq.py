"""Robust, projected Levenberg-Marquardt for the flank fit (private to :mod:`pilevision.fit`).

Parameters ``p = [x_p_0 .. x_p_{K-1}, t_r, a]`` (one offset per flank, shared shape).
The residual of a point is its vertical residual times a slope weight
``1/sqrt(1 + (dh/dx)^2)`` held fixed in the Jacobian; the robust loss is minimised with
its exact gradient and the Gauss-Newton Hessian including the loss's second-order term.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .._numba import _PYTHON
from ._kernels import LOSS_CODES, assemble, lm_trial, normal_equations, weigh
from ._solver_kernels import LMParams, LMProblem, LMSettings, lm_solve, sandwich_cov
from .models import _h_derivatives_omega, h_derivatives

F_SCALE_SIGMA = 2.5     # robust loss scale in noise levels
H_CUT_SIGMA = 2.0       # points where the fitted h is below this many noise levels are cut
_NO_WEIGHTS = np.zeros(0)
_NO_INDEX = np.zeros(0, dtype=np.int64)
_NO_MASK = np.zeros(0, dtype=bool)
_LAM0, _LAM_DOWN, _LAM_UP = 1e-3, 5.0, 4.0   # Marquardt damping: start, on success, on failure
SOLVER_ENGINES = ("auto", "compiled", "python")
_ENGINE: list[str] = []     # this process's choice, once made


def solver_engine() -> str:
    """The fit's solver in this process: ``"compiled"`` (the iteration and the covariance
    each in one compiled call, :mod:`pilevision.fit._solver_kernels`) or ``"python"``
    (Python loops over the small kernels: :func:`_lm_py`,
    :func:`pilevision.fit._covariance._sandwich_py`). The two give the same results to the
    bit; a whole flank fit takes about 3.0 ms of CPU compiled and 4.3 ms in Python (the
    test suite's 16 fit cases), but the compiled solver costs about 15 s of one core to
    compile, once.

    ``PILEVISION_FIT_SOLVER``: ``auto`` (the default: compiled when numba's cache holds
    its machine code for this machine, i.e. after ``pilevision compile``, else python;
    nothing is compiled for it on the way), ``compiled`` or ``python``. Under the python
    kernel engine (``PILEVISION_ENGINE=python``): python.
    """
    if not _ENGINE:
        name = os.environ.get("PILEVISION_FIT_SOLVER", "auto").strip().lower() or "auto"
        if name not in SOLVER_ENGINES:
            raise ValueError(f"PILEVISION_FIT_SOLVER={name!r}: expected one of "
                             f"{', '.join(SOLVER_ENGINES)}")
        if _PYTHON:
            name = "python"
        elif name == "auto":
            from .._compile import _cached
            name = "compiled" if _cached(lm_solve) and _cached(sandwich_cov) else "python"
        _ENGINE.append(name)
    return _ENGINE[0]


# ----------------------------------------------------------------------------- core
class _Problem:
    """Data and settings of one fit; parameters p = [x_p_0 .. x_p_{K-1}, t_r, a]."""

    def __init__(self, x, h_obs, seg, dirs, h_m, tail, sigma, loss, orth, f_scale,
                 straight=()):
        self.x, self.h_obs, self.seg = x, h_obs, seg
        self.K = len(dirs)
        # flanks fitted straight at the shared t_r (a flank that ends at a wall, where
        # the rolling grains stop, has no tail): a per-point mask of the others, or None
        self.straight = tuple(straight)
        self.tailed = (~np.isin(seg, self.straight)) if (tail and self.straight) else None
        self.dpt = np.asarray(dirs, dtype=float)[seg]
        self.h_m, self.tail, self.loss, self.orth = h_m, tail, loss, orth
        self.code = LOSS_CODES[loss]
        self.fixed = None   # a fixed set of points (no tail cut), for the AIC comparison
        self.clip = False   # wedge clipped at the floor (h = max(line, 0))
        self._omega = None  # (active index array, omega there) of the last evaluation
        self.set_sigma(sigma, f_scale)

    def set_sigma(self, sigma, f_scale=F_SCALE_SIGMA):
        self.sigma = sigma
        self.f = f_scale * sigma
        self.h_cut = H_CUT_SIGMA * sigma

    def s_all(self, p):
        K = self.K
        xp = p[0] if K == 1 else p[:K][self.seg]
        return self.dpt * (self.x - xp)

    def active(self, p, s=None):
        """Points where the curve at p is above the cut (h is monotone in s)."""
        K = self.K
        if self.fixed is not None:
            return self.fixed
        s = self.s_all(p) if s is None else s
        if self.h_cut >= self.h_m:
            return np.zeros(0, dtype=np.intp)
        a = p[K + 1] if self.tail else 0.0
        s_cut = (self.h_m - self.h_cut) / p[K]
        if a > 0:
            s_tail = s_cut + a / p[K] * math.log(self.h_m / self.h_cut)
            if self.tailed is not None:
                return np.flatnonzero(s <= np.where(self.tailed, s_tail, s_cut))
            s_cut = s_tail
        return np.flatnonzero(s <= s_cut)

    def state(self, p, active=None, wts=None):
        """Residuals, Jacobian, cost on ``active`` (default: the cut at p).

        Slope weights from p unless ``wts`` is given.
        """
        K = self.K
        s = self.s_all(p)
        if active is None:
            active = self.active(p, s)
        sa = s[active]
        da = self.dpt[active]
        a = p[K + 1] if self.tail else 0.0
        if a > 0:
            # omega at the previous evaluation's parameters, a warm start (same points)
            w0 = self._omega[1] if (self._omega is not None and self._omega[0] is active) \
                else None
            h, dh_ds, dh_dt, dh_da, w = _h_derivatives_omega(sa, self.h_m, p[K], a, w0)
            self._omega = (active, w)
            if self.tailed is not None:
                line = ~self.tailed[active]
                t = float(p[K])
                h[line], dh_ds[line], dh_dt[line], dh_da[line] = \
                    self.h_m - t * sa[line], -t, -sa[line], 0.0
        elif not self.tail:
            # the wedge: a is not a parameter, so dh/da is never used
            t = float(p[K])
            h = self.h_m - t * sa
            dh_ds, dh_dt, dh_da = np.full(sa.size, -t), -sa, np.zeros(sa.size)
        else:
            h, dh_ds, dh_dt, dh_da = h_derivatives(sa, h_m=self.h_m, t_r=p[K], a=0.0)
        if self.clip:
            below = h < 0
            if np.any(below):
                h, dh_ds, dh_dt, dh_da = (np.where(below, 0.0, v)
                                          for v in (h, dh_ds, dh_dt, dh_da))
        J, dh, m = assemble(self.seg[active], da, self.h_obs[active], h, dh_ds, dh_dt, dh_da, K)
        st = {"J0": J, "dh": dh, "m": m, "active": active}
        return self.weigh(st, wts)

    def weigh(self, st, wts=None):
        """(Re)apply slope weights (fresh from the state's slopes if ``wts`` is None)."""
        r, J, wts, rho1, dpsi, cost = weigh(st["dh"], st["J0"], st["m"],
                                          _NO_WEIGHTS if wts is None else wts, wts is None,
                                          self.orth, self.code, float(self.f))
        return dict(st, r=r, J=J, wts=wts, rho1=rho1, dpsi=dpsi, cost=cost,
                    finite=math.isfinite(cost))


def _lm(prob, p0, free, lo, hi, max_iter=60, xtol=1e-10, ftol=1e-13):
    """Projected, iteratively reweighted Levenberg-Marquardt. Returns (p, state, info):
    :func:`_lm_compiled` or :func:`_lm_py` (the same to the bit), by :func:`solver_engine`.
    """
    if solver_engine() == "python":
        return _lm_py(prob, p0, free, lo, hi, max_iter, xtol, ftol)
    return _lm_compiled(prob, p0, free, lo, hi, max_iter, xtol, ftol)


def _lm_compiled(prob, p0, free, lo, hi, max_iter=60, xtol=1e-10, ftol=1e-13):
    """The iteration of :func:`_lm_py` compiled whole
    (:func:`pilevision.fit._solver_kernels.lm_solve`): the same steps, states and warm
    starts of omega, to the bit, a few times faster (the Python loop spends most of its
    time calling the small kernels)."""
    fixed = prob.fixed
    warm = fixed is not None and prob._omega is not None and prob._omega[0] is fixed
    f64 = np.ascontiguousarray
    res = lm_solve(
        LMProblem(f64(prob.x, dtype=float), f64(prob.h_obs, dtype=float),
                  f64(prob.seg, dtype=np.int64), f64(prob.dpt, dtype=float), int(prob.K),
                  float(prob.h_m), bool(prob.tail),
                  _NO_MASK if prob.tailed is None else f64(prob.tailed, dtype=bool),
                  prob.tailed is not None,
                  _NO_INDEX if fixed is None else f64(fixed, dtype=np.int64),
                  fixed is not None, bool(prob.clip), float(prob.h_cut), bool(prob.orth),
                  int(prob.code), float(prob.f), prob._omega[1] if warm else _NO_WEIGHTS,
                  warm),
        LMParams(f64(p0, dtype=float), f64(free, dtype=bool), f64(lo, dtype=float),
                 f64(hi, dtype=float)),
        LMSettings(int(max_iter), float(xtol), float(ftol), _LAM0, _LAM_DOWN, _LAM_UP))
    act = fixed if fixed is not None else res.act   # the same array, as the loop keeps it
    w = res.w
    if res.w_ok and w.size == act.size and w.size:
        prob._omega = (act, w)
    elif prob.tail:
        prob._omega = None
    s = res.st
    st = {"J0": s.J0, "dh": s.dh, "m": s.m, "active": act, "r": s.r, "J": s.J,
          "wts": s.wts, "rho1": s.rho1, "dpsi": s.dpsi, "cost": s.cost,
          "finite": math.isfinite(s.cost)}
    return res.p, st, {"iterations": int(res.iterations), "converged": bool(res.converged)}


def _lm_py(prob, p0, free, lo, hi, max_iter=60, xtol=1e-10, ftol=1e-13):
    """The Levenberg-Marquardt of :func:`_lm` as a Python loop over the small kernels
    (nothing of it to compile but them)."""
    p = p0.copy()
    st = prob.state(p)
    lam, it, converged = _LAM0, 0, False
    for it in range(1, max_iter + 1):  # noqa: B007
        if st["active"].size < 2:
            break
        # exact gradient; Gauss-Newton Hessian with the robust second-order term
        # (psi' = rho' + 2 z rho'', floored to stay positive definite)
        g, A = normal_equations(st["J"], st["r"], st["rho1"], st["dpsi"], free)
        accepted = False
        while lam < 1e12:
            ok, trial, pred = lm_trial(A, g, lam, p, free, lo, hi)
            if not ok:
                lam *= 10.0
                continue
            if 0.0 <= pred <= ftol * st["cost"]:
                # the step cannot lower the cost by more than ftol: converged, without
                # spending an evaluation on it
                converged = accepted = True
                break
            cand = prob.state(trial, st["active"], st["wts"])
            if cand["finite"] and cand["cost"] <= st["cost"]:
                accepted = True
                dp = np.abs(trial - p)
                dcost = st["cost"] - cand["cost"]
                p = trial
                # the tail cut follows the fit, but is frozen after a while so that a
                # point sitting on the threshold cannot make the iteration cycle
                new_active = prob.active(p) if it < 12 else st["active"]
                same = (new_active.size == st["active"].size
                        and np.array_equal(new_active, st["active"]))
                # fresh slope weights (and tail cut) at the new p
                st = prob.weigh(cand) if same else prob.state(p, new_active)
                lam = max(lam / _LAM_DOWN, 1e-12)
                small = np.all(dp <= xtol * (np.abs(p) + xtol)) or dcost <= ftol * cand["cost"]
                converged = bool(small and same)
                break
            if 0.0 <= pred <= ftol * st["cost"] or np.all(np.abs(trial - p)
                                                          <= xtol * (np.abs(p) + xtol)):
                # a step this small (or this little predicted gain) that does not lower
                # the cost: the optimum is reached and rounding decides the comparison.
                # (A negative prediction is no such sign: a step clipped at a bound need
                # not descend; more damping shortens it. Taken for convergence, it stopped
                # small-tail fits at their start: v 0.15 for 2 cm/s, "no tail".)
                converged = True
                break
            lam *= _LAM_UP
        if not accepted or converged:
            converged = converged or (not accepted and np.linalg.norm(g) <= 1e-8 * (1 + st["cost"]))
            break
    return p, st, {"iterations": int(it), "converged": bool(converged)}
