"""Robust line fits of the cell's edges: ``s = a + b t`` through edge points.

A cell edge is a set of points ``s(t)`` (``t`` along the edge, ``s`` across it, image px).
:func:`_ransac_line` finds an edge coarsely among outliers (the pile, the funnel, stray
grains); :func:`_trimmed_line` refines it (least squares with iterative 3-sigma trimming);
:func:`_lifted_floor_line` fits the floor edge under a pile's thin tail; :func:`_intersect`
gives a corner from two edge lines.

The profile's flank lines (:func:`pilevision.profile._kernels.trimmed_line`) are another
fit: one refit, a smaller robust-sigma floor and centred sums instead of ``np.polyfit``; the
two give different floats and are kept apart.
"""

from __future__ import annotations

import math

import numpy as np


def _ransac_line(t, s, max_slope, tol, rng, n_iter=300):
    """Robust line ``s = a + b t`` with ``|b| <= max_slope``; returns (a, b, inlier mask)."""
    n = t.size
    best = None
    best_count = -1
    if n < 2:
        return None
    i = rng.integers(0, n, size=(n_iter, 2))
    t1, t2, s1, s2 = t[i[:, 0]], t[i[:, 1]], s[i[:, 0]], s[i[:, 1]]
    dt = t2 - t1
    ok = np.abs(dt) > 1e-9
    b = np.where(ok, (s2 - s1) / np.where(ok, dt, 1), np.inf)
    ok &= np.abs(b) <= max_slope
    for k in np.flatnonzero(ok):
        r = np.abs(s - (s1[k] + b[k] * (t - t1[k])))
        count = int((r < tol).sum())
        if count > best_count:
            best_count, best = count, (s1[k] - b[k] * t1[k], b[k])
    if best is None:
        return None
    inl = np.abs(s - (best[0] + best[1] * t)) < tol
    if inl.sum() >= 2:
        b, a = np.polyfit(t[inl], s[inl], 1)
        best = (a, b)
        inl = np.abs(s - (a + b * t)) < tol
    return best[0], best[1], inl


def _trimmed_line(t, s, n_round=4):
    """Least-squares line with iterative 3-sigma trimming; returns a, b, mask, rms."""
    keep = np.ones(t.size, bool)
    a = b = 0.0
    for _ in range(n_round):
        if keep.sum() < 3:
            break
        b, a = np.polyfit(t[keep], s[keep], 1)
        r = s - (a + b * t)
        sig = max(1.4826 * np.median(np.abs(r[keep])), 0.05)
        keep = np.abs(r) < 3 * sig
    r = s - (a + b * t)
    rms = float(np.sqrt(np.mean(r[keep] ** 2))) if keep.any() else math.nan
    return a, b, keep, rms


def _line_var(t, rms):
    """Variance of a plain line's value at t0, from its points ``t`` and residual rms."""
    stt = max(float(np.sum((t - t.mean()) ** 2)), 1e-9)
    return lambda t0: rms ** 2 * (1 / t.size + (t0 - t.mean()) ** 2 / stt)


def _lifted_floor_line(t, s, cover, lam_px, min_gain=4.0):
    """The floor line under a tail that thins out over it: ``s = a + b t - A e(t)``.

    Beyond where the pile visibly covers the floor (``cover``: its first and last t) a
    BCRE tail goes on thinning as ``exp(-d / l_e)`` with the distance d from the pile
    (the far tail of the Wright omega form); sub-pixel thick, it still lifts the floor edge
    and tilts a straight line fitted there (a long tail, l_e >~ 1 cm, moved the hidden
    corner by pixels). The lift is fitted with one amplitude per side of the pile and the
    decay length among ``lam_px`` that fits best, with 3-sigma trimming; it is kept when
    it lowers the BIC, counted with the effective number of independent points (the
    residuals are correlated along the edge), by more than ``min_gain``, and its decay
    length is not the longest allowed (a tilt, not a tail: on a normal 800x600 render
    such a lift moved the corner 0.3 px and v +1.3 %). (The decay length is fitted rather than
    taken from the fit's l_e: the edge's lift is not quite proportional to the layer's
    height, and with l_e the corner came out worse on 960x540 renders, 1-1.8 px against
    0.2-0.9.) Returns ``(a, b, keep, rms, var_at)`` (``var_at(t0)``: the variance of the
    floor line at t0, the lift's covariance and the decay length's uncertainty included)
    or None.
    """
    lo, hi = cover
    sides = [d for d in ((t - hi), (lo - t)) if np.any(d > 0)]
    if not sides or t.size < 20:
        return None
    d_cols = [np.where(d > 0, d, np.inf) for d in sides]
    a0, b0, keep0, _ = _trimmed_line(t, s)
    n = int(keep0.sum())
    rss0 = float(np.sum((s[keep0] - a0 - b0 * t[keep0]) ** 2))
    best = None
    tried = []                                # (rss on the line's points, a, b) per lambda
    for lam in lam_px:
        X = np.column_stack([np.ones_like(t), t] + [-np.exp(-d / lam) for d in d_cols])
        keep = keep0.copy()
        for _ in range(4):
            coef, *_ = np.linalg.lstsq(X[keep], s[keep], rcond=None)
            r = s - X @ coef
            sig = max(1.4826 * float(np.median(np.abs(r[keep]))), 0.05)
            new = np.abs(r) < 3 * sig
            if new.sum() < 20 or np.array_equal(new, keep):
                break
            keep = new
        if np.any(coef[2:] < 0):             # a tail lifts the edge, never lowers it
            continue
        rss = float(np.sum(r[keep] ** 2))
        # compare on the plain line's points, with its count (trimming differs a little)
        rss_c = float(np.sum(r[keep0] ** 2))
        tried.append((rss_c, float(coef[0]), float(coef[1])))
        if best is None or rss_c < best[0]:
            best = (rss_c, coef, keep, rss, X, lam)
    if best is None:
        return None
    rss_c, coef, keep, rss, X, best_lam = best
    if best_lam >= lam_px[-1]:
        return None               # the longest decay allowed: a tilt, not a tail telling
    # residuals along the edge are correlated (texture, JPEG blocks): the evidence is that
    # of the independent points they amount to
    rb = (s - X @ coef)[keep0]
    rho = float(np.corrcoef(rb[1:], rb[:-1])[0, 1]) if rb.size > 3 else 0.0
    rho = min(max(rho, 0.0), 0.95) if math.isfinite(rho) else 0.0
    n_eff = max(n * (1 - rho) / (1 + rho), 2.0)
    k_extra = len(d_cols) + 1                 # the amplitudes and the decay length
    gain = (n_eff * math.log(max(rss0, 1e-300) / max(rss_c, 1e-300))
            - k_extra * math.log(n_eff))
    if not gain > min_gain:
        return None
    m = int(keep.sum())
    rms = math.sqrt(rss / max(m - X.shape[1], 1))
    try:
        cov = rms ** 2 * np.linalg.inv(X[keep].T @ X[keep])
    except np.linalg.LinAlgError:
        return None
    # the decay length is itself uncertain, and the line's tilt trades against it: the
    # floor lines of every lambda the data cannot tell from the best (its profile
    # likelihood within one sigma, the residuals' correlation along the edge allowed for)
    sig2 = rss_c / max(n - X.shape[1] - 1, 1) * (1 + rho) / (1 - rho)
    close = [(a_l, b_l) for r_l, a_l, b_l in tried if r_l <= rss_c + sig2]

    def var_at(t0):
        x0 = np.zeros(X.shape[1])
        x0[:2] = 1.0, t0
        vals = [a_l + b_l * t0 for a_l, b_l in close]
        spread = 0.5 * (max(vals) - min(vals)) if vals else 0.0
        return float(x0 @ cov @ x0) + spread ** 2

    return float(coef[0]), float(coef[1]), keep, rms, var_at



def _intersect(vline, hline, _unused=True):
    """Intersection of ``u = a + b v`` (vline) and ``v = c + d u`` (hline) -> (u, v)."""
    a, b = vline
    c, d = hline
    u = (a + b * c) / (1 - b * d)
    return float(u), float(c + d * u)
