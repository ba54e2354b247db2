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

import math

import numpy as np

from .._stats import robust_sd
from ..flags import codes
from ._bootstrap import _bootstrap
from ._core import _add_edge_systematic, _build, _fit_core
from ._covariance import _noise_from_data
from ._lsq import F_SCALE_SIGMA, H_CUT_SIGMA
from ._tail import TAIL_DELTA_AIC, _with_tail_test
from .models import get_model
from .result import _NAN, _Z95, FitFlag, FitResult, Param, _failed, _replace

__all__ = ["FitFlag", "Param", "FitResult", "fit_flank", "fit_profile",
           "TAIL_DELTA_AIC", "H_CUT_SIGMA", "F_SCALE_SIGMA", "MIN_POINTS"]

MIN_POINTS = 10         # fewer used points than this: failed fit
#: sub-pixel edge systematic (px) of the profile tracer, common to neighbouring points:
#: measured on renders, the tracer's heights are biased by 0.02-0.05 px (tests/profile)
EDGE_SYSTEMATIC_PX = 0.05
#: ``flank="both"``: a toward flank whose last point above the floor is this close to the
#: wall ends at the wall and is fitted straight (a tail, a few times a, would need room)
WALL_GAP_CM = 1.0
_LOSSES = ("linear", "soft_l1", "huber", "cauchy")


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

    A tail model's result carries the wedge's angle beside its own (``wedge_angle_deg``,
    the wedge fitted on the same flank(s)). Where the tail model does not describe the
    flank (no tail: the wedge fits as well, as on a deposit, a bed, a heap without a
    tail), the result is the wedge's, flag ``model_misfit`` (v, a and the tail NaN, the tail
    model's angle in ``tail_model_angle_deg``).
    """
    res = _with_slope_error(_fit_profile(profile, flank=flank, **dict(kw)), profile)
    return _with_wedge(res, profile, flank, kw)


def _with_wedge(res, profile, flank, kw) -> FitResult:
    """``res`` with the wedge's angle beside it (``wedge_angle_deg``: the wedge fitted on
    the same flank(s)); the wedge's result instead, flag ``model_misfit``, when the tail
    model does not describe the flank (:func:`_misfit`)."""
    if not get_model(res.model).has_tail:
        return _replace(res, wedge_angle_deg=res.angle_deg,
                        wedge_angle_err_deg=res.angle_err_deg)
    wkw = dict(kw, model="wedge", compare_tail=False, bootstrap=0)
    wedge = _with_slope_error(_fit_profile(profile, flank=flank, **wkw), profile)
    if not wedge.success:
        return res
    changes = {"wedge_angle_deg": wedge.angle_deg, "wedge_angle_err_deg": wedge.angle_err_deg}
    why = _misfit(res, wedge)
    if why is None:
        return _replace(res, **changes)
    flags = set(wedge.flags) | {"model_misfit"} | ({"no_tail"} & set(res.flags))
    return _replace(wedge, **changes, flags=tuple(sorted(flags)), has_tail=False,
                    delta_aic_tail=res.delta_aic_tail, tail_model_angle_deg=res.angle_deg,
                    a_cm=_NAN, a_err_cm=_NAN, tail_length_cm=_NAN, tail_length_err_cm=_NAN,
                    v_cm_s=_NAN, v_err_cm_s=_NAN,
                    message=f"model misfit: {why}: the wedge's angle is reported (no tail, "
                            f"no v; a deposit, a bed or a heap without a tail?)")


def _misfit(res, wedge) -> str | None:
    """Why the tail model's result ``res`` does not describe the flank the wedge
    ``wedge`` was fitted on (None: it does): no tail, the wedge fits as well. A toward
    flank at the wall keeps its own verdict (it has no tail by construction).

    (The tail model's angle above the wedge's is no sign of a misfit: on renders of
    growing piles with long tails, a = 1.5 cm on a 4 cm pile, the wedge's angle lies
    13-19 deg below the true one the tail model finds.)"""
    if "toward_flank_at_wall" in res.flags:
        return None
    if "no_tail" in res.flags:
        return (f"no tail: the flank is straight within the noise (delta AIC "
                f"{res.delta_aic_tail:.1f} <= {TAIL_DELTA_AIC:g})")
    return None


def _with_slope_error(res, profile) -> FitResult:
    """``res`` with what the corners' uncertainty does to the fitted angle in its error."""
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
    kw.setdefault("rough_edge", True)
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
        # a level top from the wall (a bed) has no toward flank: the plateau is not one
        level = "plateau" in codes(getattr(profile, "flags", ()))
        straight = (1,) if _ends_at_wall(profile, flanks[1][0]) else "choose"
        res = None if short or level else _fit(flanks, flank=flank, straight=straight, **kw)
        if res is not None and len(res.curves) > 1 and res.curves[0][2] \
                and not res.curves[1][2]:
            res = _replace(res, flags=tuple(sorted(set(res.flags) | {"toward_flank_straight"})))
        if res is None or (not res.success and "bad_input" in res.flags):
            # a pile against a wall: too little of the toward flank to fit; the away
            # flank alone, said so
            alone = _fit(flanks[:1], flank="away", **kw)
            # (a straight away flank's no_tail is a verdict fit_profile falls back on)
            if res is None or alone.success or "no_tail" in alone.flags:
                why = (f"fewer than {MIN_POINTS} points" if short
                       else "a level top, no flank" if level else "no starting values on it")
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


def _edge_roughness(main, s_white) -> float:
    """The rough layer's thickness (cm): the residuals' robust spread about the fitted
    curve beyond the point-to-point noise ``s_white`` (:func:`_noise_from_data`, second
    differences, blind to what is correlated over a grain),
    ``sqrt(max(0, s_res^2 - s_white^2))``.

    A surface of grains is a layer as thick as its roughness, and the traced edge lies
    somewhere in it (the grains' tops, their mean occupancy, a rolling layer's fringe):
    where the surface the model describes sits in that layer is not told by the data and
    is common to the whole flank. It moves every height, h_m and the tail together, so it
    enters as the edge systematic's rank-one term. Zero on a smooth edge, whose residuals
    are its point noise."""
    r = main["state"]["dh"]      # vertical residuals, as the heights' noise
    if r.size < MIN_POINTS:
        return 0.0
    s_res = robust_sd(r)
    if not (math.isfinite(s_res) and math.isfinite(s_white)):
        return 0.0
    return math.sqrt(max(0.0, s_res * s_res - s_white * s_white))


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
         edge_systematic_cm=0.0, straight=(), rough_edge=False):
    # straight: flank indices fitted straight, or "choose" (the toward flank's shape by
    # the data: _straighter_toward); rough_edge: the edge's place in a rough layer of
    # grains is part of the systematic (:func:`_edge_roughness`, image profiles only)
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
    # the point-to-point noise of the data (also what a rough edge's layer is beyond)
    white = _noise_from_data(x, h, seg) if est_noise or rough_edge else _NAN
    sigma = white if est_noise else float(noise_cm)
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
    if rough_edge:
        edge_systematic_cm = math.hypot(edge_systematic_cm or 0.0,
                                        _edge_roughness(main, white))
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
