"""Compiled loops of the segmentation: the backlight model, Otsu's threshold, the lit
cell's row and column profiles, and the per-column scan for the pile's coarse surface.
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import _median, gauss_solve, jit, readonly


@jit(warm=lambda: [_backlight_args()])
def backlight_model(img, inner, lit_above, lo, hi, block, py, px, prow, pcol):
    """The segmentation's smooth backlight (:func:`pilevision.profile.segment._fit_backlight`) in
    one pass: a tensor-product polynomial (``py``/``px``: its basis at the block centres,
    ``prow``/``pcol`` on the full grid) fitted by least squares to the means of the pixels
    of ``inner`` brighter than ``lit_above`` over ``block x block`` blocks at least 80 %
    such pixels. Returns ``(status, model, img / model)``, the model clipped to
    ``[lo, hi]``; status 1: too few blocks, 2: singular."""
    rows, cols = img.shape
    rb, cb = py.shape[0], px.shape[0]
    d = py.shape[1]
    sw = np.zeros((rb, cb))
    sv = np.zeros((rb, cb))
    n_c = cb * block
    cw = np.empty(n_c)
    cv = np.empty(n_c)
    for br in range(rb):
        cw[:] = 0.0
        cv[:] = 0.0
        for r in range(br * block, (br + 1) * block):   # contiguous along the row
            ir, mr = img[r], inner[r]
            for c in range(n_c):            # (no branch on the pixel: the loop vectorises)
                v = ir[c]
                use = mr[c] & (v > lit_above)
                cw[c] += use
                cv[c] += v if use else np.float32(0.0)
        for bc in range(cb):
            for c in range(bc * block, (bc + 1) * block):
                sw[br, bc] += cw[c]
                sv[br, bc] += cv[c]
    need = 0.8 * block * block
    n_used = 0
    dd = d * d
    AtA = np.zeros((dd, dd))
    Aty = np.zeros(dd)
    Mc = np.zeros((d, d))
    yc = np.zeros(d)
    for br in range(rb):
        # the row's sums over its used blocks, then its share of the normal equations:
        # (py_r py_r^T) (x) sum_c (px_c px_c^T), and py_r (x) sum_c y px_c
        Mc[:] = 0.0
        yc[:] = 0.0
        for bc in range(cb):
            if sw[br, bc] > need:
                n_used += 1
                y = sv[br, bc] / sw[br, bc]
                for k in range(d):
                    pk = px[bc, k]
                    yc[k] += y * pk
                    for l in range(d):
                        Mc[k, l] += pk * px[bc, l]
        for i in range(d):
            pi = py[br, i]
            for k in range(d):
                Aty[i * d + k] += pi * yc[k]
            for j in range(d):
                pij = pi * py[br, j]
                for k in range(d):
                    for l in range(d):
                        AtA[i * d + k, j * d + l] += pij * Mc[k, l]
    out = np.empty((rows, cols), np.float32)
    norm = np.empty((rows, cols), np.float32)
    if n_used < dd * 3:
        return 1, out, norm
    for a in range(dd):
        AtA[a, a] += 1e-9
    ok, coef = gauss_solve(AtA, Aty, 0.0)
    if not ok:
        return 2, out, norm
    tmp = np.zeros((rows, d))
    for r in range(rows):
        for k in range(d):
            acc = 0.0
            for i in range(d):
                acc += prow[r, i] * coef[i * d + k]
            tmp[r, k] = acc
    pc = np.empty((d, cols))          # the column basis, transposed: contiguous rows
    for c in range(cols):
        for k in range(d):
            pc[k, c] = pcol[c, k]
    if d == 4:      # degree 3 (the segmentation's): the sum written out, twice as fast
        for r in range(rows):
            t0, t1, t2, t3 = tmp[r, 0], tmp[r, 1], tmp[r, 2], tmp[r, 3]
            o, nr, ir = out[r], norm[r], img[r]
            for c in range(cols):
                v = t0 * pc[0, c] + t1 * pc[1, c] + t2 * pc[2, c] + t3 * pc[3, c]
                o[c] = min(max(v, lo), hi)
                nr[c] = ir[c] / o[c]
        return 0, out, norm
    row = np.empty(cols)
    for r in range(rows):
        row[:] = 0.0
        for k in range(d):
            t = tmp[r, k]
            pk = pc[k]
            for c in range(cols):
                row[c] += t * pk[c]
        o, nr, ir = out[r], norm[r], img[r]
        for c in range(cols):
            o[c] = min(max(row[c], lo), hi)
        for c in range(cols):
            nr[c] = ir[c] / o[c]
    return 0, out, norm


@jit(warm=lambda: [(np.ones((10, 10), np.float32), readonly(np.ones((10, 10), np.bool_)),
                    3, 1.5, 0.2, 0.8)])
def otsu_threshold(norm, inner, every, hi, t_lo, t_hi):
    """Otsu's threshold of ``norm`` over every ``every``-th row and column of ``inner``,
    as OpenCV computes it on the values scaled by 255 / ``hi`` and truncated to 8 bits
    (the middle of the chosen bin, back on ``norm``'s scale), clipped to
    ``[t_lo, t_hi]``. (The image-wide steps around it stay with OpenCV: a compiled
    3 x 3 closing was 5x slower than its SIMD one.)"""
    rows, cols = norm.shape
    hist = np.zeros(256)
    n = 0
    scale = np.float32(255.0 / hi)
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if inner[r, c]:
                v = norm[r, c] * scale
                v = min(max(v, np.float32(0.0)), np.float32(255.0))
                hist[int(v)] += 1.0
                n += 1
    t = 0.0
    if n:
        mu = 0.0
        for i in range(256):
            mu += i * hist[i]
        mu /= n
        q1 = mu1 = max_sigma = 0.0
        eps = 1.1920928955078125e-07           # FLT_EPSILON, as OpenCV
        for i in range(256):
            p_i = hist[i] / n
            mu1 *= q1
            q1 += p_i
            q2 = 1.0 - q1
            if min(q1, q2) < eps or max(q1, q2) > 1.0 - eps:
                continue
            mu1 = (mu1 + i * p_i) / q1
            mu2 = (mu - q1 * mu1) / q2
            sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2)
            if sigma > max_sigma:
                max_sigma = sigma
                t = float(i)
    return min(max((t + 0.5) * hi / 255.0, t_lo), t_hi)


# ----------------------------------------------------------------------------- segmentation
# fastmath: the sums in any order (a statistic)
@jit(fastmath=True, warm=lambda: [(np.ones((4, 2), np.float32), np.ones((4, 2), np.bool_), 1)])
def line_sums(norm, lit, axis):
    """Sums of ``norm`` over the ``lit`` pixels of each row (``axis=1``) or column
    (``axis=0``), and their counts, branch-free. (It calls nothing: fastmath would carry
    into a callee compiled from here, and the NaN and zero-pivot checks of
    :func:`gauss_solve` must stay.)"""
    rows, cols = norm.shape
    n_lines = rows if axis == 1 else cols
    s = np.zeros(n_lines, np.float32)
    n = np.zeros(n_lines, np.int64)
    for r in range(rows):
        if axis == 1:
            acc = np.float32(0.0)
            cnt = 0
            for c in range(cols):
                acc += norm[r, c] * lit[r, c]
                cnt += lit[r, c]
            s[r] = acc
            n[r] = cnt
        else:
            for c in range(cols):
                s[c] += norm[r, c] * lit[r, c]
                n[c] += lit[r, c]
    return s, n


@jit(warm=lambda: [(*line_sums(np.ones((4, 2), np.float32), np.ones((4, 2), np.bool_), 1), 20)])
def line_profile_rms(s, n, min_px):
    """The relative rms, about a least-squares quadratic in the line index (scaled to
    [-1, 1]), of the means ``s / n`` of the lines with ``n >= min_px``
    (:func:`line_sums`); 0 with fewer than 8 such lines."""
    n_lines = s.size
    idx = np.empty(n_lines, np.int64)
    m = 0
    for k in range(n_lines):
        if n[k] >= min_px:
            idx[m] = k
            m += 1
    if m < 8:
        return 0.0
    lo, hi = idx[0], idx[m - 1]
    mid, half = 0.5 * (lo + hi), max(0.5 * (hi - lo), 0.5)
    # normal equations of y = b0 + b1 t + b2 t^2
    A = np.zeros((3, 3))
    b = np.zeros(3)
    y = np.empty(m)
    t = np.empty(m)
    for q in range(m):
        k = idx[q]
        y[q] = s[k] / n[k]
        t[q] = (k - mid) / half
        p1, p2 = t[q], t[q] * t[q]
        A[0, 0] += 1.0
        A[0, 1] += p1
        A[0, 2] += p2
        A[1, 2] += p1 * p2
        A[2, 2] += p2 * p2
        b[0] += y[q]
        b[1] += p1 * y[q]
        b[2] += p2 * y[q]
    A[1, 1] = A[0, 2]
    A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
    ok, beta = gauss_solve(A, b, 0.0)
    if not ok:
        return 0.0
    ss = 0.0
    for q in range(m):
        e = y[q] - (beta[0] + beta[1] * t[q] + beta[2] * t[q] * t[q])
        ss += e * e
    return math.sqrt(ss / m) / max(_median(y), 1e-6)


@jit(warm=lambda: [(readonly(np.ones((4, 2), np.bool_)), np.zeros((4, 2), np.bool_),
                     np.ones((4, 2), np.float32), readonly(np.zeros(2, np.int64)), 1)])
def column_scan(inner, dark, norm, top_r, reach):
    """Per column of the working grid: the lowest lit interior row (``inner & ~dark``; -1
    if none), and over the ``reach`` rows just above it (inside the cell, below its top
    row + 1, not touching the surface row above): the count of interior pixels, the sum of
    their normalised brightness (capped at 1.2) and the count of dark ones."""
    rows, cols = inner.shape
    lowest = np.full(cols, -1, np.int64)
    n_above = np.zeros(cols, np.int64)
    sum_above = np.zeros(cols)
    dark_above = np.zeros(cols, np.int64)
    for c in range(cols):
        low = -1
        for r in range(rows - 1, -1, -1):
            if inner[r, c] and not dark[r, c]:
                low = r
                break
        lowest[c] = low
        for r in range(max(low - 1 - reach, top_r[c] + 2, 0), low - 1):
            if inner[r, c]:
                n_above[c] += 1
                sum_above[c] += min(norm[r, c], 1.2)
                if dark[r, c]:
                    dark_above[c] += 1
    return lowest, n_above, sum_above, dark_above


@jit(inner=True)
def _interp_int(n, xp, fp):
    """``np.interp(arange(n), xp, fp)`` for increasing integer ``xp`` (numpy's formula:
    the left point's value plus the slope times the distance; the ends held)."""
    out = np.empty(n)
    m = xp.size
    j = 0
    for i in range(n):
        if i <= xp[0]:
            out[i] = fp[0]
            continue
        if i >= xp[m - 1]:
            out[i] = fp[m - 1]
            continue
        while xp[j + 1] <= i:
            j += 1
        if i == xp[j]:
            out[i] = fp[j]
        else:
            slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
            out[i] = slope * (i - xp[j]) + fp[j]
    return out


@jit(inner=True)
def _strided_median(img, mask, every):
    """Median of the finite values of ``img[::every, ::every]`` where ``mask`` is True
    there; NaN where none is. (The callers pass ``every`` as ``np.int64``: a constant
    would compile a copy per value.)"""
    rows, cols = img.shape
    n = 0
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if mask[r, c] and math.isfinite(img[r, c]):
                n += 1
    v = np.empty(n)
    n = 0
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if mask[r, c] and math.isfinite(img[r, c]):
                v[n] = img[r, c]
                n += 1
    return _median(v)


@jit(warm=lambda: [_segment_columns_args()])
def segment_columns(small, norm, dark, interior, inner, any_in, top_r, floor_r, on_floor,
                    reach, v0, step, margin, thr):
    """:func:`pilevision.profile.segment._segment_working` from the pile mask on (see the module
    notes there): per working column the coarse surface (:func:`column_scan`, refined to
    the 50 % crossing of the normalised image between the lowest lit pixel and the one
    below, the level halfway between 1 and the pile's median, at most 0.3, over every 3rd
    pixel), the obstructed columns (dilated by ``margin``), the surface row in
    full-resolution v where measured, the resting pile below the surface (interpolated
    across the columns without one), and the pile's and the lit cell's median levels
    (every 5th pixel). Returns ``(surface_v, obstructed, rest, pile_fraction, empty,
    pile_level, backlight_level)``; ``empty``: under 0.2 % of the interior or fewer than 3
    columns 2 working px tall (then ``rest`` is all False, ``pile_fraction`` 0)."""
    rows, cols = norm.shape
    lowest, n_above, sum_above, dark_above = column_scan(inner, dark, norm, top_r, reach)
    p_med = _strided_median(norm, dark, np.int64(3))
    p_norm = 0.1 if math.isnan(p_med) else min(0.3, p_med)
    level32 = np.float32(0.5 * (1.0 + p_norm))
    surf_r = np.empty(cols)
    obstructed = np.zeros(cols, np.bool_)
    any_obst = False
    for c in range(cols):
        low = lowest[c]
        surf_r[c] = low + 0.5
        if low >= 0 and low + 1 < rows:
            a = norm[low, c]
            b = norm[min(low + 1, rows - 1), c]
            fr = (a - level32) / (a - b) if a > b else np.float32(0.5)   # (in float32)
            surf_r[c] = low + min(max(fr, 0.0), 1.0)
        if any_in[c]:
            nd = max(n_above[c], 1)
            obstructed[c] = (low < 0 or dark_above[c] > 0.5 * nd
                             or sum_above[c] < 0.6 * n_above[c] or low <= top_r[c])
            any_obst = any_obst or obstructed[c]
    if any_obst:
        grown = np.zeros(cols, np.bool_)
        for c in range(cols):
            if obstructed[c]:
                for q in range(max(c - margin, 0), min(c + margin + 1, cols)):
                    grown[q] = True
        for c in range(cols):
            obstructed[c] = grown[c] and any_in[c]
    surface_v = np.full(cols, math.nan)
    n_good = 0
    for c in range(cols):
        if any_in[c] and not obstructed[c] and lowest[c] >= 0 and on_floor[c]:
            surface_v[c] = v0 + (surf_r[c] + 0.5) * step - 0.5
            n_good += 1
    gi = np.empty(n_good, np.int64)
    k = 0
    for c in range(cols):
        if math.isfinite(surface_v[c]):
            gi[k] = c
            k += 1
    if n_good >= 2:
        sr_all = _interp_int(cols, gi, surf_r[gi])
    else:
        sr_all = np.full(cols, float(rows))
    rest = np.empty((rows, cols), np.bool_)
    n_rest = 0
    n_interior = 0
    any_good = n_good > 0
    for r in range(rows):
        rf = r + 0.5
        for c in range(cols):               # (no branch on the pixel: twice as fast)
            inside = interior[r, c]
            v = inside & any_good & (rf > sr_all[c])
            rest[r, c] = v
            n_interior += inside
            n_rest += v
    pile_fraction = n_rest / max(n_interior, 1)
    n_tall = 0
    for c in range(cols):
        if math.isfinite(surface_v[c]) and any_in[c] and (floor_r[c] + 0.5) - sr_all[c] >= 2.0:
            n_tall += 1
    empty = pile_fraction < 0.002 or n_tall < 3
    if empty:
        rest[:, :] = False
        pile_fraction = 0.0
    pile_level = _strided_median(small, rest, np.int64(5))
    lit = np.empty((rows, cols), np.bool_)      # (read on the 5-pixel grid only)
    for r in range(0, rows, 5):
        for c in range(0, cols, 5):
            lit[r, c] = inner[r, c] and norm[r, c] > thr
    backlight_level = _strided_median(small, lit, np.int64(5))
    return surface_v, obstructed, rest, pile_fraction, empty, pile_level, backlight_level


def _segment_columns_args():
    inner, top = readonly(np.ones((4, 2), np.bool_)), readonly(np.zeros(2, np.int64))
    one2 = readonly(np.ones(2, np.bool_))
    return (np.ones((4, 2), np.float32), np.ones((4, 2), np.float32), np.zeros((4, 2), np.bool_),
            inner, inner, one2, top, top, one2, 1, 0.0, 1, 1, 0.5)


def _backlight_args():
    bx = readonly(np.ones((2, 4)))                 # the bases are cached read-only
    bf = readonly(np.ones((10, 4), np.float32))
    inner10 = readonly(np.ones((10, 10), np.bool_))   # the segmentation's cached interior
    return (np.ones((10, 10), np.float32), inner10, 0.5, 0.0, 2.0, 5, bx, bx, bf, bf)
