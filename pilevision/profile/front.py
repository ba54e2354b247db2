"""Front light: the pile seen by the light it reflects, against whatever stands behind the
cell (a dark board, a grey wall, the room), brighter or darker than it.

No single threshold separates such a pile from its background: the background need not be
uniform, and the pile may be brighter or darker than it. What separates them locally is

* the pile's granular texture (the relative local spread of the working image) against a
  background that is smooth at the working scale (out of focus, or plain);
* the contrast of the pile just below its surface against the background just above it,
  column by column (alone, where the grains are finer than the working grid and show no
  texture there);
* colour, where the image has it and the grey does not separate them: the combination of
  the channels that best tells the pile below the traced top from the background above it
  (tan sand before a grey wall of its own brightness).

:func:`front_normalised` finds the textured region resting on the floor, measures per
working column the pile level ``P`` just below its top and the background level ``B`` just
above, and maps the image per column affinely to ``J = P0 + (1 - P0) (I - P) / (B - P)``:
the background at 1, the pile at ``P0``, whatever their order. Because the map is affine
per column, the 50 % crossing between the local levels, the true edge, is where it was; the
backlit segmentation and edge tracer then run on ``J`` unchanged (:func:`front_band`).

:func:`detect_lighting` tells a backlit cell (its interior above the pile much brighter
than the pile, and smooth) from a front-lit one.
"""

from __future__ import annotations

import cv2
import numpy as np

from .._stats import median as _median

__all__ = ["front_normalised", "front_band", "detect_lighting", "separating_weights",
           "PILE_LEVEL"]

#: the pile's level in the normalised image (the background's is 1)
PILE_LEVEL = 0.1
#: the threshold between them
FRONT_THRESHOLD = 0.5 * (1.0 + PILE_LEVEL)
#: a backlit cell: its upper interior this many times brighter than the pile at the floor
BACKLIT_RATIO = 8.0


def _otsu(values, bins=128):
    """Otsu's threshold of ``values`` (1-D)."""
    lo, hi = float(np.min(values)), float(np.max(values))
    if not hi > lo:
        return lo
    q = np.minimum(((values - lo) * (bins / (hi - lo))).astype(np.int32), bins - 1)
    p = np.bincount(q, minlength=bins).astype(float)
    p /= max(p.sum(), 1)
    c = lo + (np.arange(bins) + 0.5) * ((hi - lo) / bins)
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * c)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        between = (mt * w0 - m0) ** 2 / (w0 * (1 - w0))
    between[~np.isfinite(between)] = 0
    return float(c[int(np.argmax(between))])


def _relative_texture(small):
    """Local spread (3x3) of the working image over its local mean."""
    m = cv2.blur(small, (3, 3))
    m2 = cv2.blur(small * small, (3, 3))
    return np.sqrt(np.clip(m2 - m * m, 0, None)) / np.maximum(m, 1e-4)


def _granularity(small, sm):
    """Relative granular texture of the working image: the square root of the smaller
    eigenvalue of the local structure tensor (3x3 gradients, 5x5 window) over the local
    mean ``sm``. A grain texture varies in every direction and scores high; a smooth
    background and the straight edges of what stands behind the cell (a shelf, a box, the
    pile's own surface) vary in one direction only and score near 0."""
    # (OpenCV's element-wise operations: one pass each over the float32 image)
    gx = cv2.Sobel(small, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3)
    jxx = cv2.blur(cv2.multiply(gx, gx), (5, 5))
    jyy = cv2.blur(cv2.multiply(gy, gy), (5, 5))
    jxy = cv2.blur(cv2.multiply(gx, gy), (5, 5))
    half = cv2.addWeighted(jxx, 0.5, jyy, -0.5, 0.0)
    l2 = cv2.subtract(cv2.addWeighted(jxx, 0.5, jyy, 0.5, 0.0), cv2.magnitude(half, jxy))
    return cv2.divide(cv2.sqrt(cv2.max(l2, 0.0)), cv2.max(sm, 1e-4), scale=1.0 / 8.0)


def _run_tops(mask, floor_r):
    """Per column, the top row of the run of ``mask`` resting on row ``floor_r`` (the
    lowest row at or above the floor not in ``mask``, plus one; ``floor_r + 1`` when
    the floor's own row is not in it). (Each row's rank, one more than its index, kept
    per floor line, zeroed in ``mask``, the column's largest: one pass of cv2.reduce.)"""
    rank = _floor_rank(mask.shape[0], floor_r)
    return cv2.reduce(rank * ~mask, 0, cv2.REDUCE_MAX)[0].astype(np.int64)


_RANK: dict = {}


def _floor_rank(rows, floor_r):
    """Per pixel of the working grid its row's index plus one at or above ``floor_r``,
    0 below it (uint8, uint16 beyond 254 rows); kept for the last few floor lines."""
    key = (rows, floor_r.tobytes())
    got = _RANK.get(key)
    if got is None:
        dt = np.uint8 if rows < 255 else np.uint16
        r = np.arange(rows)[:, None]
        got = np.where(r <= floor_r[None, :], r + 1, 0).astype(dt)
        got.setflags(write=False)
        if len(_RANK) >= 8:
            _RANK.clear()
        _RANK[key] = got
    return got


def _smooth_cols(values, ok, size=7):
    """A running median over ``size`` columns of the ``ok`` values, interpolated to all."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    from scipy.ndimage import median_filter
    v = median_filter(values[idx], size=min(size, idx.size), mode="nearest")
    return np.interp(np.arange(values.size), idx, v)


def _levels(sm, top, floor_r, top_r, pile_col):
    """Per working column the pile level ``P`` (rows 3-6 below the textured top, which the
    texture window puts a row or two above the edge, where the pile is thick enough) and
    the background level ``B`` (rows 2-4 above it; 5-7 rows above the floor where no pile
    rests), both smoothed over the columns; None without them."""
    rows, cols = sm.shape
    cidx = np.arange(cols)[:, None]
    has = floor_r >= 0
    below = np.clip(top[:, None] + np.arange(3, 7)[None, :], 0, np.maximum(floor_r, 0)[:, None])
    above = top[:, None] - np.arange(2, 5)[None, :]
    # (only where the pile is thick enough for those rows to miss the floor's edge: the
    # thin tail takes the level of the nearest thicker column)
    thick = pile_col & has & (top + 8 <= floor_r)
    P = np.where(thick, sm[below, cidx].mean(axis=1), np.nan)
    ok_b = pile_col & has & (above[:, -1] >= top_r)
    B = np.where(ok_b, sm[np.clip(above, 0, rows - 1), cidx].mean(axis=1), np.nan)
    # one material: a level far from the pile's typical one is not the pile's (the run
    # climbed the stream, or the texture of what is behind the cell)
    fin = np.isfinite(P)
    if fin.sum() >= 3 and np.isfinite(B).any():
        p_med, b_med = _median(P[fin]), _median(B[np.isfinite(B)])
        P = np.where(np.abs(P - p_med) > 0.5 * abs(b_med - p_med), np.nan, P)
    P_s = _smooth_cols(P, np.isfinite(P))
    B_s = _smooth_cols(B, np.isfinite(B))
    if P_s is None or B_s is None:
        return None
    # a column with no pile (or under 4 rows of it) takes its background from 5-7 rows
    # above the floor, above a thin tail
    near_floor = np.clip(floor_r[:, None] - np.arange(5, 8)[None, :], 0, rows - 1)
    bare = has & ~pile_col
    B_s = np.where(bare, sm[near_floor, cidx].mean(axis=1), B_s)
    return P_s, B_s


#: textured patches smaller than this share of the largest are specks, not a pile
SPECK_SHARE = 0.02


def _textured(tex, inner):
    """The textured pixels (above Otsu's threshold of the log texture over the interior,
    cleaned) and that threshold; None when the interior is too small."""
    vals = tex[::2, ::2][inner[::2, ::2]]
    if vals.size < 20:
        return None
    thr_t = np.exp(_otsu(np.log(np.maximum(vals, 1e-4))))
    textured = ((tex > thr_t) & inner).astype(np.uint8)
    k3 = np.ones((3, 3), np.uint8)
    textured = cv2.morphologyEx(textured, cv2.MORPH_CLOSE, k3)
    textured = cv2.morphologyEx(textured, cv2.MORPH_OPEN, k3)
    # a smoother patch of grains a few rows tall does not break the pile
    textured = cv2.morphologyEx(textured, cv2.MORPH_CLOSE, np.ones((7, 1), np.uint8))
    textured &= inner.astype(np.uint8)
    # a pile's texture covers an area; the corners of what stands behind the cell (a
    # shelf's, a box's: they vary in two directions too) are specks: the patches under
    # SPECK_SHARE of the largest go
    n, lab, stats, _ = cv2.connectedComponentsWithStats(textured, connectivity=8,
                                                        ltype=cv2.CV_16U)
    if n > 2:
        area = stats[:, cv2.CC_STAT_AREA]
        keep = area >= SPECK_SHARE * area[1:].max()
        keep[0] = False
        if not keep[1:].all():
            return np.take(keep, lab), thr_t
    return textured.astype(bool), thr_t


def _trace(sm, tex, thr_t, textured, geo):
    """``(J, dark, (P, B), top, near)`` of the working image ``sm`` (smoothed at the
    grain's scale) given the texture (``near``: within two pixels of it): see
    :func:`front_normalised`; None without a pile."""
    inner, floor_r = geo["inner"], geo["floor_r"]
    rows, cols = sm.shape
    top = _run_tops(textured, floor_r)
    pile_col = (floor_r - top + 1) >= 4
    if pile_col.sum() < 3:
        return None
    got = _levels(sm, top, floor_r, geo["top_r"], pile_col)
    if got is None:
        return None
    P_s, B_s = got
    d = B_s - P_s
    med = _median(d[pile_col])
    sign = 1.0 if med >= 0 else -1.0
    # a column whose background is nearly at the pile's level (a dark strip of the room
    # behind dark grains) takes the background of its neighbours
    weak = sign * d < 0.5 * (sign * med)
    if weak.any() and not weak.all():
        B_s = np.interp(np.arange(cols), np.flatnonzero(~weak), B_s[~weak])
        d = B_s - P_s
    d = sign * np.maximum(sign * d, 0.05 * np.maximum(np.abs(P_s), np.abs(B_s)) + 1e-4)
    B_s = P_s + d
    # (float32, as the working image)
    J = sm - P_s.astype(np.float32)[None, :]
    J *= ((1 - PILE_LEVEL) / d).astype(np.float32)[None, :]
    J += np.float32(PILE_LEVEL)
    np.clip(J, -1.0, 3.0, out=J)
    near = _near_texture(textured)
    # the run on the floor stops where two rows are smooth and at the background's level:
    # the gap between the apex and the grains falling above it
    bg = ((J > 0.9) & (tex < thr_t)).view(np.uint8)
    bg = cv2.erode(bg, np.ones((2, 1), np.uint8), anchor=(0, 0)).view(bool)
    # ... and where it is under three columns wide (a chain of grains falling)
    run = cv2.morphologyEx((textured & ~bg).view(np.uint8), cv2.MORPH_OPEN,
                           np.ones((1, 3), np.uint8)).view(bool)
    top = np.maximum(top, _run_tops(run, floor_r))
    # ... and its height profile is opened over 7 columns (a peak narrower than that is
    # the stream or grains falling, not the pile's apex, which J still keeps in the pile)
    hgt = np.where(floor_r >= 0, floor_r - top, 0).astype(np.float32)[None, :]
    k7 = np.ones((1, 7), np.uint8)
    hgt = cv2.dilate(cv2.erode(hgt, k7, borderType=cv2.BORDER_REPLICATE), k7,
                     borderType=cv2.BORDER_REPLICATE)[0].astype(np.int64)
    top = np.where(floor_r >= 0, floor_r - hgt, top)
    r = np.arange(rows)[:, None]
    # the pile: what is at its level next to texture (with the stream above the apex), and
    # the textured run on the floor below its top rows (the gaps between bright grains)
    dark = ((r >= top[None, :] + 3) | ((J < FRONT_THRESHOLD) & near)) & inner
    # away from texture it is background, whatever its level (a room's shapes)
    np.maximum(J, 1.0, out=J, where=~near)
    return J, dark, (P_s, B_s), top, near


def _near_texture(textured):
    """The pixels within two (5x5) of a textured one."""
    return cv2.dilate(textured.view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)


#: the colour projection is used when it separates pile and background this many times
#: better than the grey (contrast over the spread within pile and background)
COLOUR_GAIN = 1.5
#: ... and the grey does not: the difference of its levels under their spread
GREY_SEPARATES = 1.0
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def _seeds(top, textured, geo, near=None):
    """The pile just below the traced ``top`` (the textured run, 3 rows down to 2 above
    the floor) and the background just above it (3-20 rows, away from texture); None
    with under 30 pixels of either."""
    inner, floor_r = geo["inner"], geo["floor_r"]
    r = np.arange(inner.shape[0])[:, None]
    inside, above_floor = _seed_region(inner, floor_r)
    pile = textured & above_floor & (r >= top[None, :] + 3)
    near = _near_texture(textured) if near is None else near
    back = inside & ~near & (r <= top[None, :] - 3) & (r >= top[None, :] - 20)
    if np.count_nonzero(pile) < 30 or np.count_nonzero(back) < 30:
        return None
    return pile, back


_SEED_REGION: dict = {}


def _seed_region(inner, floor_r):
    """The interior over the columns with a floor, and that interior 2 rows above the
    floor and higher (:func:`_seeds`); kept for the last few geometries (read-only
    arrays, :func:`pilevision.profile.segment._geometry`'s)."""
    # (the geometry's arrays are kept with it, so their ids name them while kept)
    key = (id(inner), id(floor_r))
    got = _SEED_REGION.get(key)
    if got is None or got[0] is not inner or got[1] is not floor_r:
        r = np.arange(inner.shape[0])[:, None]
        inside = inner & (floor_r >= 0)[None, :]
        got = (inner, floor_r, inside, inside & (r <= floor_r[None, :] - 2))
        if inner.flags.writeable or floor_r.flags.writeable:
            return got[2:]          # (not the geometry's: not kept)
        for g in got[2:]:
            g.setflags(write=False)
        if len(_SEED_REGION) >= 8:
            _SEED_REGION.clear()
        _SEED_REGION[key] = got
    return got[2:]


def _weakest_stretch(img, pile, back, n=6):
    """The separation (:func:`_separation`) of ``pile`` and ``back`` over all their
    columns and the least over ``n`` stretches of the columns that hold pile seeds (each
    with 30 pixels of both at least), and that stretch's columns ``(c0, c1)`` (None: the
    whole). From the columns' sums, one pass."""
    sums = []
    g = img.astype(float)
    for m in (pile, back):
        # (the rows that hold any: the others add nothing to the columns' sums)
        rr = np.flatnonzero(m.any(axis=1))
        r0, r1 = (rr[0], rr[-1] + 1) if rr.size else (0, 0)
        v = np.where(m[r0:r1], g[r0:r1], 0.0)
        sums.append(np.cumsum(np.stack([np.count_nonzero(m, axis=0), v.sum(axis=0),
                                        (v * v).sum(axis=0)]), axis=1))

    def sep(c0, c1):            # columns c0 .. c1 - 1
        st = []
        for cs in sums:
            tot = cs[:, c1 - 1] - (cs[:, c0 - 1] if c0 > 0 else 0)
            k = max(tot[0], 1.0)
            st.append((tot[0], tot[1] / k, max(tot[2] / k - (tot[1] / k) ** 2, 0.0)))
        (n_p, m_p, v_p), (n_b, m_b, v_b) = st
        if n_p < 30 or n_b < 30:
            return np.inf
        return abs(m_b - m_p) / np.sqrt(max(v_p + v_b, 1e-18))

    best, where = sep(0, img.shape[1]), None
    cols = np.flatnonzero(pile.any(axis=0))
    for chunk in np.array_split(cols, n) if cols.size >= n else ():
        s_c = sep(int(chunk[0]), int(chunk[-1]) + 1)
        if s_c < best:
            best, where = s_c, (int(chunk[0]), int(chunk[-1]) + 1)
    return best, where


def _separation(img, pile, back):
    """The difference of the mean levels of ``pile`` and ``back`` over their spread."""
    gp, gb = img[pile], img[back]
    return abs(float(gb.mean()) - float(gp.mean())) / np.sqrt(
        max(float(gp.var()) + float(gb.var()), 1e-18))


def separating_weights(colour, grey, seeds):
    """The channel weights that best tell the pile from its background in a colour
    working image (Fisher's discriminant of the pile just below the traced top and the
    background just above it), scaled and offset to the grey's noise and background
    level: ``(weights, offset)``; None where the grey separates them
    (:data:`GREY_SEPARATES`, all along the surface: over each sixth of its columns) or
    the colour does not do :data:`COLOUR_GAIN` times better where the grey is weakest
    (a grey pile before a grey wall: nothing to gain; tan sand before a grey wall at its
    own brightness: blue against red). ``seeds``: :func:`_seeds` of the trace."""
    pile, back = seeds
    # (only where the grey's levels overlap, their difference under their spread, along
    # some stretch of the surface (a background that darkens towards a corner): a
    # difference of channels weighs each pixel's own noise, which the working grid
    # averages away, more than the grey does)
    sep, weakest = _weakest_stretch(grey, pile, back)
    if sep >= GREY_SEPARATES:
        return None
    gb = grey[back]
    colour = colour() if callable(colour) else colour
    cp, cb = colour[pile].astype(float), colour[back].astype(float)
    cb_mean = cb.mean(axis=0)
    delta = cb_mean - cp.mean(axis=0)
    S = np.cov(cp, rowvar=False) + np.cov(cb, rowvar=False)
    S += np.eye(3) * (1e-6 + 1e-3 * np.trace(S) / 3)
    lda = np.linalg.solve(S, delta)
    w = lda * np.sign(lda @ delta)
    if weakest is not None:
        # the gain where the grey is weakest
        c0, c1 = weakest
        cp = colour[:, c0:c1][pile[:, c0:c1]].astype(float)
        cb = colour[:, c0:c1][back[:, c0:c1]].astype(float)
    d_w = cb.mean(axis=0) - cp.mean(axis=0)
    S_w = np.cov(cp, rowvar=False) + np.cov(cb, rowvar=False)

    def cnr(v):
        return abs(float(v @ d_w)) / np.sqrt(max(float(v @ S_w @ v), 1e-18))

    if cnr(w) < COLOUR_GAIN * cnr(_LUMA):
        return None
    # the grey's noise, the grey background's level
    w = w * np.sqrt(float(_LUMA @ S @ _LUMA) / max(float(w @ S @ w), 1e-18))
    if float(w @ delta) * float(_LUMA @ delta) < 0:
        w = -w
    offset = float(gb.mean()) - float(cb_mean @ w)
    return w.astype(np.float32), offset


def _trace_separation(sm, got, colour=None):
    """:func:`_separation` of the levels below and above a trace's top (``got``, its
    :func:`_seeds`; 0 without), the better of the grey's and (with ``colour``) the best
    combination of the channels'."""
    if got is None:
        return 0.0
    sep = _separation(sm, *got)
    if colour is not None:
        # (Fisher's: the best of every combination of the channels)
        cp, cb = colour[got[0]].astype(float), colour[got[1]].astype(float)
        delta = cb.mean(axis=0) - cp.mean(axis=0)
        S = np.cov(cp, rowvar=False) + np.cov(cb, rowvar=False)
        S += np.eye(3) * (1e-6 + 1e-3 * np.trace(S) / 3)
        sep = max(sep, float(np.sqrt(max(delta @ np.linalg.solve(S, delta), 0.0))))
    return sep


def front_normalised(small, geo, colour=None):
    """The normalised image ``J`` of a front-lit working image (see the module notes).

    The working image is first smoothed at the grain's scale (Gaussian, sigma one working
    pixel), so that ``J`` of a pile of bright grains with dark gaps between them is the
    pile's mean level, not its texture; the smoothing is symmetric, so the 50 % crossing
    of an edge stays where it is. The pile is the run of granular texture
    (:func:`_granularity`, above Otsu's threshold over the interior) resting on the floor.
    With ``colour`` (the working image's linear R, G, B), the levels are those of the
    channels' combination that best separates that pile from the background above it
    (:func:`separating_weights`), where it separates them clearly better than the grey.

    Parameters
    ----------
    small : ndarray (rows, cols), float32
        Working image, linear grey.
    geo : dict
        :func:`pilevision.profile.segment._geometry`'s.
    colour : ndarray (rows, cols, 3), float32, or a function returning one, optional
        The working image in linear R, G, B (a function: made only when it is needed).

    Returns
    -------
    tuple or None
        ``(J, dark, levels, weights)``: the normalised image (float32), the pile
        candidates (the textured run on the floor, and J below :data:`FRONT_THRESHOLD`
        next to texture), ``(P, B)``, the pile and background levels per working column,
        and ``(weights, offset)`` of the colour combination used (None: the grey); None
        when no pile rests on the floor.
    """
    sm = cv2.GaussianBlur(small, (5, 5), 1.0)
    tex = _granularity(small, sm)
    got = _textured(tex, geo["inner"])
    if got is None:
        return None
    textured, thr_t = got
    first = _trace(sm, tex, thr_t, textured, geo)
    seeds = None if first is None else _seeds(first[3], textured, geo, first[4])
    sep = _trace_separation(sm, seeds)
    if sep < GREY_SEPARATES and colour is not None:
        colour = colour() if callable(colour) else colour
        sep = _trace_separation(sm, seeds, colour)
    if sep < GREY_SEPARATES:
        # no texture at the working scale (grains finer than it, the camera's noise
        # stronger): the texture's run has no step of level at its top, in the grey nor
        # in a channel; the contrast's run, when its top is a clearer step
        run = _contrast_run(sm, colour, geo)
        if run is not None:
            ctex = run.astype(np.float32)
            other = _trace(sm, ctex, 0.5, run, geo)
            o_seeds = None if other is None else _seeds(other[3], run, geo, other[4])
            if _trace_separation(sm, o_seeds, colour) > sep:
                first, textured, tex, thr_t, seeds = other, run, ctex, 0.5, o_seeds
    if first is None:
        return None
    if colour is not None and seeds is not None:
        wts = separating_weights(colour, small, seeds)
        if wts is not None:
            colour = colour() if callable(colour) else colour
            y = (colour.reshape(-1, 3) @ wts[0]).reshape(small.shape) + np.float32(wts[1])
            sy = cv2.GaussianBlur(y.astype(np.float32), (5, 5), 1.0)
            second = _trace(sy, tex, thr_t, textured, geo)
            if second is not None:
                return second[:3] + (wts,)
    return first[:3] + (None,)


def _otsu_split(values, bins=128):
    """Otsu's threshold of ``values`` and the share of their variance it explains."""
    thr = _otsu(values, bins)
    lo, hi = values <= thr, values > thr
    if not lo.any() or not hi.any():
        return thr, 0.0
    total = float(values.var())
    between = lo.mean() * hi.mean() * (float(values[hi].mean()) - float(values[lo].mean())) ** 2
    return thr, between / max(total, 1e-18)


def _contrast_run(sm, colour, geo):
    """Pile candidates by contrast alone, for grains too fine to show a texture at the
    working scale: of the grey and (with ``colour``) each channel and the red and blue
    chromaticities, the one that Otsu's
    threshold over the interior splits best; the side of that threshold that fills more
    of the interior's bottom rows than of its top rows (the pile rests on the floor, the
    background stands above it). None when no side does."""
    inner, floor_r, top_r = geo["inner"], geo["floor_r"], geo["top_r"]
    chans = [sm]
    colour = colour() if callable(colour) else colour
    if colour is not None:
        chans += [cv2.GaussianBlur(np.ascontiguousarray(colour[..., c]), (5, 5), 1.0)
                  for c in range(3)]
        # the chromaticities, which the light's falloff and the lens's vignetting leave
        total = np.maximum(colour.sum(axis=2), 1e-4)
        chans += [cv2.GaussianBlur(np.ascontiguousarray(colour[..., c] / total), (5, 5),
                                   1.0) for c in (0, 2)]
    best = None
    for ch in chans:
        vals = ch[::2, ::2][inner[::2, ::2]]
        if vals.size < 20:
            return None
        thr, eta = _otsu_split(vals.astype(float))
        if best is None or eta > best[0]:
            best = (eta, ch, thr)
    _, ch, thr = best
    rows = sm.shape[0]
    r = np.arange(rows)[:, None]
    height = np.maximum(floor_r - top_r, 1)[None, :]
    bottom = inner & (r > floor_r[None, :] - 0.15 * height)
    upper = inner & (r < top_r[None, :] + 0.3 * height)
    above = ch > thr
    for side in (above, ~above):
        if side[bottom].mean() > side[upper].mean() + 0.2:
            m = cv2.morphologyEx((side & inner).astype(np.uint8), cv2.MORPH_OPEN,
                                 np.ones((3, 3), np.uint8))
            return m.astype(bool) & inner
    return None


def front_band(lin, u, column_u, levels, ncol, first_row=None, v_floor=None):
    """The gathered bands ``lin`` (one full-resolution column ``u`` per row) mapped to the
    normalised scale of :func:`front_normalised` with its working columns' levels, and
    the local background level per column (the band's top samples, a running median
    over ``ncol`` columns) for the edge tracer.

    With ``first_row`` (the image row of each band's first sample) and ``v_floor`` (the
    floor line's v per column), the samples more than half a pixel below the floor (the
    frame, of any level against a front-lit background) are set to the pile's level just
    below its surface (the bands' bottom samples where they are inside the pile, a
    running median over 31 columns, the nearest where none), and the frame's share of
    the rows above the floor that the optics' blur gives them is replaced by that level
    (:func:`_frame_to_pile`): a thin layer on the floor is then traced against its own
    level, and a bare floor is an edge at the floor line. (The
    working image's level ``P`` is lower than that of a textured pile: it is reduced in
    camera values, and the mean of a tone curve is not the tone curve of the mean.)"""
    P, B = levels
    p = np.interp(u, column_u, P)
    b = np.interp(u, column_u, B)
    # (float32, as the bands)
    J = lin - p.astype(np.float32)[:, None]
    J *= ((1 - PILE_LEVEL) / (b - p)).astype(np.float32)[:, None]
    J += np.float32(PILE_LEVEL)
    if v_floor is not None:
        n, m = J.shape
        vf = np.asarray(v_floor, dtype=float)
        first = np.asarray(first_row)
        clear = first + (m - 1) < vf - 2.5          # the band's bottom inside the pile
        bottom = J[:, -4:].mean(axis=1)
        ok = clear & (bottom < 0.5 * (1 + PILE_LEVEL))
        level = _smooth_cols(bottom.astype(float), ok, size=31)
        level = np.full(n, PILE_LEVEL) if level is None else level
        J = _frame_to_pile(J, first, vf, level)
    top = J[:, :4].mean(axis=1)
    from scipy.ndimage import median_filter
    b_model = median_filter(top.astype(float), size=max(3, ncol), mode="nearest")
    return np.ascontiguousarray(J, dtype=np.float32), np.clip(b_model, 0.3, 3.0)


def _frame_blur(J, dv, frame):
    """The blur (Gaussian sigma, px) of the floor's edge, from the bands of the bare floor
    (the background down to the floor line, the frame below it): the sigma of
    ``J = B + (F - B) Phi(dv / sigma)`` that fits them best; 1 px where fewer than 20
    columns are bare."""
    from scipy.special import ndtr

    sel = (dv > -6.5) & (dv < -3.5)
    cnt = sel.sum(axis=1)
    B = np.where(cnt > 0, (J * sel).sum(axis=1) / np.maximum(cnt, 1), np.nan)
    with np.errstate(invalid="ignore"):
        bare = (cnt > 0) & (np.abs(B - 1.0) < 0.15) & (np.abs(frame - B) > 0.3)
    b = np.flatnonzero(bare)
    if b.size < 20:
        return 1.0
    b = b[::max(1, b.size // 100)]       # (a hundred columns are enough)
    # the bare columns' edge only, its step scaled to 0-1
    near = (dv[b] > -4) & (dv[b] < 4)
    phi = (J[b] - B[b, None]) / (frame[b, None] - B[b, None])
    x, y = dv[b][near], phi[near]
    sig = np.linspace(0.4, 3.0, 27)
    cost = [float(np.mean((ndtr(x / s_) - y) ** 2)) for s_ in sig]
    return float(sig[int(np.argmin(cost))])


def _frame_to_pile(J, first, vf, level):
    """The bands ``J`` with the frame below the floor seen as the pile (``level`` per
    column): the rows more than half a pixel below the floor line (``dv`` rows from it:
    the bands start at image rows ``first``, the floor line is at ``vf``) at that level,
    and in the rows above it the frame's share (its blurred step ``Phi(dv / sigma)``,
    :func:`_frame_blur`) moved from the frame's level (rows 2-4 below the floor) to the
    pile's. A bare floor is then an edge at the floor line and a
    thin layer on it an edge at its own surface, whatever the frame's level, as in a
    backlit cell whose frame is as dark as its pile."""
    from scipy.special import ndtr

    lv = level[:, None].astype(np.float32)
    out = np.array(J, dtype=np.float32)
    m = J.shape[1]
    # (only the bands whose bottom is below the floor line: dv grows along each band)
    bottom = (first + (m - 1)) - vf
    a = np.flatnonzero(bottom > 0.5)
    if a.size == 0:
        return out
    dv = (first[a, None] + np.arange(m)[None, :]) - vf[a, None]
    out[a] = np.where(dv > 0.5, lv[a], out[a])
    # (only the bands that reach the frame)
    ca = np.flatnonzero(bottom[a] >= 2)
    if ca.size == 0:
        return out
    c = a[ca]
    Jc, dc = J[c], dv[ca]
    sel = (dc >= 2) & (dc <= 4)
    frame = (Jc * sel).sum(axis=1) / np.maximum(sel.sum(axis=1), 1)
    sigma = _frame_blur(Jc, dc, frame)
    near = (dc > -3 * sigma) & (dc <= 0.5)
    rr, kk = np.nonzero(near)
    phi = ndtr(dc[rr, kk] / sigma).astype(np.float32)
    out[c[rr], kk] += (lv[c[rr], 0] - frame[rr].astype(np.float32)) * phi
    return out


def detect_lighting(small, geo) -> str:
    """"back" when the cell's upper interior is much brighter than the darkest part of its
    bottom (where a pile rests: :data:`BACKLIT_RATIO`), as bright as the brightest of the
    interior and smooth, as a backlight is; else "front"."""
    inner, top_r, floor_r = geo["inner"], geo["top_r"], geo["floor_r"]
    cols_in = np.flatnonzero(geo["any_in"])
    if cols_in.size < 3:
        return "back"
    height = np.median(floor_r[cols_in] - top_r[cols_in])
    r = np.arange(small.shape[0])[:, None]
    upper = inner & (r < top_r[None, :] + 0.3 * height)
    lower = inner & (r > floor_r[None, :] - 0.2 * height)
    if upper.sum() < 10 or lower.sum() < 10:
        return "back"
    t = float(np.median(small[upper]))
    low = float(np.percentile(small[lower], 10))
    hi = float(np.percentile(small[inner], 95))
    q25, q75 = np.percentile(small[upper], [25, 75])
    smooth = (float(np.median(_relative_texture(small)[upper])) < 0.05
              and (q75 - q25) < 0.25 * t)
    return "back" if (t > BACKLIT_RATIO * max(low, 1e-4) and t > 0.7 * hi and smooth) \
        else "front"
