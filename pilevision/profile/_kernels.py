"""Compiled loops of the profile stage: the working grey image, the backlight model, the
segmentation's columns, the sub-pixel edge in each column's band, and the peak.
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import _median, gauss_solve, jit, mad, readonly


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


@jit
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


@jit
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
    top, bottom = band_end_means(band, 4)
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


@jit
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


@jit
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


@jit
def _strided_median(img, mask, every, also, use_also):
    """Median of the finite values of ``img[::every, ::every]`` where ``mask`` (and
    ``also``, with ``use_also``) is True there; NaN where none is."""
    rows, cols = img.shape
    n = 0
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if mask[r, c] and (not use_also or also[r, c]) and math.isfinite(img[r, c]):
                n += 1
    v = np.empty(n)
    n = 0
    for r in range(0, rows, every):
        for c in range(0, cols, every):
            if mask[r, c] and (not use_also or also[r, c]) and math.isfinite(img[r, c]):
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
    p_med = _strided_median(norm, dark, 3, dark, False)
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
    pile_level = _strided_median(small, rest, 5, rest, False)
    lit = np.empty((rows, cols), np.bool_)
    for r in range(0, rows, 5):
        for c in range(0, cols, 5):
            lit[r, c] = norm[r, c] > thr
    backlight_level = _strided_median(small, inner, 5, lit, True)
    return surface_v, obstructed, rest, pile_fraction, empty, pile_level, backlight_level


# ----------------------------------------------------------------------------- the peak
@jit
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
