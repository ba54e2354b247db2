"""Finding a transparent box: its inner edges seen as thin lines (:func:`find_box`).

An acrylic box, or one framed by thin profiles, has no dark frame around a lit interior:
its inner edges are thin lines, darker or brighter than what stands behind them (a lit
panel, a wall, the room). The steps: a ridge filter (the second derivative of the
log-intensity across near-horizontal and near-vertical directions, so that a line's
contrast counts relative to its surroundings) on a reduced copy; the strongest straight
ridges of each direction by a projection over a range of angles (the ridge sheared by
each); the four that make a quadrilateral of the cell's aspect, at each line width and
sign searched, the one whose lines are seen as thin lines at full resolution taken; each
refined at full resolution (the midpoint of the line's two 50 % edges on profiles
across it sized to the line's measured width, each edge against the level just outside
it: what stands behind need not be evenly lit) and fitted with the robust lines of
:mod:`pilevision.calibrate.lines`; the corners as for the framed cell
(:func:`pilevision.calibrate.detect.find_cell`), hidden bottom corners inferred.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from ..errors import CalibrationError
from ..io.images import to_linear
from ..io.response import resolve
from . import detect
from .lines import _intersect

__all__ = ["find_box"]

#: the angles (deg) searched for the edges' directions, about the image's axes
MAX_TILT_DEG = 8.0
#: the ridge is averaged over blocks of this many px along the lines before their search
ALONG_BLOCK = 4
#: the strongest peaks of each angle's projection kept as candidate lines
PEAKS_PER_ANGLE = 48
#: a profile counts when the levels on the line's two sides differ by less than this share
#: of the line's depth (log intensity): where the pile meets the line, what shows through
#: the line differs across it and moves its centre (0.3-0.6 px on front-lit renders)
SIDE_STEP_MAX = 0.12
#: ... plus this much (log intensity: 3 %), for lines that saturate (a glinting edge on a
#: bright background has little depth left) and the sides' noise on smooth backgrounds
SIDE_STEP_FLOOR = 0.03
#: each side's level is taken from this far (px) beyond the line's expected edge (its blur)
SIDE_GAP_PX = 3.0
#: a line seen with even sides (within :data:`SIDE_STEP_FLOOR`) on at least this many
#: profiles spread over this share of its length is refined on those alone
MIN_EVEN = 40
EVEN_EXTENT = 0.3
#: the least line width (px) the profiles across a line are sized for
MIN_WIDTH_PX = 1.5
#: the tolerance (px) of the consensus on each edge's line centres (:func:`_consensus`)
CONSENSUS_PX = 0.2
#: the found quadrilateral's aspect may differ from the cell's by this factor (square
#: pixels: a cell's two scales agree within ~1 % even under a strong keystone; a funnel's
#: tube next to a wall made a quadrilateral 9 % off)
BOX_ASPECT_TOLERANCE = 1.04
#: coarse quadrilaterals whose lines are seen as thin lines on less than this share of the
#: best seen one's profiles are passed over (:func:`_best_seen`)
SEEN_SHARE = 0.5
#: ... and a box whose lines are seen on less than this share of their length is none
MIN_SEEN_SHARE = 0.1
#: combinations whose weakest line is within this share of the best one's are told apart
#: by their area (the cell's inner edges enclose the funnel's tube, the stream)
SCORE_TIE = 0.7


def _fail(source, what):
    detect._fail(source, what)


def find_box(image, *, cell_size_cm=(45.0, 22.0), source=None, response="auto",
             size_order="longer", line_width_px=None):
    """The transparent box's four inner corners (the thin lines' centre lines) and the
    calibration px -> cm.

    Parameters
    ----------
    image : ndarray
        Grey or RGB.
    cell_size_cm, source, response, size_order
        As :func:`pilevision.calibrate.detect.find_cell`.
    line_width_px : float, optional
        The lines' width in the image (px); default searched (1.5 to 12 px).

    Returns
    -------
    Calibration
        ``method="auto"``.

    Raises
    ------
    CalibrationError
        When no four straight lines of the cell's aspect are found.
    """
    image = np.asarray(image)
    response = resolve(response, image)
    lin = to_linear(image, response)
    rows, cols = lin.shape
    logi = np.log(np.maximum(lin, 1e-3)).astype(np.float32)
    f = max(1, int(round(max(rows, cols) / 640)))
    small = cv2.resize(logi, (cols // f, rows // f), interpolation=cv2.INTER_AREA) \
        if f > 1 else logi
    widths = [line_width_px / f] if line_width_px else [1.0, 2.0, 4.0]
    found = []
    for w in widths:
        for sign in (1.0, -1.0):                  # dark lines, then bright ones
            got = _coarse_lines(small, max(w / 2.0, 0.8), sign, cell_size_cm)
            if got is not None:
                found.append(got + (w * f, sign))
    order = _best_seen(found, logi, f) if found else []
    if not order:
        _fail(source, "no four straight thin lines of the cell's aspect (a transparent "
                      "box's inner edges) and no dark frame around a lit cell")
    first = None
    for _, coarse, w_px, sign in order:     # the next one where one's lines do not fit
        try:
            return _refined(logi, coarse, f, w_px, sign, cell_size_cm, source, size_order,
                            response)
        except CalibrationError as exc:
            first = first or exc
    raise first


def _refined(logi, coarse, f, w_px, sign, cell_size_cm, source, size_order, response):
    """The calibration from the coarse lines (reduced px) refined at full resolution."""
    rows, cols = logi.shape
    w_px, depth = _measured_line(logi, coarse, f, w_px, sign)
    fits = detect._EdgeFits()
    floor = None
    for name in ("left", "right", "top", "bottom"):
        tt, ss, span = _line_points(logi, name, coarse, f, w_px, sign, depth=depth)
        if tt.size >= 20:
            tt, ss = _consensus(tt, ss)
        if name != "bottom" and (tt.size < 20 or np.ptp(tt) < 0.2 * span):
            # a wall along an edge of what stands behind it (the sides differ all along):
            # its profiles taken whatever their sides, the consensus keeps the straight part
            tt, ss, span = _line_points(logi, name, coarse, f, w_px, sign, strict=False,
                                        depth=depth)
            if tt.size >= 20:
                tt, ss = _consensus(tt, ss)
        if name == "bottom" and (tt.size < 20 or np.ptp(tt) <
                                 detect.INFER_BELOW_FLOOR_FRACTION * span):
            floor = (tt, ss)
            continue
        if tt.size < 20:
            _fail(source, f"the {name} inner edge's line is not visible")
        tt, ss = _consensus(tt, ss)
        detect._fit_edge(fits, name, tt, ss, None, span, 0.2 * span, cell_size_cm, source)
    inferred = None
    if floor is not None:
        inferred = detect._inferred_bottom(fits, floor, 0.0, (cols, rows), cell_size_cm,
                                           size_order)
    cal, sigma_px, rms, err = detect._cell_from_lines(fits, (cols, rows), cell_size_cm,
                                                      size_order, source, inferred)
    return dataclasses.replace(cal, uncertainty_cm=sigma_px / cal.px_per_cm,
                               residual_px=rms, H_cm2px=cal.H_cm2px, response=str(response),
                               corners_err_px=err,
                               corners_inferred=(False, False) + (inferred is not None,) * 2)


def _measured_line(logi, coarse, f, w_px, sign):
    """The lines' width (px) and depth (log intensity) as seen at full resolution:
    ``(width, depth)``, the medians of the 50 % widths on the wall and top lines'
    profiles (searched with ``w_px``), at least :data:`MIN_WIDTH_PX`, and of their
    lines' depths (:func:`_line_points`); ``w_px`` and None when too few are seen.
    The ridge's scale-normalised strength favours the widest width searched (8 px for
    lines of 3.5 px at 1280x720), and profiles that wide take in what stands beside the
    line (a shape behind the box, the pile on the floor), which moves the line's centre
    by tenths of a pixel."""
    got = [_line_points(logi, name, coarse, f, w_px, sign, widths=True)
           for name in ("left", "right", "top")]
    seen = np.concatenate([g[3] for g in got])
    depths = [g[4] for g in got if g[4] is not None]
    depth = float(np.median(depths)) if depths else None
    if seen.size < 30:
        return w_px, depth
    return max(float(np.median(seen)), MIN_WIDTH_PX), depth


def _best_seen(found, logi, f):
    """The coarse quadrilaterals ``(score, lines, w_px, sign)`` found at each line width
    and sign, in the order they are tried: the strongest first of those whose left, right
    and top lines are seen as thin lines at full resolution (the median of the three's
    shares of profiles with a line centre) on at least :data:`SEEN_SHARE` of the best seen
    one's share, then the others seen on :data:`MIN_SEEN_SHARE` (none: steps, no lines,
    as a frame nearly as bright as the cell). The ridge's strength alone does not tell:
    scale-normalised, a step (the pile's flank, the panel's border) grows with the width
    searched and beat the cell's thin lines at some image sizes (960x540, 640x360)."""
    shares = []
    for _, lines, w_px, sign in found:
        share = []
        for name in ("left", "right", "top"):
            tt, _, span = _line_points(logi, name, lines, f, w_px, sign)
            share.append(tt.size / max(span, 1.0))
        shares.append(float(np.median(share)))    # (one may run along a background edge)
    if max(shares) < MIN_SEEN_SHARE:
        return []
    top = max(shares)
    keep = [c for c, sh in zip(found, shares) if sh >= SEEN_SHARE * top]
    rest = [c for c, sh in zip(found, shares) if MIN_SEEN_SHARE <= sh < SEEN_SHARE * top]
    return sorted(keep, key=lambda c: -c[0]) + sorted(rest, key=lambda c: -c[0])


def _consensus(tt, ss):
    """The points of the line most of them agree on within :data:`CONSENSUS_PX` (RANSAC):
    sections where the pile or a shape behind moves the line's centre by a pixel are
    left out before the trimmed fit (which a fifth of such points would tilt)."""
    from .lines import _ransac_line

    res = _ransac_line(tt, ss, 0.2, CONSENSUS_PX, np.random.default_rng(0), n_iter=400)
    if res is None or res[2].sum() < max(20, 0.3 * tt.size):
        return tt, ss
    keep = res[2]
    return tt[keep], ss[keep]


def _ridge(small, sigma, sign, axis):
    """Line strength across ``axis`` (0: horizontal lines, across rows; 1: vertical):
    ``sign`` times the second derivative of the smoothed log image, positive part."""
    g = cv2.GaussianBlur(small, (0, 0), sigma)
    d2 = np.diff(g, 2, axis=axis)
    d2 = np.pad(d2, [(1, 1), (0, 0)] if axis == 0 else [(0, 0), (1, 1)])
    return np.clip(sign * d2, 0, None) * sigma ** 2


def _projections(R, axis, n_ang=33):
    """Straight ridges of one direction: for each angle, the ridge summed along the lines
    ``s = a + tan(angle) t`` (the ridge sheared by the angle, :func:`cv2.warpAffine`, and
    summed along t); returns candidate lines ``(strength, a, b)`` (image px of the reduced
    copy), the strongest first."""
    A = np.ascontiguousarray(R if axis == 0 else R.T, dtype=np.float32)   # rows: s
    n_s, t_len = A.shape
    # averaged over blocks of ALONG_BLOCK px along the lines first (a line tilted by the
    # largest angle moves across a block by 0.6 px): block j's centre at t = c0 + k j
    k = ALONG_BLOCK if t_len >= 16 * ALONG_BLOCK else 1
    if k > 1:
        A = cv2.resize(A[:, :t_len // k * k], (t_len // k, n_s), interpolation=cv2.INTER_AREA)
    n_t, c0 = A.shape[1], 0.5 * (k - 1)
    cands = []
    for ang in np.linspace(-MAX_TILT_DEG, MAX_TILT_DEG, n_ang):
        b = math.tan(math.radians(ang))
        shift = -b * k * (n_t - 1)
        lo = int(math.floor(min(0.0, shift)))
        n = int(math.ceil(n_s - 1 + max(0.0, shift))) - lo + 1
        # row i of the sheared copy: the line s = i + lo + b (t - c0) (bilinear: a pixel's
        # weight shared by the two offsets it lies between)
        M = np.array([[1.0, 0.0, 0.0], [b * k, 1.0, float(lo)]])
        sheared = cv2.warpAffine(A, M, (n_t, n),
                                 flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        prof = cv2.reduce(sheared, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).ravel() / n_t
        p = cv2.GaussianBlur(prof.reshape(1, -1).astype(np.float32), (0, 0), 0.7).ravel()
        peaks = np.flatnonzero((p[1:-1] > p[:-2]) & (p[1:-1] >= p[2:])) + 1
        if peaks.size > PEAKS_PER_ANGLE:      # (the weaker are left to noise)
            peaks = peaks[np.argpartition(-p[peaks], PEAKS_PER_ANGLE)[:PEAKS_PER_ANGLE]]
        cands.append(np.c_[p[peaks], peaks + lo - b * c0, np.full(peaks.size, b)])
    c = np.concatenate(cands)
    cands = c[np.lexsort((c[:, 2], c[:, 1], c[:, 0]))[::-1]].tolist()   # strongest first
    kept = []
    for c in cands:                          # one candidate per line (suppress near ones)
        if all(abs(c[1] + c[2] * t_len / 2 - (k[1] + k[2] * t_len / 2)) > 4 for k in kept):
            kept.append(c)
        if len(kept) >= 8:
            break
    return kept


def _pairs(lines, mid):
    """Every pair of candidate lines ``(strength, a, b)``, ordered by their offset at
    ``mid`` (the first the smaller): two ``(m, 3)`` arrays."""
    c = np.array(lines, float).reshape(-1, 3)
    i, j = np.triu_indices(len(c), 1)
    first = (c[i, 1] + c[i, 2] * mid) <= (c[j, 1] + c[j, 2] * mid)
    return np.where(first[:, None], c[i], c[j]), np.where(first[:, None], c[j], c[i])


def _coarse_lines(small, sigma, sign, cell_size_cm):
    """The four lines of the cell (strongest combination of the cell's aspect):
    ``(score, {edge: (a, b)})`` in reduced px, or None."""
    hor = _projections(_ridge(small, sigma, sign, 0), 0)
    ver = _projections(_ridge(small, sigma, sign, 1), 1)
    if len(hor) < 2 or len(ver) < 2:
        return None
    lo, hi = sorted(float(v) for v in cell_size_cm)
    rows, cols = small.shape
    top, bot = _pairs(hor, cols / 2)
    left, right = _pairs(ver, rows / 2)
    # every combination: horizontal pairs outer, vertical pairs inner
    nh, nv = len(top), len(left)
    top, bot = np.repeat(top, nv, axis=0), np.repeat(bot, nv, axis=0)
    left, right = np.tile(left, (nh, 1)), np.tile(right, (nh, 1))

    def corner(v, h):                      # u = a + b v meets v = c + d u
        u = (v[:, 1] + v[:, 2] * h[:, 1]) / (1 - v[:, 2] * h[:, 2])
        return np.c_[u, h[:, 1] + h[:, 2] * u]

    tl, tr, br, bl = corner(left, top), corner(right, top), corner(right, bot), \
        corner(left, bot)

    def dist(p, q):
        return np.hypot(*(p - q).T)

    wide = 0.5 * (dist(tr, tl) + dist(br, bl))
    tall = 0.5 * (dist(bl, tl) + dist(br, tr))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.maximum(wide, tall) / np.minimum(wide, tall) / (hi / lo)
    ok = (np.minimum(wide, tall) >= 0.15 * min(rows, cols)) \
        & (1 / BOX_ASPECT_TOLERANCE < ratio) & (ratio < BOX_ASPECT_TOLERANCE)
    if not ok.any():
        return None
    # the weakest of the four counts: every edge must be a line
    score = np.min(np.c_[top[:, 0], bot[:, 0], left[:, 0], right[:, 0]], axis=1)
    top_score = score[ok].max()
    if not top_score > 0:
        return None
    pick = ok & (score >= SCORE_TIE * top_score)
    k = int(np.argmax(np.where(pick, wide * tall, -np.inf)))
    lines = {"left": (left[k, 1], left[k, 2]), "right": (right[k, 1], right[k, 2]),
             "top": (top[k, 1], top[k, 2]), "bottom": (bot[k, 1], bot[k, 2])}
    return float(score[k]), {e: (float(a), float(b)) for e, (a, b) in lines.items()}


def _line_points(logi, name, coarse_small, f, w_px, sign, strict=True, widths=False,
                 depth=None):
    """The edge's line centre at full resolution on profiles across it: ``(t, s, span)``
    (t along the edge, s across; image px; span its length between the coarse corners),
    and (``widths``) the line's width on each of those profiles (px) and its depth (None
    where too few profiles show it with even sides; ``depth`` is taken then, the box's
    other lines' depth: the same plates' edges)."""
    rows, cols = logi.shape

    def to_full(p):
        return (p + 0.5) * f - 0.5

    vert = name in ("left", "right")
    a, b = coarse_small[name]
    if vert:
        t_lo = _intersect(coarse_small[name], coarse_small["top"])[1]
        t_hi = _intersect(coarse_small[name], coarse_small["bottom"])[1]
    else:
        t_lo = _intersect(coarse_small["left"], coarse_small[name])[0]
        t_hi = _intersect(coarse_small["right"], coarse_small[name])[0]
    t_lo, t_hi = to_full(t_lo), to_full(t_hi)
    span = t_hi - t_lo
    margin = 0.02 * span + 2 * w_px + 3
    t = np.arange(math.ceil(t_lo + margin), math.floor(t_hi - margin) + 1)
    s_c = to_full(a + b * ((t + 0.5) / f - 0.5))
    half = int(math.ceil(1.5 * w_px + 2 * f + 4))
    lim_t, lim_s = (rows, cols) if vert else (cols, rows)
    ok = (t >= 0) & (t < lim_t) & (s_c - half >= 0) & (s_c + half < lim_s - 1)
    t, s_c = t[ok], s_c[ok]
    base = np.round(s_c).astype(int)
    idx = base[:, None] + np.arange(-half, half + 1)[None, :]
    prof = logi[t[:, None], idx] if vert else logi[idx, t[:, None]]
    pos, width, depths, step = _line_centre(prof, w_px, sign, strict)
    seen = np.isfinite(pos) & (np.abs(step) < SIDE_STEP_FLOOR)
    own = float(np.median(depths[seen])) if seen.sum() >= 20 else None
    depth = own if own is not None else depth
    if depth is not None:
        # the line's depth (its contrast against what it covers: one for the whole line)
        # where its two sides agree: each edge then found at half of it below its own
        # side, which a step at the line's centre (the pile under half of the line, a
        # wall along a shape's edge behind) moves neither
        pos, width, _, step = _line_centre(prof, w_px, sign, strict, depth=depth)
        # where enough of the line is seen with even sides, those profiles alone: beside
        # the pile (grains against the wall) and a shape behind, a step the depth leaves
        # out still moves a textured side's edge by tenths of a pixel
        even = np.isfinite(pos) & (np.abs(step) < SIDE_STEP_FLOOR)
        if even.sum() >= MIN_EVEN and np.ptp(t[even]) >= EVEN_EXTENT * span:
            pos = np.where(even, pos, np.nan)
    good = np.isfinite(pos)
    if widths:
        return t[good].astype(float), (base - half + pos)[good], span, width[good], own
    return t[good].astype(float), (base - half + pos)[good], span


def _sides(p, w_px):
    """The levels on the two sides of the dip of each profile ``p``, just outside its
    expected edges, with the samples they are taken from and the dip's core:
    ``(yl, yr, side_l, side_r, core_j)``."""
    n = p.shape[1]
    k = max(2, n // 6)
    x = np.arange(n)
    rows = np.arange(p.shape[0])
    core_j = np.argmin(np.where((x >= k) & (x < n - k), p, np.inf), axis=1)
    gap = int(math.ceil(0.5 * w_px + SIDE_GAP_PX))
    side = np.arange(k)
    il_s = np.clip(core_j[:, None] - gap - side[None, ::-1], 0, n - 1)
    ir_s = np.clip(core_j[:, None] + gap + side[None, :], 0, n - 1)
    side_l, side_r = p[rows[:, None], il_s], p[rows[:, None], ir_s]
    yl = np.median(side_l, axis=1)
    yr = np.median(side_r, axis=1)
    return yl, yr, side_l, side_r, core_j


def _line_centre(prof, w_px, sign, strict=True, depth=None):
    """Centre (index units) of the line in each profile: the midpoint of its two edges,
    each the 50 % crossing between the line's core and the level on its own side (a step
    between the two sides, such as a reflection ending at the edge, then moves neither);
    NaN where the line is weak, too wide or not alone, and (``strict``) where its two
    sides differ (:data:`SIDE_STEP_MAX`) or one side is grainy.

    Each side's level is taken just outside the line (from :data:`SIDE_GAP_PX` beyond its
    expected edge), not at the profile's end: what stands behind the box is not flat (the
    light's falloff, the lens's vignetting, an out-of-focus shape's edge a few pixels
    from the line), and a level taken further out put the 50 % crossing of a side off by
    tenths of a pixel. With ``depth`` (the line's depth below its sides, log intensity)
    each edge is the crossing half of it below its own side, which a step at the line's
    centre moves neither; else half way between that side and the line's core.

    Returns ``(centre, width, depth, step)`` per profile: the centre (NaN where none),
    the 50 % width, the core's depth below the lower side and the right side's level
    less the left's (``sign`` times log intensity)."""
    p = sign * prof                       # the line a dip of p whichever its sign
    n = p.shape[1]
    x = np.arange(n)
    rows = np.arange(p.shape[0])
    yl, yr, side_l, side_r, core_j = _sides(p, w_px)
    core = p[rows, core_j]
    if depth is None:
        lvl_l, lvl_r = 0.5 * (yl + core), 0.5 * (yr + core)
    else:
        lvl_l, lvl_r = yl - 0.5 * depth, yr - 0.5 * depth
    left = (x[None, :] < core_j[:, None]) & (p >= lvl_l[:, None])
    il = np.where(left.any(axis=1), n - 1 - np.argmax(left[:, ::-1], axis=1), -1)
    right = (x[None, :] > core_j[:, None]) & (p >= lvl_r[:, None])
    ir = np.where(right.any(axis=1), np.argmax(right, axis=1), -1)
    okc = (il >= 0) & (ir >= 0)
    il_c, ir_c = np.clip(il, 0, n - 2), np.clip(ir, 1, n - 1)
    p0, p1 = p[rows, il_c], p[rows, il_c + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        fl = np.clip((p0 - lvl_l) / (p0 - p1), 0, 1)
        q0, q1 = p[rows, ir_c - 1], p[rows, ir_c]
        fr = np.clip((lvl_r - q0) / (q1 - q0), 0, 1)
    pos_l = il_c + fl
    pos_r = ir_c - 1 + fr
    depth = np.minimum(yl, yr) - core
    noise_l = 1.4826 * np.median(np.abs(np.diff(side_l, axis=1)), axis=1) + 1e-3
    noise_r = 1.4826 * np.median(np.abs(np.diff(side_r, axis=1)), axis=1) + 1e-3
    noise = np.maximum(noise_l, noise_r)
    width = pos_r - pos_l
    ok = okc & (depth > 6 * noise) & (width <= 2.5 * w_px + 4) & (width > 0.3)
    if strict:
        ok &= (np.abs(yr - yl) < SIDE_STEP_MAX * depth + SIDE_STEP_FLOOR) \
            & (noise < 2.5 * np.minimum(noise_l, noise_r) + SIDE_STEP_FLOOR)  # (grains)
    return np.where(ok, 0.5 * (pos_l + pos_r), np.nan), width, depth, yr - yl
