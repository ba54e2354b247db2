"""The 1-sigma of the peak height h_m read off a traced surface (private to
:mod:`pilevision.profile`): what the flanks' lines leave uncertain at the apex, the
rough layer's thickness, and how far the apex's other reasonable readings lie."""

from __future__ import annotations

import math

import numpy as np

from .._stats import line_fit


def _tau(r: np.ndarray) -> float:
    """Integrated autocorrelation time (in points) of residuals ``r`` in order along the
    surface: ``1 + 2 sum rho_l`` up to the first lag where ``rho_l`` is no longer positive
    (a grain's width of neighbouring columns is one sample, not many)."""
    r = r - r.mean()
    c0 = float(r @ r)
    if not c0 > 0:
        return 1.0
    tau = 1.0
    for lag in range(1, r.size // 3):
        rho = float(r[:-lag] @ r[lag:]) / c0
        if not rho > 0:
            break
        tau += 2.0 * rho
    return tau


def _side(x, h, x_p):
    """``(slope, variance of the line at x_p, residuals' spread)`` of one flank's points,
    the variance inflated by the residuals' autocorrelation time ``tau`` and the spread
    taken over ``n - 2 tau`` degrees of freedom (correlated residuals lose more of their
    spread to the line than independent ones); None if too few."""
    if x.size < 6:
        return None
    u = x - x_p
    m, c = line_fit(u, h)
    r = h - (m * u + c)
    n = x.size
    tau = _tau(r)
    # the line's two parameters take about 2 tau points' worth of correlated residuals
    s2 = float(r @ r) / max(n - 2.0 * tau, 2.0)
    ub = float(u.mean())
    sxx = float(((u - ub) ** 2).sum())
    if not sxx > 0:
        return None
    return float(m), s2 * tau * (1.0 / n + ub * ub / sxx), math.sqrt(s2)


def _one_flank_error(x, valid, x_p, sides, gap_cm):
    """1-sigma of an apex seen on one flank only (its height the highest measured
    point): the true apex lies somewhere above the hidden stretch on the other side, up
    to the measured flank's slope times that stretch (from ``x_p`` to the nearest valid
    point beyond it, or to the profile's end); half that rise."""
    k = 0 if sides[0] is None else 1
    side = -1 if k == 0 else 1
    d = side * (x - x_p)
    beyond = d[valid & (d > gap_cm)]
    reach = float(beyond.min()) if beyond.size else float(max(d.max(), 0.0))
    return 0.5 * abs(sides[1 - k][0]) * reach


def apex_error(x, h, valid, x_p, h_m, gap_cm, window_cm, noise_cm, readings=()):
    """1-sigma (cm) of the peak height ``h_m`` at ``x_p`` (NaN when it cannot be said).

    Three parts in quadrature:

    - the statistical error of the flanks' lines where they meet: a line through each
      flank's valid points from ``gap_cm`` to ``window_cm`` from the apex (where the
      peak's lines are fitted; widened up to three times for six points), its value at
      ``x_p`` uncertain by its residuals' spread with their autocorrelation time
      (:func:`_tau`), the two combined as the intersection weighs them (by the other
      flank's slope);
    - the rough layer's thickness, the residuals' spread beyond the point noise
      ``noise_cm`` (second differences do not see noise correlated over a grain): a
      surface of grains is a layer that thick, and which height in it is the pile's is
      not told by the data (the same term as in the fit's edge systematic);
    - the largest distance of ``readings`` (other reasonable readings of the apex: with
      or without what lands on it) from ``h_m``.

    An apex seen on one flank only is uncertain by what the hidden side may hold
    (:func:`_one_flank_error`).
    """
    if not (math.isfinite(x_p) and math.isfinite(h_m)):
        return math.nan
    sides = []
    for side in (-1, 1):
        d = side * (x - x_p)
        fit = None
        for k in (1, 2, 3):        # widened where the stream hides the apex's side
            sel = valid & (d > gap_cm) & (d <= k * window_cm)
            fit = _side(x[sel], h[sel], x_p)
            if fit is not None:
                break
        sides.append(fit)
    if sides[0] is None and sides[1] is None:
        return math.nan
    if sides[0] is None or sides[1] is None:
        return _one_flank_error(x, valid, x_p, sides, gap_cm)
    (mL, vL, sL), (mR, vR, sR) = sides
    wsum = abs(mL) + abs(mR)
    if not wsum > 0:
        return math.nan
    var_stat = (mR * mR * vL + mL * mL * vR) / (wsum * wsum)
    white = noise_cm if math.isfinite(noise_cm) else 0.0
    rough2 = max(0.0, 0.5 * (sL * sL + sR * sR) - white * white)
    spread = max((abs(v - h_m) for v in readings if math.isfinite(v)), default=0.0)
    return math.sqrt(var_stat + rough2 + spread * spread)
