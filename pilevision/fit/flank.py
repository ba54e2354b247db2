"""Fit surface-shape models to the flank of a pile, with honest uncertainties.

The fit works in the explicit form ``h(x)`` of :mod:`pilevision.fit.models` with the peak
height ``h_m`` taken from the data and the curve's offset ``x_p``, ``t_r = tan(theta_c)``
(unless the angle is fixed) and the shape length ``a`` fitted (see the notes of
:mod:`pilevision.fit.models`: ``h_m`` and ``x_p`` cannot both be fitted on one flank).

Method
------
- Residuals: the vertical residual divided by ``sqrt(1 + (dh/dx)^2)``, i.e. the distance
  from the curve along its normal (errors in x and h treated alike). The slope weights are
  evaluated at the current estimate and held fixed in the Jacobian ("weights from the local
  slope"): minimising the exact orthogonal distance would favour steeper curves when the
  noise is vertical.
- Robust loss (``soft_l1`` by default, or ``huber``, ``cauchy``, ``linear``) with a scale of
  ``F_SCALE_SIGMA`` noise levels, minimised by Levenberg-Marquardt with the analytic
  Jacobian (iteratively reweighted: the gradient is exact).
- The far tail: points where the *fitted curve* lies below ``H_CUT_SIGMA`` noise levels
  are left out (cutting on the model, not the noisy data, avoids truncation bias); the set
  is updated as the fit moves.
- Covariance: the robust sandwich ``A^-1 B A^-1`` (``A = sum psi' J J^T``; ``B`` the sum
  of ``psi^2 J J^T`` per point plus lagged ``J J^T`` products weighted by the noise's
  autocorrelation along each flank, estimated from the residuals and corrected for what
  the fit removes from them), which stays right when the noise is not uniform and when it
  is correlated along the contour, as edges traced on neighbouring image columns are.
  ``bootstrap=N`` refits N block-bootstrap resamples (blocks of neighbouring points, as
  long as the residuals stay correlated) and reports their spread instead.
- Tail or not: the wedge and the tail model are both fitted and compared by AIC on the
  same points; ``has_tail`` when ``delta_aic_tail > TAIL_DELTA_AIC``. A tail model asked
  for on a straight flank gives ``success=False`` (flag ``no_tail``), with the fitted values
  kept for diagnosis.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from .._stats import median
from ._kernels import LOSS_CODES, edge_shift, wedge_line
from ._lsq import F_SCALE_SIGMA, H_CUT_SIGMA, _lm, _noise_from_data, _Problem, _sandwich
from .models import get_model, guess_shape, h_of_x

__all__ = ["FitFlag", "Param", "FitResult", "fit_flank", "fit_profile",
           "TAIL_DELTA_AIC", "H_CUT_SIGMA", "F_SCALE_SIGMA", "MIN_POINTS"]

TAIL_DELTA_AIC = 10.0   # AIC(wedge) - AIC(tail) above which the tail is real
MIN_POINTS = 10         # fewer used points than this: failed fit
#: sub-pixel edge systematic (px) of the profile tracer, common to neighbouring points:
#: measured on renders, the tracer's heights are biased by 0.02-0.05 px (tests/test_profile)
EDGE_SYSTEMATIC_PX = 0.05
#: ``flank="both"``: a toward flank whose last point above the floor is this close to the
#: wall ends at the wall and is fitted straight (a tail, a few times a, would need room)
WALL_GAP_CM = 1.0
_A_MIN_REL = 1e-7       # lower bound of a, relative to h_m
_LOSSES = ("linear", "soft_l1", "huber", "cauchy")
_Z95 = 1.959963984540054


class FitFlag(enum.IntFlag):
    """Bit flags of fit outcomes (photutils style); ``FitResult.flags`` holds their names."""

    NO_CONVERGENCE = 1
    NO_COVARIANCE = 2
    AT_BOUND = 4
    FEW_POINTS = 8
    BAD_INPUT = 16
    NO_GAMMA = 32
    NO_TAIL = 64
    NOISE_ESTIMATED = 128
    DROPPED_POINTS = 256
    BOOTSTRAP = 512
    BOOTSTRAP_FAILURES = 1024
    TOWARD_FLANK_DROPPED = 2048
    TOWARD_FLANK_STRAIGHT = 4096
    TOWARD_SHAPE_UNDECIDED = 8192
    TOWARD_FLANK_AT_WALL = 16384


@dataclass(frozen=True)
class Param:
    """One parameter: value, standard error, 95 % interval, free or fixed, at a bound.

    A fixed (given or measured) parameter has ``free=False``, ``stderr=0`` and a
    zero-width interval: its value is an assumption. A free parameter whose error is
    unknown has ``stderr=NaN`` (and a flag on the result).
    """

    value: float
    stderr: float
    ci95: tuple
    free: bool
    at_bound: bool
    unit: str

    def to_dict(self) -> dict:
        return {"value": self.value, "stderr": self.stderr, "ci95": list(self.ci95),
                "free": self.free, "at_bound": self.at_bound, "unit": self.unit}


_NAN = float("nan")
_NO_MASK = np.zeros(0, dtype=bool)


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_flank` / :func:`fit_profile`.

    Lengths in cm, angles in degrees, velocities in cm/s, gamma in 1/s. ``a_cm = v/gamma``
    (BCRE) is the shape length, ``tail_length_cm = a/t_r`` the log coefficient ``l_e``.
    ``v_cm_s`` is ``gamma * a (+ u)``: it scales with the gamma assumed and its error
    excludes gamma's. Failed fits have ``success=False``, a ``message`` and ``flags``.
    """

    model: str
    params: dict
    angle_deg: float = _NAN
    angle_err_deg: float = _NAN
    t_r: float = _NAN
    a_cm: float = _NAN
    a_err_cm: float = _NAN
    tail_length_cm: float = _NAN
    tail_length_err_cm: float = _NAN
    v_cm_s: float = _NAN
    v_err_cm_s: float = _NAN
    gamma_per_s: float = _NAN
    u_cm_s: float = _NAN
    R_m_cm: float = _NAN
    R_m_err_cm: float = _NAN
    x_p_cm: float = _NAN
    x_p_err_cm: float = _NAN
    h_m_cm: float = _NAN
    noise_cm: float = _NAN
    rms_residual_cm: float = _NAN
    redchi: float = _NAN
    aic: float = _NAN
    bic: float = _NAN
    n_points: int = 0
    n_used: int = 0
    success: bool = False
    message: str = ""
    flags: tuple = ()
    has_tail: bool | None = None
    delta_aic_tail: float = _NAN
    direction: int = 1
    flank: str = "away"
    uncertainty: str = "covariance"
    stderr_covariance: dict = field(default_factory=dict)
    n_iterations: int = 0
    curves: tuple = ()      # ((direction, x_p_cm, tailed), ...) one per fitted flank
    edge_systematic_cm: float = 0.0  # height systematic included in the errors (cm)

    def __bool__(self) -> bool:
        return bool(self.success)

    @property
    def flag_bits(self) -> FitFlag:
        """The flags as a :class:`FitFlag` bit set."""
        out = FitFlag(0)
        for name in self.flags:
            out |= FitFlag[name.upper()]
        return out

    def h_fit(self, x_cm) -> np.ndarray:
        """The fitted curve h (cm) at cell coordinates ``x_cm`` (NaN for a failed fit).

        With both flanks fitted, the lower of the two curves (the peaked surface).
        """
        x = np.asarray(x_cm, dtype=float)
        if not self.curves or not np.isfinite(self.t_r):
            return np.full(x.shape, np.nan)
        a = self.a_cm if np.isfinite(self.a_cm) else 0.0
        hs = [h_of_x(x, x_p=xp, h_m=self.h_m_cm, t_r=self.t_r, a=a if tailed else 0.0,
                     direction=d)
              for d, xp, tailed in self.curves]
        return np.minimum.reduce(hs) if len(hs) > 1 else hs[0]

    def summary(self) -> dict:
        """A JSON-ready dict of the result (NaN kept as NaN)."""
        out = {}
        for k in ("model", "angle_deg", "angle_err_deg", "t_r", "a_cm", "a_err_cm",
                  "tail_length_cm", "tail_length_err_cm", "v_cm_s", "v_err_cm_s",
                  "gamma_per_s", "u_cm_s", "R_m_cm", "R_m_err_cm", "x_p_cm", "x_p_err_cm",
                  "h_m_cm", "noise_cm", "rms_residual_cm", "redchi", "aic", "bic",
                  "n_points", "n_used", "success", "message", "has_tail", "delta_aic_tail",
                  "direction", "flank", "uncertainty", "n_iterations",
                  "edge_systematic_cm"):
            v = getattr(self, k)
            out[k] = v.item() if isinstance(v, np.generic) else v
        out["flags"] = list(self.flags)
        out["params"] = {k: p.to_dict() for k, p in self.params.items()}
        out["stderr_covariance"] = dict(self.stderr_covariance)
        out["h_m_source"] = "measured (peak of the profile); x_p fitted"
        out["v_note"] = (f"v = gamma*a + u scales with the gamma assumed "
                         f"(gamma_per_s = {self.gamma_per_s}); v_err excludes gamma's error")
        return out


def _ic(prob, st, k):
    """AIC and BIC from the robust cost (equal to RSS/2 for inliers)."""
    return _aic_bic(st["active"].size, st["cost"], k)


def _aic_bic(n, cost, k):
    """AIC and BIC of a fit of ``k`` parameters to ``n`` points with robust ``cost``."""
    if n <= k:          # nothing left to compare: no evidence either way
        return _NAN, _NAN
    rss = max(2.0 * cost, 1e-300)
    base = n * math.log(rss / n)
    return base + 2 * k, base + k * math.log(n)


def _fit_core(x, h, seg, dirs, h_m, tail, t_fixed, t_start, sigma, est_noise, loss, orth,
              p0=None, fixed=None, quick=False, straight=()):
    """One robust fit. ``quick``: the auxiliary fits (the wedge-versus-tail AIC, the edge
    systematic's shift) need the optimum to ~1e-7 and no covariance. ``straight``: flanks
    (indices) fitted straight at the shared t_r (see :func:`_ends_at_wall`)."""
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
    aic, bic = _ic(prob, st, int(free.sum()))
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


def _check_args(model, gamma_per_s, angle_deg, angle_guess_deg, u_cm_s, noise_cm, loss,
                bootstrap, direction=1):
    m = get_model(model)
    if gamma_per_s is not None and not (np.isfinite(gamma_per_s) and gamma_per_s > 0):
        raise ValueError(f"gamma_per_s must be a positive number or None, got {gamma_per_s!r}")
    for name, val in (("angle_deg", angle_deg), ("angle_guess_deg", angle_guess_deg)):
        if val is not None and not (np.isfinite(val) and 0 < val < 90):
            raise ValueError(f"{name} must be in (0, 90) degrees or None, got {val!r}")
    if not np.isfinite(u_cm_s):
        raise ValueError(f"u_cm_s must be finite, got {u_cm_s!r}")
    if noise_cm is not None and np.isfinite(noise_cm) and noise_cm <= 0:
        raise ValueError(f"noise_cm must be positive or None, got {noise_cm!r}")
    if loss not in _LOSSES:
        raise ValueError(f"loss must be one of {_LOSSES}, got {loss!r}")
    if int(bootstrap) != bootstrap or bootstrap < 0 or bootstrap == 1:
        raise ValueError(f"bootstrap must be 0 (none) or a number of resamples >= 2, got "
                         f"{bootstrap!r}")
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    return m


def _failed(model, message, flags, *, n_points=0, h_m=_NAN, gamma=_NAN, u=_NAN,
            direction=1, flank="away"):
    return FitResult(model=model.name, params={}, n_points=int(n_points), h_m_cm=float(h_m),
                     gamma_per_s=float(gamma), u_cm_s=float(u), success=False,
                     message=message, flags=tuple(sorted(set(flags))), direction=direction,
                     flank=flank)


def fit_flank(x_cm, h_cm, *, h_m_cm, direction=+1, model="bcre", gamma_per_s=None,
              angle_deg=None, angle_guess_deg=None, u_cm_s=0.0, noise_cm=None,
              loss="soft_l1", bootstrap=0, seed=None, residual="orthogonal",
              compare_tail=True, edge_systematic_cm=0.0) -> FitResult:
    """Fit one flank of a pile with a surface-shape model.

    Parameters
    ----------
    x_cm, h_cm : array_like, shape (n,)
        Cell coordinates (cm) of the flank's points (any order; NaN points are dropped).
    h_m_cm : float
        Peak height (cm), measured on the profile; ``x_p`` is fitted.
    direction : {+1, -1}
        +1 when the flank runs to increasing x from the peak (``s = direction*(x - x_p)``).
    model : {"wedge", "alonso-herrmann", "bcre", "bcre-growth"}
    gamma_per_s : float, optional
        Rate gamma (1/s) for the BCRE models. None: ``v`` is NaN (flag ``no_gamma``),
        ``a_cm`` and ``tail_length_cm`` are still reported.
    angle_deg : float, optional
        Fixed angle of repose (the paper's procedure); None fits it.
    angle_guess_deg : float, optional
        Starting angle when fitted (e.g. a material preset); default from the data.
    u_cm_s : float
        Front velocity u (cm/s) of the ``bcre-growth`` model (a = (v - u)/gamma).
    noise_cm : float, optional
        Noise of a point normal to the surface (cm). None or NaN: estimated from the data.
    loss : {"soft_l1", "huber", "cauchy", "linear"}
    bootstrap : int
        Number of bootstrap refits (moving blocks of neighbouring points along the flank,
        as long as the residuals stay correlated); > 0 replaces the covariance errors by
        the bootstrap spread and percentile intervals, the edge systematic added in
        quadrature (``stderr_covariance`` keeps the others).
    seed : int, optional
        Seed of the bootstrap (None: 0, so that the same call gives the same errors).
    residual : {"orthogonal", "vertical"}
        Slope-weighted (normal distance) or plain vertical residuals.
    compare_tail : bool
        Also fit the alternative (wedge vs tail) to fill ``has_tail``/``delta_aic_tail``.
    edge_systematic_cm : float
        A systematic error (cm) common to every point's height, as a sub-pixel edge tracer
        has (``fit_profile`` sets it from the profile's calibration, see
        ``EDGE_SYSTEMATIC_PX``). Its effect is found by refitting with every height (and
        h_m, measured on the same edges) shifted by it (to first order), and added to the
        covariance as a
        rank-one term (recorded in ``FitResult.edge_systematic_cm``).

    Returns
    -------
    FitResult
        Never raises for degenerate data: ``success=False`` with ``message`` and ``flags``.

    Raises
    ------
    ValueError
        For an unknown model or loss, a non-positive gamma, an angle outside (0, 90) ...

    Examples
    --------
    >>> import numpy as np
    >>> from pilevision.fit.models import h_of_x
    >>> x = np.linspace(4.0, 25.0, 2000)
    >>> h = h_of_x(x, x_p=4.0, h_m=15.0, t_r=1.0, a=0.5)
    >>> r = fit_flank(x, h + 0.01 * np.random.default_rng(0).normal(size=x.size),
    ...               h_m_cm=15.0, gamma_per_s=23.0, angle_deg=45.0)
    >>> bool(abs(r.v_cm_s - 11.5) < 0.2)
    True
    """
    x = np.asarray(x_cm, dtype=float).ravel()
    h = np.asarray(h_cm, dtype=float).ravel()
    if x.shape != h.shape:
        raise ValueError(f"x_cm and h_cm must have the same length, got {x.size} and {h.size}")
    return _fit([(x, h, direction)], h_m_cm=h_m_cm, model=model, gamma_per_s=gamma_per_s,
                angle_deg=angle_deg, angle_guess_deg=angle_guess_deg, u_cm_s=u_cm_s,
                noise_cm=noise_cm, loss=loss, bootstrap=bootstrap, seed=seed,
                residual=residual, compare_tail=compare_tail, flank="given",
                edge_systematic_cm=edge_systematic_cm)


def fit_profile(profile, *, flank="away", **kw) -> FitResult:
    """Fit a :class:`pilevision.profile.surface.Profile`'s flank(s).

    ``h_m_cm`` and ``noise_cm`` come from the profile unless given in ``kw``; the other
    keywords are those of :func:`fit_flank`. ``flank="both"`` fits the two flanks jointly:
    one ``t_r`` and one ``a`` shared, one offset per flank (``x_p_cm`` for the away flank,
    ``x_p_toward_cm`` in ``params``); ``direction`` is then the away flank's.
    A toward flank that ends at the cell's wall (:func:`_ends_at_wall`) has no tail: it is
    fitted straight at the shared ``t_r``; a free one straight or with the shared tail, as
    its data say (:func:`_straighter_toward`); flag ``toward_flank_straight``.
    ``flank="toward"`` alone on such a flank is flagged ``toward_flank_at_wall``, and a
    model with a tail fails there (a tail fitted on it was noise: v 61 cm/s for none).
    The uncertainties include the edge tracer's systematic (``EDGE_SYSTEMATIC_PX`` pixels,
    converted with the profile's calibration), with the calibration's own
    ``uncertainty_cm`` added in quadrature, unless ``edge_systematic_cm`` is given. The
    fitted angle's error also includes what the corners' uncertainty does to the angle
    (a corner off tilts the cell's frame: :meth:`Calibration.slope_angle_error_deg`);
    it dominates for a straight wedge, whose angle errors were 3x too small without it.
    """
    res = _fit_profile(profile, flank=flank, **kw)
    cal = getattr(profile, "calibration", None)
    if cal is None or "angle_deg" not in res.params or not res.params["angle_deg"].free:
        return res
    t = math.tan(math.radians(res.angle_deg))
    if not (math.isfinite(t) and t > 0 and math.isfinite(res.x_p_cm)
            and hasattr(cal, "slope_angle_error_deg")):
        return res
    h = np.array([0.9, 0.4]) * res.h_m_cm       # the straight part of the flank
    x = res.x_p_cm + res.direction * (res.h_m_cm - h) / t
    sys_deg = cal.slope_angle_error_deg(x, h)
    if not sys_deg > 0:
        return res
    prm = res.params["angle_deg"]
    err = math.hypot(prm.stderr, sys_deg) if math.isfinite(prm.stderr) else prm.stderr
    lo, hi = prm.ci95
    w = _Z95 * sys_deg
    ci = (prm.value - math.hypot(prm.value - lo, w), prm.value + math.hypot(hi - prm.value, w))
    params = dict(res.params)
    params["angle_deg"] = Param(prm.value, err, ci, prm.free, prm.at_bound, prm.unit)
    cov = dict(res.stderr_covariance or {})
    if "angle_deg" in cov and math.isfinite(cov["angle_deg"]):
        cov["angle_deg"] = math.hypot(cov["angle_deg"], sys_deg)
    return _replace(res, params=params, angle_err_deg=err, stderr_covariance=cov)


def _fit_profile(profile, *, flank="away", **kw) -> FitResult:
    if flank not in ("away", "toward", "both"):
        raise ValueError(f"flank must be 'away', 'toward' or 'both', got {flank!r}")
    kw.setdefault("h_m_cm", profile.h_m_cm)
    kw.setdefault("noise_cm", getattr(profile, "noise_cm", None))
    cal = getattr(profile, "calibration", None)
    if cal is not None:
        # the heights are measured from the calibration's floor line: its uncertainty is
        # theirs too, common to all points (large when the pile hides most of the floor)
        sys_cm = EDGE_SYSTEMATIC_PX / float(cal.px_per_cm_h)
        cal_cm = float(getattr(cal, "uncertainty_cm", math.nan))
        if math.isfinite(cal_cm) and cal_cm > 0:
            sys_cm = math.hypot(sys_cm, cal_cm)
        kw.setdefault("edge_systematic_cm", sys_cm)
    kw.pop("direction", None)
    away = int(profile.away)
    which = ("away", "toward") if flank == "both" else (flank,)
    flanks = []
    for w in which:
        xf, hf = profile.flank(w)
        flanks.append((np.asarray(xf, dtype=float).ravel(), np.asarray(hf, dtype=float).ravel(),
                       away if w == "away" else -away))
    if flank == "both":
        xt, ht, _ = flanks[1]
        short = int(np.count_nonzero(np.isfinite(xt) & np.isfinite(ht))) < MIN_POINTS
        straight = (1,) if _ends_at_wall(profile, flanks[1][0]) else "choose"
        res = None if short else _fit(flanks, flank=flank, straight=straight, **kw)
        if res is not None and len(res.curves) > 1 and res.curves[0][2] \
                and not res.curves[1][2]:
            res = _replace(res, flags=tuple(sorted(set(res.flags) | {"toward_flank_straight"})))
        if res is None or (not res.success and "bad_input" in res.flags):
            # a pile against a wall: too little of the toward flank to fit; the away
            # flank alone, said so
            alone = _fit(flanks[:1], flank="away", **kw)
            if res is None or alone.success:
                why = (f"fewer than {MIN_POINTS} points" if short
                       else "no starting values on it")
                msg = f"toward flank dropped ({why}): the away flank alone; {alone.message}"
                return _replace(alone, flags=tuple(sorted(set(alone.flags)
                                                          | {"toward_flank_dropped"})),
                                message=msg)
        return res
    res = _fit(flanks, flank=flank, **kw)
    if flank == "toward" and _ends_at_wall(profile, flanks[0][0]):
        changes = {"flags": tuple(sorted(set(res.flags) | {"toward_flank_at_wall"}))}
        if get_model(res.model).has_tail and (res.success or "no_tail" in res.flags):
            changes["success"] = False
            changes["message"] = (
                "the toward flank runs into the wall before the floor: the wall stops the "
                "rolling grains, so that flank has no tail and no v to measure (a tail "
                "fitted on it is noise); fit the away flank, or model='wedge' for its "
                "angle (values kept for diagnosis)")
        res = _replace(res, **changes)
    return res


def _ends_at_wall(profile, x_toward) -> bool:
    """Whether the toward flank runs into the cell's wall (its last point above the floor
    lies within ``WALL_GAP_CM`` of the wall) rather than reaching the floor well before it.

    Grains rolling down such a flank are stopped by the wall and fill the space against
    it: that flank forms no tail and stands straight at the angle of repose (the paper's
    pile, poured near the left wall; ``pilevision.synth.scenes`` draws it so). Fitted with the
    away flank's tail it biased the shared tail length: v 8-22 % high on 8 of 33 random
    renders. A profile without a calibration (no wall known) says False; a flank not at
    the wall gets its shape from its data (:func:`_straighter_toward`).
    """
    cal = getattr(profile, "calibration", None)
    x = np.asarray(x_toward, dtype=float)       # ordered from the peak outward
    x = x[np.isfinite(x)]
    if cal is None or not x.size:
        return False
    # the flank's end: where its points first leave a gap of more than WALL_GAP_CM (a few
    # stray grains by the wall beyond its foot are not the flank)
    gap = np.flatnonzero(np.abs(np.diff(x)) > WALL_GAP_CM)
    end = x[gap[0]] if gap.size else x[-1]
    wall = 0.0 if profile.away > 0 else float(cal.cell_w_cm)
    return bool(abs(end - wall) <= WALL_GAP_CM)


def _straighter_toward(main, x, h, seg, dirs, h_m, t_fixed, t_start, est_noise, loss, orth):
    """``flank="both"`` with a toward flank whose foot is free (not at a wall): the data
    decide whether it shares the tail or stands straight to a sharp foot (the renderer
    draws it so). The two fits have the same parameters; their robust costs are compared
    on the same points (those measured above the noise floor) at the same noise level
    (the lower of the two fits' when the noise is estimated: a misfit inflates it).
    Returns ``(fit, decided)``: ``decided`` False when the straight fit did not converge
    (the shared tail is kept, flagged ``toward_shape_undecided``)."""
    alt = _fit_core(x, h, seg, dirs, h_m, True, t_fixed, t_start, main["prob"].sigma,
                    est_noise, loss, orth, straight=(1,))
    if alt is None or not alt["converged"]:
        return main, False
    sigma = min(main["prob"].sigma, alt["prob"].sigma)
    idx = np.flatnonzero(h > H_CUT_SIGMA * sigma)

    def cost(fit):
        q = fit["prob"]
        s0 = q.sigma
        q.fixed = idx
        q.set_sigma(sigma)
        try:
            return q.state(fit["p"])["cost"]
        finally:
            q.fixed = None
            q.set_sigma(s0)

    return (alt if cost(alt) < cost(main) else main), True


def _fit(flanks, *, h_m_cm, model="bcre", gamma_per_s=None, angle_deg=None,
         angle_guess_deg=None, u_cm_s=0.0, noise_cm=None, loss="soft_l1", bootstrap=0,
         seed=None, residual="orthogonal", compare_tail=True, flank="away",
         edge_systematic_cm=0.0, straight=()):
    # straight: flank indices fitted straight, or "choose" (the toward flank's shape by
    # the data: _straighter_toward)
    mdl = _check_args(model, gamma_per_s, angle_deg, angle_guess_deg, u_cm_s, noise_cm, loss,
                      bootstrap, flanks[0][2])
    if residual not in ("orthogonal", "vertical"):
        raise ValueError(f"residual must be 'orthogonal' or 'vertical', got {residual!r}")
    gamma = float(gamma_per_s) if gamma_per_s is not None else _NAN
    u = float(u_cm_s) if mdl.name == "bcre-growth" else 0.0
    dirs = [d for _, _, d in flanks]
    flags = set()
    xs, hs, segs = [], [], []
    for k, (xf, hf, _) in enumerate(flanks):
        ok = np.isfinite(xf) & np.isfinite(hf)
        if not np.all(ok):
            flags.add("dropped_points")
        xs.append(xf[ok])
        hs.append(hf[ok])
        segs.append(np.full(int(ok.sum()), k))
    x, h, seg = np.concatenate(xs), np.concatenate(hs), np.concatenate(segs)
    n_points = x.size
    common = {"n_points": n_points, "gamma": gamma, "u": u, "direction": dirs[0],
              "flank": flank}
    h_m = float(h_m_cm) if h_m_cm is not None else _NAN
    common["h_m"] = h_m
    if not (np.isfinite(h_m) and h_m > 0):
        return _failed(mdl, f"peak height h_m_cm must be a positive number, got {h_m_cm!r}",
                       flags | {"bad_input"}, **common)
    if n_points < MIN_POINTS:
        return _failed(mdl, f"only {n_points} finite points on the flank (need {MIN_POINTS})",
                       flags | {"few_points"}, **common)
    est_noise = noise_cm is None or not np.isfinite(noise_cm)
    sigma = _noise_from_data(x, h, seg) if est_noise else float(noise_cm)
    if est_noise:
        flags.add("noise_estimated")
        if not (sigma > 0):
            sigma = 1e-6 * h_m
    above = h > H_CUT_SIGMA * sigma
    if int(above.sum()) < MIN_POINTS:
        return _failed(mdl, f"only {int(above.sum())} points above {H_CUT_SIGMA:g} noise "
                       f"levels ({H_CUT_SIGMA * sigma:.3g} cm); h <= 0 or too few points",
                       flags | {"few_points"}, **common)
    if np.ptp(h[above]) < 5 * sigma:
        return _failed(mdl, "the flank spans less than 5 noise levels in height",
                       flags | {"bad_input"}, **common)
    t_fixed = math.tan(math.radians(angle_deg)) if angle_deg is not None else None
    t_start = math.tan(math.radians(angle_guess_deg)) if angle_guess_deg is not None else None
    orth = residual == "orthogonal"
    choose = straight == "choose" and mdl.has_tail
    main = _fit_core(x, h, seg, dirs, h_m, mdl.has_tail, t_fixed, t_start, sigma, est_noise,
                     loss, orth, straight=() if straight == "choose" else straight)
    if choose and main is not None:
        main, decided = _straighter_toward(main, x, h, seg, dirs, h_m, t_fixed, t_start,
                                           est_noise, loss, orth)
        if not decided:
            flags.add("toward_shape_undecided")
    if main is None:
        return _failed(mdl, "no starting values: the points do not look like a flank",
                       flags | {"bad_input"}, **common)
    if int(main["state"]["active"].size) < MIN_POINTS:
        return _failed(mdl, "fewer than MIN_POINTS points above the noise floor after the fit",
                       flags | {"few_points"}, **common)
    if edge_systematic_cm and edge_systematic_cm > 0:
        _add_edge_systematic(main, float(edge_systematic_cm))
    result = _build(mdl, main, x, h, seg, dirs, h_m, gamma, u, flags, common,
                    edge_systematic_cm=float(edge_systematic_cm) if "C_stat" in main else 0.0)
    if compare_tail:
        result = _with_tail_test(result, mdl, main, x, h, seg, dirs, h_m, t_fixed, t_start,
                                 est_noise, loss, orth)
    if bootstrap and result.success:
        result = _bootstrap(result, mdl, main, x, h, seg, dirs, h_m, gamma, u, t_fixed,
                            int(bootstrap), seed, loss, orth)
    return result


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
                          np.ascontiguousarray(prob.h[act], dtype=float), st["dh"], a,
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


def _replace(result, **changes):
    """``dataclasses.replace`` for a :class:`FitResult` (every field set by ``__init__``, no
    ``__post_init__``): its attributes copied and the changes set, without the 37-field
    ``__init__`` of a frozen dataclass (a twentieth of the time; a fit makes two)."""
    unknown = changes.keys() - result.__dataclass_fields__.keys()
    if unknown:
        raise TypeError(f"FitResult has no field(s) {sorted(unknown)}")
    new = object.__new__(type(result))
    attrs = new.__dict__
    attrs.update(result.__dict__)
    attrs.update(changes)
    return new


def _block_length(main) -> int:
    """Moving-block length for the bootstrap: twice the number of lags over which the
    main fit's residuals stay correlated (1 for independent noise)."""
    from ._lsq import _along_flanks, _residual_correlation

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
