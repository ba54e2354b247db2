"""Compiled loops of the profile stage: the working grey image, the sub-pixel edge in each
column's band, the profile's finish and the peak (the segmentation's are in
:mod:`pilevision.profile._segment_kernels`).
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import _median, jit, mad


# ----------------------------------------------------------------------------- the profile
@jit(warm=lambda: [(np.zeros((9, 9), np.uint8)[1:7, 1:7], 2, np.zeros(256, np.float32))])
def working_grey8(crop, step, lut):
    """The working image of an 8-bit grey crop (:func:`pilevision.profile.surface._working_image`):
    ``cv2.resize(crop, (cols // step, rows // step), INTER_LINEAR)`` then ``lut``, in one
    pass. At an integer factor that resize takes, per working pixel, the 2 x 2 pixels
    around its centre ``(r + 0.5) step - 0.5`` for an even step, averaged with OpenCV's
    rounding (``(sum + 2) >> 2``), and the centre pixel for an odd one: the same values
    (checked on 300 random crops with steps 2-15)."""
    rows, cols = crop.shape[0] // step, crop.shape[1] // step
    out = np.empty((rows, cols), np.float32)
    o = (step - 1) // 2
    if step % 2 == 0:
        for r in range(rows):
            y = r * step + o
            for c in range(cols):
                x = c * step + o
                s = (np.int64(crop[y, x]) + crop[y, x + 1] + crop[y + 1, x]
                     + crop[y + 1, x + 1] + 2) >> 2
                out[r, c] = lut[s]
    else:
        for r in range(rows):
            y = r * step + o
            for c in range(cols):
                out[r, c] = lut[crop[y, c * step + o]]
    return out


@jit(warm=lambda: [(np.zeros((8, 3), np.uint8), _i8(2) + 3, _i8(2), 2,
                     np.zeros(256, np.float32)),
                    (np.zeros((8, 3), np.uint16), _i8(2) + 3, _i8(2), 2,
                     np.zeros(65536, np.float32))])
def band_gather(img, base, u, w, lut):
    """The search band of a grey 8- or 16-bit image through the linearising table ``lut``
    (float32): row ``r`` is column ``u[r]``, image rows ``base[r] - w`` to ``base[r] + w``
    (all inside the image), as ``lut[img[rows, u]]``; what ``np.take`` and ``cv2.LUT`` give
    in :func:`pilevision.profile.surface._profile_from`, in one pass."""
    n = base.size
    m = 2 * w + 1
    out = np.empty((n, m), np.float32)
    for r in range(n):
        c = u[r]
        r0 = base[r] - w
        for t in range(m):
            out[r, t] = lut[img[r0 + t, c]]
    return out


@jit(warm=lambda: [(np.zeros((12, 12, 3), np.uint8), _i8(2) + 5, _i8(2) + 4,
                     np.zeros(2), 2, 2, 1, np.zeros(256, np.float32),
                     np.ones(3, np.float32))])
def front_band_gather(img, base, u, slope, w, k, stride, lut, luma):
    """The search band of an 8-bit image ``(rows, cols, channels)`` in linear grey, each
    sample averaged over the columns ``u[r] + d`` (``d`` from ``-k`` to ``k`` by
    ``stride``, clipped to the image) at its row shifted by ``round(d * slope[r])`` (along
    the surface; clipped to the image): ``lut`` per channel, weighted by ``luma`` (one
    weight per channel) (:func:`pilevision.profile.surface._front_gather`, in one pass)."""
    n = base.size
    m = 2 * w + 1
    rows, cols, nch = img.shape
    out = np.zeros((n, m), np.float32)
    for r in range(n):
        cnt = 0
        for d in range(-k, k + 1, stride):
            c = min(max(u[r] + d, 0), cols - 1)
            sh = int(np.rint((c - u[r]) * slope[r]))
            for t in range(m):
                y = min(max(base[r] - w + t + sh, 0), rows - 1)
                acc = np.float32(0.0)
                for ch in range(nch):
                    acc += luma[ch] * lut[img[y, c, ch]]
                out[r, t] += acc
            cnt += 1
        for t in range(m):
            out[r, t] /= cnt
    return out


@jit(inner=True)
def _band_edge(band, r, lv, base_r, w):
    """:func:`band_edges` of row ``r`` at level ``lv``: ``(found, j, v)``."""
    m = band.shape[1]
    j = w
    found = False
    for i in range(m - 5, -1, -1):
        if (band[r, i] >= lv and band[r, i + 1] >= lv and band[r, i + 2] >= lv
                and not band[r, i + 3] >= lv and not band[r, i + 4] >= lv):
            found = True
            j = i + 2
            break
    a0, a1 = band[r, j], band[r, j + 1]
    frac = (a0 - lv) / (a0 - a1) if a0 != a1 else 0.5
    return found, j, base_r - w + j + min(max(frac, 0.0), 1.0)


@jit(warm=lambda: [(np.ones((2, 9), np.float32), _x()[:2], _i8(2), 2)])
def band_edges(band, level, base, w):
    """Sub-pixel crossing of ``level`` in each row of ``band`` (one image column per row,
    top to bottom), :func:`pilevision.profile.surface._profile_from`'s edge tracer.

    The edge is the lowest place where >= 3 samples at or above the level are followed by
    >= 2 below it (so a grain hanging above the surface is passed over), at the crossing
    interpolated between its last bright and first dark sample. Returns ``(found, j, v)``:
    whether an edge was found, its last bright sample and the edge's row
    ``base - w + j + fraction`` (``j = w`` where none).
    """
    n = band.shape[0]
    found = np.zeros(n, np.bool_)
    jj = np.full(n, w, np.int64)
    v = np.empty(n)
    for r in range(n):
        found[r], jj[r], v[r] = _band_edge(band, r, level[r], base[r], w)
    return found, jj, v


@jit(warm=lambda: [(np.ones((2, 9), np.float32), 4)])
def band_end_means(band, k):
    """Means of the first and of the last ``k`` samples of each row of a float32 ``band``,
    summed in float32 in order (as numpy's ``mean(axis=1)`` does for fewer than 8; the
    profile takes 4)."""
    n, m = band.shape
    top, bottom = np.empty(n, np.float32), np.empty(n, np.float32)
    kk = np.float32(k)
    for r in range(n):
        a = np.float32(0.0)
        b = np.float32(0.0)
        for i in range(k):
            a += band[r, i]
            b += band[r, m - k + i]
        top[r], bottom[r] = a / kk, b / kk
    return top, bottom


@jit(warm=lambda: [(_x(), 1)])
def box_nanmean(a, h):
    """Mean over the ``2 h + 1`` neighbours of each value (those in range), ignoring NaN;
    NaN where all are NaN. A running sum (what enters the window added, what leaves it
    subtracted), summed afresh every 256 values so that rounding cannot build up: within
    a few 1e-15 of the direct sums for values of order one."""
    n = a.size
    out = np.empty(n)
    s = 0.0
    c = 0
    for i in range(n):
        if i % 256 == 0:
            s = 0.0
            c = 0
            for k in range(max(i - h, 0), min(i + h + 1, n)):
                if math.isfinite(a[k]):
                    s += a[k]
                    c += 1
        else:
            k = i + h
            if k < n and math.isfinite(a[k]):
                s += a[k]
                c += 1
            k = i - h - 1
            if k >= 0 and math.isfinite(a[k]):
                s -= a[k]
                c -= 1
        out[i] = s / c if c > 0 else math.nan
    return out


@jit(warm=lambda: [_prelude_args()])
def band_prelude(u, v_c, u0, v0, step, obst_w, any_col, backlight, rows, w, inside):
    """Per full-resolution column ``u`` (coarse surface row ``v_c``) of
    :func:`pilevision.profile.surface._profile_from`: the band's centre row ``base`` (kept ``w``
    inside the image when ``inside``), whether its working column is obstructed or outside
    the interior, and the segmentation's backlight model at the surface (float64)."""
    n = u.size
    nw = obst_w.size
    br = backlight.shape[0]
    base = np.empty(n, np.int64)
    obstructed = np.empty(n, np.bool_)
    b_model = np.empty(n)
    for i in range(n):
        c = min(max((u[i] - u0) // step, 0), nw - 1)
        obstructed[i] = obst_w[c] or not any_col[c]
        b = np.int64(np.rint(v_c[i]))
        if inside:
            b = min(max(b, w), rows - 1 - w)
        base[i] = b
        r = np.int64(np.rint((v_c[i] - v0 + 0.5) / step - 0.5))
        b_model[i] = backlight[min(max(r, 0), br - 1), c]
    return base, obstructed, b_model


@jit(inner=True)
def _finite_median(a):
    """Median of the finite values of ``a`` (NaN when there are none)."""
    n = 0
    for i in range(a.size):
        if math.isfinite(a[i]):
            n += 1
    v = np.empty(n)
    n = 0
    for i in range(a.size):
        if math.isfinite(a[i]):
            v[n] = a[i]
            n += 1
    return _median(v)


@jit(warm=lambda: [_band_surface_args()])
def band_surface(band, base, w, b_model, obstructed, v_floor, ncol, min_contrast,
                 floor_margin):
    """The sub-pixel surface in each column's band,
    :func:`pilevision.profile.surface._profile_from`'s
    edge tracer from the gathered band on (the levels, the thin layer by the floor, the
    checks); returns ``(valid, v_edge, quality)``.

    * Backlight level ``b_s``: ``b_model`` scaled by one factor, the median over the
      unobstructed columns of the band's top 4 samples over it (where finite; 1 if there
      are none).
    * Pile level ``p_s``: the band's bottom 4 samples, obstructed columns left out,
      averaged over ``ncol`` columns (:func:`box_nanmean`; where none is left, the median of
      all).
    * Edge: the 50 % crossing of ``b_s`` and ``p_s`` (:func:`band_edges`).
    * Near the floor (the band's bottom within 2.5 px of ``v_floor``) where an edge lies
      more than ``floor_margin`` px above the floor (a thin layer of pile), the pile level
      is the pile's transmittance (median of bottom / ``b_s`` away from the floor) times
      ``b_s``; the bare floor there keeps its own level, the columns away from the floor
      the level averaged over those away from it; the columns whose level so changed are
      traced again.
    * Valid: found, not obstructed, contrast ``(b_s - p_s) / b_s >= min_contrast``, the
      crossing clear of the band's ends, and within 2 px of the running median of 7 valid
      neighbours (when more than 7 are valid: a grain touching the surface).
    """
    n, m = band.shape
    h = ncol // 2
    top, bottom = band_end_means(band, np.int64(4))     # (int64: the warmed signature)
    ratio = np.empty(n)
    k = 0
    for i in range(n):
        q = top[i] / max(b_model[i], 1e-6)
        if not obstructed[i] and math.isfinite(q):    # (NaN pixels in a band: left out)
            ratio[k] = q
            k += 1
    kappa = _median(ratio[:k]) if k else 1.0
    b_s = kappa * b_model
    p = np.empty(n)
    for i in range(n):
        p[i] = math.nan if obstructed[i] else bottom[i]
    p_s = box_nanmean(p, h)
    fill = math.nan
    for i in range(n):
        if not math.isfinite(p_s[i]):
            if math.isnan(fill):
                fill = _finite_median(p)
                if math.isnan(fill):
                    fill = 0.0
            p_s[i] = fill
    found, j, v_edge = band_edges(band, 0.5 * (b_s + p_s), base, w)
    near = np.empty(n, np.bool_)
    thin = np.empty(n, np.bool_)
    any_thin = False
    for i in range(n):
        near[i] = base[i] + w > v_floor[i] - 2.5
        thin[i] = near[i] and found[i] and v_floor[i] - v_edge[i] > floor_margin
        any_thin = any_thin or thin[i]
    if any_thin:
        p_pile = np.empty(n)
        p_bare = np.empty(n)
        tau = np.empty(n)
        for i in range(n):
            p_pile[i] = math.nan if near[i] else p[i]
            p_bare[i] = p[i] if near[i] and not thin[i] else math.nan
            tau[i] = p_pile[i] / max(b_s[i], 1e-6)
        tau_s = _finite_median(tau)
        if math.isnan(tau_s):
            tau_s = 0.0
        ps_pile = box_nanmean(p_pile, h)
        for i in range(n):
            if not math.isfinite(ps_pile[i]):
                ps_pile[i] = tau_s * b_s[i]
        ps_bare = box_nanmean(p_bare, h)
        n_redo = 0
        redo = np.empty(n, np.int64)
        for i in range(n):
            if not math.isfinite(ps_bare[i]):
                ps_bare[i] = ps_pile[i]
            if near[i]:
                new = tau_s * b_s[i] if thin[i] else ps_bare[i]
            else:
                new = ps_pile[i]
            if abs(new - p_s[i]) > 1e-9 * max(abs(p_s[i]), 1e-9):
                redo[n_redo] = i
                n_redo += 1
            p_s[i] = new
        for q in range(n_redo):     # the columns whose pile level changed, traced again
            i = redo[q]
            found[i], j[i], v_edge[i] = _band_edge(band, i, 0.5 * (b_s[i] + p_s[i]), base[i], w)
    quality = np.empty(n)
    valid = np.empty(n, np.bool_)
    n_valid = 0
    for i in range(n):
        quality[i] = (b_s[i] - p_s[i]) / b_s[i] if b_s[i] > 0 else 0.0
        valid[i] = (found[i] and not obstructed[i] and quality[i] >= min_contrast
                    and j[i] >= 3 and j[i] < m - 5)
        n_valid += valid[i]
    if n_valid > 7:
        vi = np.empty(n_valid, np.int64)
        k = 0
        for i in range(n):
            if valid[i]:
                vi[k] = i
                k += 1
        med = running_median7(v_edge[vi])
        for q in range(n_valid):
            if abs(v_edge[vi[q]] - med[q]) > 2.0:
                valid[vi[q]] = False
    return valid, v_edge, quality


@jit(inner=True)
def _stable_order(x):
    """Indices that sort ``x`` (finite) stably: an insertion sort, linear for the nearly
    sorted x of a profile (x follows the image column but for the camera's tilt)."""
    n = x.size
    o = np.arange(n)
    for i in range(1, n):
        k = o[i]
        v = x[k]
        q = i
        while q > 0 and x[o[q - 1]] > v:
            o[q] = o[q - 1]
            q -= 1
        o[q] = k
    return o


@jit(warm=lambda: [(_x(), _x(), np.ones(8, np.bool_), _x(), _x(), _i8(8), 0.1, 5.0, 0.1, 0.8)])
def surface_finish(x, h, valid, quality, v_edge, u, edge_px, cell_w, floor_h,
                   cloud_contrast):
    """The last checks and the order of :func:`pilevision.profile.surface._profile_from`'s points.

    Points within ``edge_px`` of a wall are not valid. Where more than 20 are valid, those
    in the upper half of the pile (above half the highest; more than 10 of them) whose
    contrast is below ``cloud_contrast`` times their median are not either (a cloud of
    grains resting on the surface). Valid points below ``floor_h`` are ``on_floor``. Heights
    of the others become NaN and their contrast 0; everything is put in order of x (stably).
    The noise is ``1.4826 MAD / sqrt 6`` of the valid heights' second differences (NaN with
    10 or fewer). Returns ``(x, h, quality, valid, on_floor, u, v, order, n_cloud, noise)``.
    """
    n = x.size
    n_valid = 0
    h_top = -math.inf
    for i in range(n):
        if valid[i] and not (x[i] > edge_px and x[i] < cell_w - edge_px):
            valid[i] = False
        if valid[i]:
            n_valid += 1
            h_top = max(h_top, h[i])
    n_cloud = 0
    if n_valid > 20:
        n_thick = 0
        for i in range(n):
            if valid[i] and h[i] > 0.5 * h_top:
                n_thick += 1
        if n_thick > 10:
            q = np.empty(n_thick)
            k = 0
            for i in range(n):
                if valid[i] and h[i] > 0.5 * h_top:
                    q[k] = quality[i]
                    k += 1
            q_ref = _median(q)
            for i in range(n):
                if valid[i] and h[i] > 0.5 * h_top and quality[i] < cloud_contrast * q_ref:
                    valid[i] = False
                    n_cloud += 1
    order = _stable_order(x)
    xo, ho, qo = np.empty(n), np.empty(n), np.empty(n)
    vo, uo = np.empty(n), np.empty(n)
    valo, flo = np.empty(n, np.bool_), np.empty(n, np.bool_)
    n_valid = 0
    for k in range(n):
        i = order[k]
        ok = valid[i]
        xo[k] = x[i]
        ho[k] = h[i] if ok else math.nan
        qo[k] = quality[i] if ok else 0.0
        valo[k] = ok
        flo[k] = ok and h[i] < floor_h
        uo[k] = u[i]
        vo[k] = v_edge[i] if ok else math.nan
        n_valid += ok
    noise = math.nan
    if n_valid > 10:
        hv = np.empty(n_valid)
        k = 0
        for i in range(n):
            if valo[i]:
                hv[k] = ho[i]
                k += 1
        noise = 1.4826 * mad(hv[2:] - 2 * hv[1:-1] + hv[:-2]) / math.sqrt(6)
    return xo, ho, qo, valo, flo, uo, vo, order, n_cloud, noise


# ----------------------------------------------------------------------------- the peak
@jit(inner=True)
def _line(x, y, keep):
    """Least-squares slope and intercept of the points where ``keep``; NaN if degenerate."""
    n = 0
    sx = sy = 0.0
    for i in range(x.size):
        if keep[i]:
            n += 1
            sx += x[i]
            sy += y[i]
    xm, ym = sx / n, sy / n
    sxx = sxy = 0.0
    for i in range(x.size):
        if keep[i]:
            dx = x[i] - xm
            sxx += dx * dx
            sxy += dx * y[i]
    if not sxx > 0:
        return math.nan, math.nan
    m = sxy / sxx
    return m, ym - m * xm


@jit(warm=lambda: [(_x(), _x())])
def trimmed_line(x, y):
    """Line through ``(x, y)`` refitted once without the points beyond 3 robust sigmas
    (``1.4826 median |residual|``, at least 1e-4); NaN with fewer than 4 points kept."""
    n = x.size
    if n < 4:
        return math.nan, math.nan
    keep = np.ones(n, np.bool_)
    m, c = _line(x, y, keep)
    r = np.abs(y - (m * x + c))
    s = max(1.4826 * _median(r), 1e-4)
    nk = 0
    for i in range(n):
        keep[i] = r[i] < 3 * s
        nk += keep[i]
    if nk == n:
        return m, c
    if nk < 4:
        return math.nan, math.nan
    return _line(x, y, keep)


@jit(warm=lambda: [(_x(), _x(), 0.01, 1.5)])
def peak_in_window(xv, hv, gap, window):
    """:func:`pilevision.profile.surface._peak_in_window`: from the highest point, twice, the lines
    of the points within ``window`` on each side beyond ``gap`` (:func:`trimmed_line`,
    at least 6 a side) intersected, the apex moved there. Returns ``(x_p, h_m, one)``;
    ``one``: only one flank near the peak (then ``x_p`` as it got and ``h_m`` the highest
    point)."""
    n = xv.size
    if n == 0:
        return math.nan, math.nan, True
    i0 = 0
    for i in range(1, n):
        if hv[i] > hv[i0]:
            i0 = i
    x0, top = xv[i0], hv[i0]
    xl, hl = np.empty(n), np.empty(n)
    xr, hr = np.empty(n), np.empty(n)
    mL = cL = math.nan
    for _ in range(2):
        nl = nr = 0
        for i in range(n):
            if abs(xv[i] - x0) <= window:
                if xv[i] < x0 - gap:
                    xl[nl], hl[nl] = xv[i], hv[i]
                    nl += 1
                elif xv[i] > x0 + gap:
                    xr[nr], hr[nr] = xv[i], hv[i]
                    nr += 1
        if nl < 6 or nr < 6:
            return x0, top, True
        mL, cL = trimmed_line(xl[:nl], hl[:nl])
        mR, cR = trimmed_line(xr[:nr], hr[:nr])
        if not (mL > 0.05 and mR < -0.05):
            return x0, top, True
        xp = (cR - cL) / (mL - mR)
        if abs(xp - x0) > window / 2:
            return x0, top, True
        x0 = xp
    return x0, mL * x0 + cL, False


@jit(warm=lambda: [(_x(),)])
def running_median7(a):
    """Median of each value's 7 neighbours, the ends extended by repeating the end values
    (``scipy.ndimage.median_filter(a, 7, mode="nearest")``)."""
    n = a.size
    out = np.empty(n)
    win = np.empty(7)
    for i in range(n):
        for k in range(7):          # insertion sort of the window (np.sort is slow at 7)
            v = a[min(max(i + k - 3, 0), n - 1)]
            q = k
            while q > 0 and win[q - 1] > v:
                win[q] = win[q - 1]
                q -= 1
            win[q] = v
        out[i] = win[3]
    return out


def _x():
    return np.linspace(1.0, 2.0, 8)


def _i8(n):
    return np.zeros(n, np.int64)


def _prelude_args():
    x = _x()
    return (_i8(2), x[:2], 0, 0.0, 1, np.zeros(2, np.bool_), np.ones(2, np.bool_),
            np.ones((4, 2), np.float32), 8, 2, True)


def _band_surface_args():
    base2, obs2, bm2 = band_prelude(*_prelude_args())
    return (np.ones((2, 9), np.float32), base2, 2, bm2, obs2, _x()[:2] + 10.0, 9, 0.3, 1.5)


