"""Front light: the pile seen by the light it reflects, against whatever stands behind the
cell (a dark board, a grey wall, the room), brighter or darker than it.

No single threshold separates such a pile from its background: the background need not be
uniform, and the pile may be brighter or darker than it. What separates them locally is

* the pile's granular texture (the relative local spread of the working image) against a
  background that is smooth at the working scale (out of focus, or plain);
* the contrast of the pile just below its surface against the background just above it,
  column by column.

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

__all__ = ["front_normalised", "front_band", "detect_lighting", "PILE_LEVEL"]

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
    hist, edges = np.histogram(values, bins=bins, range=(lo, hi))
    p = hist.astype(float) / max(hist.sum(), 1)
    c = 0.5 * (edges[1:] + edges[:-1])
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


def _floor_runs(mask, floor_r):
    """Per column, the height (rows) of the run of ``mask`` resting on row ``floor_r``."""
    rows, cols = mask.shape
    r = np.arange(rows)[:, None]
    # rows from the floor up; the run ends at the first row not in the mask
    off = np.clip(floor_r[None, :] - r, 0, rows - 1)
    col = mask[off, np.arange(cols)[None, :]] & (r <= floor_r[None, :])
    miss = ~col
    run = np.where(miss.any(axis=0), np.argmax(miss, axis=0), rows)
    run = np.where(floor_r >= 0, np.minimum(run, floor_r + 1), 0)
    return run


def _smooth_cols(values, ok, size=7):
    """A running median over ``size`` columns of the ``ok`` values, interpolated to all."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    from scipy.ndimage import median_filter
    sm = median_filter(values[idx], size=min(size, idx.size), mode="nearest")
    return np.interp(np.arange(values.size), idx, sm)


def front_normalised(small, geo):
    """The normalised image ``J`` of a front-lit working image (see the module notes).

    Parameters
    ----------
    small : ndarray (rows, cols), float32
        Working image, linear grey.
    geo : dict
        :func:`pilevision.profile.segment._geometry`'s.

    Returns
    -------
    tuple or None
        ``(J, dark, levels)``: the normalised image (float32), the pile candidates (J below
        :data:`FRONT_THRESHOLD` and textured or next to texture) and ``(P, B)``, the pile
        and background levels per working column; None when nothing textured rests on
        the floor.
    """
    inner, floor_r = geo["inner"], geo["floor_r"]
    rows, cols = small.shape
    tex = _relative_texture(small)
    vals = np.log(np.maximum(tex[inner], 1e-4))
    if vals.size < 20:
        return None
    thr_t = np.exp(_otsu(vals))
    textured = ((tex > thr_t) & inner).astype(np.uint8)
    textured = cv2.morphologyEx(textured, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    textured = cv2.morphologyEx(textured, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    run = _floor_runs(textured.astype(bool) & inner, floor_r)
    top = floor_r - run + 1
    pile_col = run >= 4
    if pile_col.sum() < 3:
        return None
    # per column, 4 rows just below the textured top (the pile) and 3 just above it
    # (the background), kept inside the column's interior
    cidx = np.arange(cols)
    has = floor_r >= 0
    below = np.clip(top[:, None] + np.arange(1, 5)[None, :], 0, np.maximum(floor_r, 0)[:, None])
    above = top[:, None] - np.arange(2, 5)[None, :]
    P = np.where(pile_col & has, np.median(small[below, cidx[:, None]], axis=1), np.nan)
    ok_b = pile_col & has & (above[:, -1] >= geo["top_r"])
    B = np.where(ok_b, np.median(small[np.clip(above, 0, rows - 1), cidx[:, None]], axis=1),
                 np.nan)
    bare = has & ~pile_col
    P_s = _smooth_cols(P, np.isfinite(P))
    B_s = _smooth_cols(B, np.isfinite(B))
    if P_s is None or B_s is None:
        return None
    # where no pile rests on the floor, the background there is the column's reference
    near_floor = np.clip(floor_r[:, None] - np.arange(4)[None, :], 0, rows - 1)
    B_s = np.where(bare, np.median(small[near_floor, cidx[:, None]], axis=1), B_s)
    d = B_s - P_s
    sign = 1.0 if np.median(d[pile_col]) >= 0 else -1.0
    d = sign * np.maximum(sign * d, 0.05 * np.maximum(np.abs(P_s), np.abs(B_s)) + 1e-4)
    B_s = P_s + d
    J = (PILE_LEVEL + (1 - PILE_LEVEL) * (small - P_s[None, :]) / d[None, :])
    J = np.clip(J, -1.0, 3.0).astype(np.float32)
    near = cv2.dilate(textured, np.ones((5, 5), np.uint8)).astype(bool)
    # the pile: its own level, or its texture (the gaps between bright grains are
    # background-like in level), holes filled
    dark = cv2.morphologyEx(((J < FRONT_THRESHOLD) & near).astype(np.uint8),
                            cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
    from scipy.ndimage import binary_fill_holes
    dark = binary_fill_holes(dark) & inner
    # away from texture it is background, whatever its level (a room's shapes)
    J = np.where(near, J, np.maximum(J, 1.0)).astype(np.float32)
    return J, dark, (P_s, B_s)


def front_band(lin, u, column_u, levels, ncol):
    """The gathered bands ``lin`` (one full-resolution column ``u`` per row) mapped to the
    normalised scale of :func:`front_normalised` with its working columns' levels, and
    the local background level per column (the band's top samples, a running median
    over ``ncol`` columns) for the edge tracer."""
    P, B = levels
    p = np.interp(u, column_u, P)[:, None]
    b = np.interp(u, column_u, B)[:, None]
    J = (PILE_LEVEL + (1 - PILE_LEVEL) * (lin - p) / (b - p)).astype(np.float32)
    top = J[:, :4].mean(axis=1)
    from scipy.ndimage import median_filter
    b_model = median_filter(top.astype(float), size=max(3, ncol), mode="nearest")
    return np.ascontiguousarray(J), np.clip(b_model, 0.3, 3.0)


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
