"""Finding the backlit cell in an image: :func:`find_cell`.

The steps: threshold a reduced copy of the image and take the largest bright region (the
lit interior, :func:`_bright_region`); find each of the four inner edges coarsely with a
RANSAC line restricted to near-horizontal/vertical directions (the pile, funnel and stray
grains give outliers, :func:`_coarse_edges`); refine each edge at full resolution
(:func:`_edge_points`: the 50 % crossing, in linear light, between the dark frame and the
bright interior on profiles across the edge; :func:`_fit_edge`: a trimmed least-squares
line through those points); straighten edges that bow, which is the lens's radial
distortion (:func:`_correct_lens`, the plumb-line method); and take the corners as
intersections of adjacent lines, with their uncertainty from the lines' fits
(:func:`_cell_from_lines`). Corners hidden behind the pile (the bottom-left one usually
is) are found by extrapolating the visible parts of the edges.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .._stats import true_runs
from ..errors import CalibrationError
from ..io.images import to_linear
from ..io.response import resolve
from .calibration import (
    BOW_CORRECT_PX,
    BOW_SIGNIFICANCE,
    Calibration,
    _ordered_size,
    _undistort,
)
from .lines import _intersect, _lifted_floor_line, _line_var, _ransac_line, _trimmed_line

__all__ = ["find_cell"]

#: floor-edge points are taken this far (cm) from where the pile covers the floor (the
#: first margin that leaves enough floor; on renders of BCRE tails the hidden corner's
#: error falls from 0.43 px with none to 0.16 px at 2.5 cm and 0.10 px at 5 cm)
TAIL_MARGINS_CM = (5.0, 2.5)
#: share of the tail-lift correction of the floor line (the corner's move) counted as its
#: uncertainty, besides the decay length's: on renders with l_e = 1.5-3.7 cm the corrected
#: corner is left 0.1-0.9 px off after moves of 3-14 px
LIFT_MODEL_ERROR = 0.06
#: the least of the floor edge (a fraction of its length) a floor line is fitted to
MIN_FLOOR_FRACTION = 0.1
#: a floor edge seen over less than this share of its length is not fitted as a line of
#: its own: the bottom corners are inferred from the walls, the top edge and the cell's
#: size, with those floor points (:mod:`pilevision.calibrate.hidden`); a short floor line
#: extrapolated to a hidden corner put it 2.6 px off at 1280x720 (a pile over 80 % of
#: the floor)
INFER_BELOW_FLOOR_FRACTION = 0.2
#: the least 1-sigma of a corner's coordinate in ``corners_err_px`` (px): the edges'
#: location errors common along an edge (on renders the seen corners are 0.01-0.05 px off
#: with statistical errors of 0.005)
CORNER_ERR_FLOOR_PX = 0.03
#: the found quadrilateral's aspect (in cm, from its px/cm along and across) may differ
#: from the cell's by this factor at most
ASPECT_TOLERANCE = 1.07


def _fail(source, what):
    name = source or "the image"
    raise CalibrationError(f"no backlit cell found in {name}: {what}; pick the corners by "
                           "hand: pilevision calibrate IMAGE --pick --out pick.html")



def find_cell(image, *, cell_size_cm=(45.0, 22.0), source=None, response="auto",
              size_order="longer") -> Calibration:
    """Find the backlit cell's four inner corners and calibrate px -> cm.

    Without a lit cell inside a darker frame, the cell is looked for as a transparent box
    whose inner edges are thin lines (:func:`pilevision.calibrate.thin.find_box`).

    Parameters
    ----------
    image : ndarray
        Grey or RGB, uint8/uint16/float, as read by :func:`pilevision.io.images.read_image`.
    cell_size_cm : (float, float)
        Inner size of the cell; see ``size_order``.
    source : str, optional
        File name, for messages and the calibration's record.
    response : {"auto", "linear", "srgb", "bt709"} or float
        Camera tone curve, undone before edges are located (an sRGB curve moves a blurred
        edge by about 0.8 blur-sigma); "auto": sRGB for 8-bit images, linear for deeper
        ones. The calibration records the curve used.
    size_order : {"longer", "given"}
        "longer": the longer of ``cell_size_cm`` is the longer side of the found
        quadrilateral; "given": ``cell_size_cm`` is (width, height).

    Returns
    -------
    Calibration
        ``method="auto"``, with ``uncertainty_cm`` and ``residual_px``.

    Raises
    ------
    CalibrationError
        When no bright interior surrounded by a darker frame can be found, or its edges do
        not form a plausible cell. The message names ``source`` and the reason.
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[0] < 32 or image.shape[1] < 32:
        raise ValueError(f"image must be a (rows, cols[, 3]) array of at least 32x32 px, "
                         f"got shape {image.shape}")
    response = resolve(response, image)
    lin = to_linear(image, response)
    rows, cols = lin.shape
    f = max(1, int(round(max(rows, cols) / 640)))
    try:
        coarse = _coarse_edges(_bright_region(lin, f, source), source)
        return _framed_cell(lin, coarse, f, cell_size_cm, source, response, size_order)
    except CalibrationError as exc:
        # no lit cell in a dark frame (or what looked like one is not a cell: a box's lit
        # panel behind it): a transparent box, its inner edges thin lines?
        from .thin import find_box
        try:
            return find_box(image, cell_size_cm=cell_size_cm, source=source,
                            response=response, size_order=size_order)
        except CalibrationError:
            raise exc from None


def _framed_cell(lin, coarse, f, cell_size_cm, source, response, size_order):
    """The lit cell inside its dark frame from its coarse edges (:func:`find_cell`)."""
    rows, cols = lin.shape
    fits = _EdgeFits()
    edge_pts: dict = {}          # edge -> (t, s, span, min_extent), image px
    cover = None                 # t range where the pile covers the floor edge
    floor_seen = None            # the floor's points when the bottom corners are inferred
    for name in coarse:
        try:
            tt, ss, span, min_extent, cover_e = _edge_points(lin, name, coarse, f,
                                                             cell_size_cm, source)
        except CalibrationError:
            if name != "bottom":
                raise
            floor_seen = (np.zeros(0), np.zeros(0))
            continue
        if name == "bottom":
            if tt.size < 20 or tt.max() - tt.min() < INFER_BELOW_FLOOR_FRACTION * span:
                floor_seen = (tt, ss)         # too little floor for a line of its own
                continue
            cover = cover_e
        edge_pts[name] = (tt, ss, span, min_extent)
        _fit_edge(fits, name, tt, ss, cover, span, min_extent, cell_size_cm, source)
    fits, k1, bow_found, bow_after = _correct_lens(fits, edge_pts, cover, (cols, rows),
                                                   cell_size_cm, source)
    inferred = None
    if floor_seen is not None:
        inferred = _inferred_bottom(fits, floor_seen, k1, (cols, rows), cell_size_cm,
                                    size_order)
    cal, sigma_px, rms_all, err_px = _cell_from_lines(fits, (cols, rows), cell_size_cm,
                                                      size_order, source, inferred)
    return dataclasses.replace(cal, uncertainty_cm=sigma_px / cal.px_per_cm,
                               residual_px=rms_all, bow_px=bow_found, k1=k1,
                               bow_after_px=bow_after, H_cm2px=cal.H_cm2px,
                               response=str(response), corners_err_px=err_px,
                               corners_inferred=(False, False) + (inferred is not None,) * 2)


def _inferred_bottom(fits, floor_seen, k1, image_size, cell_size_cm, size_order):
    """The bottom corners from the walls, the top edge, the cell's size and what floor is
    seen (:func:`pilevision.calibrate.hidden.infer_bottom_corners`): ``(corners, cov)``."""
    from .hidden import infer_bottom_corners

    lines = fits.lines
    tl = np.array(_intersect(lines["left"], lines["top"]))
    tr = np.array(_intersect(lines["right"], lines["top"]))
    top_px = float(np.hypot(*(tr - tl)))
    lo, hi = sorted(float(v) for v in cell_size_cm)
    if size_order == "given":
        w_cm, h_cm = (float(v) for v in cell_size_cm)
    else:
        # the walls seen above the pile longer than a wide cell's would be: a tall cell
        seen = max(fits.extent.get("left", 0.0), fits.extent.get("right", 0.0))
        w_cm, h_cm = (hi, lo) if seen < 1.05 * top_px * lo / hi else (lo, hi)
    ft, fs = floor_seen
    rms, rho = math.nan, 0.0
    if ft.size >= 20:
        if k1:
            ft, fs = _undistorted_edge(k1, image_size, ft, fs, False)
        a, b, keep, rms = _trimmed_line(ft, fs)
        ft, fs = ft[keep], fs[keep]
        r = fs - (a + b * ft)
        if r.size > 3:
            rho = float(np.corrcoef(r[1:], r[:-1])[0, 1])
            rho = rho if math.isfinite(rho) else 0.0
    corners, cov, _ = infer_bottom_corners(lines, fits.covs, (w_cm, h_cm), image_size,
                                           floor=(ft, fs), floor_rms=rms, floor_rho=rho)
    return corners, cov, (w_cm, h_cm)


@dataclass
class _EdgeFits:
    """The four edges' lines ``s = a + b t`` and what the corners and the lens need."""

    lines: dict = field(default_factory=dict)    # edge -> (a, b)
    stats: dict = field(default_factory=dict)    # edge -> (var_at(t0), rms px)
    bows: dict = field(default_factory=dict)     # edge -> (sagitta, stderr) px
    kept: dict = field(default_factory=dict)     # edge -> the line's points (mask)
    covs: dict = field(default_factory=dict)     # edge -> (a, b) covariance (plain lines)
    extent: dict = field(default_factory=dict)   # edge -> the line's points' extent (px)

    def copy(self) -> _EdgeFits:
        return _EdgeFits(dict(self.lines), dict(self.stats), dict(self.bows),
                         dict(self.kept), dict(self.covs), dict(self.extent))


def _bright_region(lin, f, source) -> np.ndarray:
    """The lit interior: the largest bright region of the linear image reduced ``f`` times
    (a boolean mask of the reduced image); :class:`CalibrationError` unless it is a bright
    region inside a darker frame."""
    rows, cols = lin.shape
    small = cv2.resize(lin, (cols // f, rows // f), interpolation=cv2.INTER_AREA) \
        if f > 1 else lin
    hi = float(np.percentile(small, 99.5))
    lo = float(np.percentile(small, 2))
    if hi < 0.02:
        _fail(source, f"the image is black (99.5th percentile {hi:.3f} of full scale)")
    if hi - lo < 0.05 * hi or hi - lo < 0.01:
        _fail(source, "the image is uniform: no bright interior against a darker frame")
    u8 = np.clip(small * (255.0 / hi), 0, 255).astype(np.uint8)
    thr, bright = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    # bridge the falling stream, which splits off the lit corner beside the funnel
    kw = max(3, int(round(min(rows, cols) / f / 60)) | 1)
    bright = cv2.morphologyEx(bright, cv2.MORPH_CLOSE, np.ones((1, kw), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=4)
    if n < 2:
        _fail(source, "no bright region")
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x0, y0, bw, bh, area = stats[k]
    frac = area / small.size
    if frac < 0.08:
        _fail(source, f"the brightest region covers {100 * frac:.0f} % of the image")
    sh, sw = small.shape
    if x0 == 0 or y0 == 0 or x0 + bw >= sw or y0 + bh >= sh:
        _fail(source, f"the bright region covers {100 * frac:.0f} % of the image and reaches "
                      "its border: no dark frame around the cell (give the corners with "
                      "--corners)")
    M = lab == k
    inside = float(np.median(small[M]))
    ring = cv2.dilate(M.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    ring &= ~M & (bright == 0)
    outside = float(np.median(small[ring])) if ring.any() else 0.0
    if not inside > 1.5 * outside:
        _fail(source, f"the bright region is only {inside / max(outside, 1e-6):.1f} times "
                      "brighter than its surroundings")
    return M


def _coarse_edges(M, source) -> dict:
    """Each inner edge's RANSAC line ``s = a + b t`` (edge -> (a, b), in the reduced image's
    pixel indices; left and right: t is the row, s the column) from the bright region's
    outermost pixels, ordered left, right, top, bottom."""
    sh, sw = M.shape
    rng = np.random.default_rng(0)
    rr = np.flatnonzero(M.any(axis=1))
    cc = np.flatnonzero(M.any(axis=0))
    first_c = np.argmax(M[rr], axis=1)
    last_c = sw - 1 - np.argmax(M[rr, ::-1], axis=1)
    first_r = np.argmax(M[:, cc], axis=0)
    last_r = sh - 1 - np.argmax(M[::-1, cc], axis=0)
    sides = {"left": (rr, first_c - 0.5), "right": (rr, last_c + 0.5),
             "top": (cc, first_r - 0.5), "bottom": (cc, last_r + 0.5)}
    coarse = {}
    for name, (t, s) in sides.items():
        res = _ransac_line(t.astype(float), s.astype(float), 0.2, 1.5, rng)
        if res is None or res[2].sum() < 10:
            _fail(source, f"the {name} inner edge of the cell is not visible")
        coarse[name] = res[:2]
    return coarse


def _edge_points(lin, name, coarse, f, cell_size_cm, source):
    """The edge ``name``'s points at full resolution: the 50 % crossings on profiles across
    it around its coarse line, away from where something covers it.

    Returns ``(t, s, span, min_extent, cover)``: the points (image px), the edge's length
    between the coarse corners, the least extent along t its line must have, and for the
    floor edge the t range the pile covers (None if none, and for the other edges).
    """
    rows, cols = lin.shape
    half = 2 * f + 6
    a, b = coarse[name]
    vert = name in ("left", "right")

    def to_full(p):
        return (p + 0.5) * f - 0.5

    # extent of the side along t from the other coarse lines
    if vert:
        t_lo = _intersect(coarse[name], coarse["top"], vert)[1]
        t_hi = _intersect(coarse[name], coarse["bottom"], vert)[1]
    else:
        t_lo = _intersect(coarse["left"], coarse[name], True)[0]
        t_hi = _intersect(coarse["right"], coarse[name], True)[0]
    t_lo, t_hi = to_full(t_lo), to_full(t_hi)
    span = t_hi - t_lo
    t_full = np.arange(math.ceil(t_lo + 0.03 * span), math.floor(t_hi - 0.03 * span) + 1)
    s_c = to_full(a + b * ((t_full + 0.5) / f - 0.5))
    lim_t, lim_s = (rows, cols) if vert else (cols, rows)
    ok = (t_full >= 0) & (t_full < lim_t) & (s_c - half >= 0) & (s_c + half < lim_s - 1)
    t_full, s_c = t_full[ok], s_c[ok]
    base = np.round(s_c).astype(int)
    offs = np.arange(-half, half + 1)
    idx = base[:, None] + offs[None, :]
    prof = lin[t_full[:, None], idx] if vert else lin[idx, t_full[:, None]]
    inward = name in ("left", "top")
    if not inward:
        prof = prof[:, ::-1]
    pos, _ = _crossings(prof)
    s_edge = (base - half + pos) if inward else (base + half - pos)
    # the crossing is between samples i and i+1 of dark->bright, both pixel centres
    good = np.isfinite(s_edge)
    min_extent = 0.2 * span
    cover = None
    # keep away from where something covers the edge (the pile against the wall, the
    # funnel): the edge is not clean next to it
    m = 4 * f + 4
    bad = (~good).astype(np.uint8)
    if bad.any():
        clean = np.convolve(bad, np.ones(2 * m + 1, np.uint8), mode="same") == 0
        if name == "bottom":
            clean, min_extent, run = _floor_clear_of_tail(good, bad, span, cell_size_cm,
                                                          source)
            if run is not None:
                cover = (float(t_full[run[0]]), float(t_full[run[1]]))
        good &= clean
    if good.sum() < 20:
        _fail(source, f"the {name} inner edge of the cell shows no clean dark-to-bright "
                      "step")
    return t_full[good].astype(float), s_edge[good], span, min_extent, cover


def _floor_clear_of_tail(good, bad, span, cell_size_cm, source):
    """The floor edge's points clear of the pile's tail: ``(clean, min_extent, run)``, the
    mask of the points to keep, the least extent of the floor line, and the first and last
    index of the points the pile covers (None if no run).

    Beyond the pile's visible foot its tail thins out over centimetres; a layer a fraction
    of a pixel thick still lifts the edge and tilts the floor line, so keep
    TAIL_MARGINS_CM away: the first margin that leaves a fifth of the floor, else the
    first that leaves MIN_FLOOR_FRACTION of it (a shorter baseline, whose larger error the
    uncertainty shows, rather than the tail's points); else the floor is too covered to be
    found.
    """
    min_extent = 0.2 * span
    fars = []
    for cm in TAIL_MARGINS_CM:
        mt = int(round(cm * span / max(cell_size_cm)))
        fars.append(good & (np.convolve(bad, np.ones(2 * mt + 1, np.uint8),
                                        mode="same") == 0))
    pick = next((c for c in fars if c.sum() >= max(20, 0.2 * span)), None)
    if pick is None:
        pick = next((c for c in fars
                     if c.sum() >= max(20, MIN_FLOOR_FRACTION * span)), None)
        min_extent = MIN_FLOOR_FRACTION * span
    if pick is None:        # what is left: the bottom corners are inferred
        pick = next((c for c in fars if c.sum() >= 20), fars[-1])
    run = _longest_run(bad, bridge=int(round(2.0 * span / max(cell_size_cm))))
    return pick, min_extent, run


def _fit_edge(fits, name, tt, ss, cover, span, min_extent, cell_size_cm, source) -> None:
    """The edge's line ``s = a + b t`` through its points ``(tt, ss)`` (for the floor under a
    thin tail, with its lift: ``cover`` is the t range the pile covers) into ``fits``."""
    a2, b2, keep, rms = _trimmed_line(tt, ss)
    var_at = _line_var(tt[keep], rms)
    if name == "bottom" and cover is not None:
        lifted = _lifted_floor_line(tt, ss, cover,
                                    np.geomspace(0.2, 8.0, 33) * span / max(cell_size_cm))
        if lifted is not None:
            a_p, b_p = a2, b2
            a2, b2, keep, rms, var_lift = lifted

            def var_at(t0, a_p=a_p, b_p=b_p, a2=a2, b2=b2, var_lift=var_lift):
                # the lift's shape is a model: a share of the correction it makes is
                # uncertain (on renders the corner's remaining error is up to ~5 % of its
                # move)
                move = (a_p + b_p * t0) - (a2 + b2 * t0)
                return var_lift(t0) + (LIFT_MODEL_ERROR * move) ** 2
    if keep.sum() < 20 or (tt[keep].max() - tt[keep].min()) < min_extent:
        _fail(source, f"too little of the {name} inner edge is visible")
    if not (name == "bottom" and cover is not None):
        # (a floor edge lifted by a thin tail is not straight either: left out)
        fits.bows[name] = _bow(tt[keep], ss[keep])
    fits.lines[name] = (a2, b2)
    fits.stats[name] = (var_at, rms)
    fits.kept[name] = keep
    X = np.column_stack([np.ones(int(keep.sum())), tt[keep]])
    fits.covs[name] = rms ** 2 * np.linalg.pinv(X.T @ X)
    fits.extent[name] = float(np.ptp(tt[keep]))


def _correct_lens(fits, edge_pts, cover, image_size, cell_size_cm, source):
    """Straight edges that bow are the lens's radial distortion: ``k1`` estimated from them
    and the lines refitted on the undistorted points, kept when that halves the bow.

    Returns ``(fits, k1, bow_found, bow_after)`` (``k1`` 0 and ``bow_after`` NaN when
    nothing was corrected; ``fits`` then the lines as given).
    """
    k1, bow_found, bow_after = 0.0, _max_bow(fits.bows), math.nan
    if not bow_found > BOW_CORRECT_PX:
        return fits, k1, bow_found, bow_after
    bowed = tuple(fits.bows)
    k1 = _estimate_k1(edge_pts, fits.kept, bowed, image_size)
    if not k1:
        return fits, k1, bow_found, bow_after
    first = fits.copy()
    args = (fits, first.lines.get("bottom"), edge_pts, cover, image_size, cell_size_cm,
            source)
    _straighten(k1, *args)
    # the first estimate saw only the points a straight line through the bowed edge kept
    # (its 3-sigma trimming drops the bow's ends: k1 2-3 % low at a bow of 3 px); once
    # straightened, the trimming keeps them: estimated again
    k1_again = _estimate_k1(edge_pts, fits.kept, bowed, image_size)
    if k1_again:
        k1 = k1_again
        _straighten(k1, *args)
    bow_after = _max_bow(fits.bows)
    if not bow_after < 0.5 * bow_found:    # not the lens: keep the straight lines
        return first, 0.0, bow_found, math.nan
    return fits, k1, bow_found, bow_after


def _straighten(k1, fits, bottom_line, edge_pts, cover, image_size, cell_size_cm,
                source) -> None:
    """Every edge's line refitted (into ``fits``) on its points undistorted with ``k1``;
    the floor's covered range (``cover``, on the floor line ``bottom_line`` fitted on the
    distorted points) moved with them."""
    for name, (tt, ss, span_e, min_ext) in edge_pts.items():
        vert = name in ("left", "right")
        t2, s2 = _undistorted_edge(k1, image_size, tt, ss, vert)
        cov2 = None
        if name == "bottom" and cover is not None:
            a_b, b_b = bottom_line
            ct = np.array(cover, dtype=float)
            cov2 = tuple(_undistorted_edge(k1, image_size, ct, a_b + b_b * ct,
                                           False)[0].tolist())
        _fit_edge(fits, name, t2, s2, cov2, span_e, min_ext, cell_size_cm, source)


def _cell_from_lines(fits, image_size, cell_size_cm, size_order, source, inferred=None):
    """The corners as intersections of adjacent edge lines (the bottom ones from
    ``inferred``, ``(corners, cov, (w_cm, h_cm))``, when the floor is hidden), checked
    for the cell's aspect.

    Returns ``(cal, sigma_px, rms_px, err_px)``: the calibration (``method="auto"``), the
    largest corner's 1-sigma uncertainty (the root sum of its two coordinates'), the RMS
    of the lines' residuals, and each corner's 1-sigma per coordinate ``(4, 2)``.
    """
    lines = fits.lines
    if inferred is None:
        tl = _intersect(lines["left"], lines["top"], True)
        tr = _intersect(lines["right"], lines["top"], True)
        br = _intersect(lines["right"], lines["bottom"], True)
        bl = _intersect(lines["left"], lines["bottom"], True)
        corners = np.array([tl, tr, br, bl])
    else:
        corners = inferred[0]
    try:
        if inferred is None:
            w_cm, h_cm = _ordered_size(corners, cell_size_cm, size_order)
        else:
            w_cm, h_cm = inferred[2]
        cal = Calibration(corners, w_cm, h_cm, image_size=image_size, method="auto",
                          source=None if source is None else str(source))
    except ValueError as exc:
        _fail(source, f"the edges do not form a cell ({exc})")
    aspect_img = cal.px_per_cm_x * cal.cell_w_cm / (cal.px_per_cm_h * cal.cell_h_cm)
    aspect_cell = cal.cell_w_cm / cal.cell_h_cm
    # square pixels: the cell's two scales agree within ~1 % even under strong keystone;
    # the frame's outer edge (a translucent or overexposed frame) is off by ~10 %
    if inferred is None and not 1 / ASPECT_TOLERANCE < aspect_img / aspect_cell \
            < ASPECT_TOLERANCE:
        _fail(source, f"the bright quadrilateral has aspect {aspect_img:.2f}, but the cell is "
                      f"{cal.cell_w_cm:g} x {cal.cell_h_cm:g} cm ({aspect_cell:.2f}): a pile "
                      "hiding the floor edge, a frame nearly as bright as the backlight, or "
                      "another cell size (pass cell_size_cm); "
                      "calibrate on a frame with a smaller pile, or give the corners")
    err = np.zeros((4, 2))
    pairs = {0: ("left", "top"), 1: ("right", "top"), 2: ("right", "bottom"),
             3: ("left", "bottom")}
    for i, (l1, l2) in pairs.items():
        if inferred is not None and i >= 2:
            continue
        # the wall's line fixes the corner's u, the top's or floor's its v
        err[i, 0] = math.sqrt(fits.stats[l1][0](corners[i][1]))
        err[i, 1] = math.sqrt(fits.stats[l2][0](corners[i][0]))
    if inferred is not None:
        cov = inferred[1]
        err[2:] = np.sqrt(np.maximum(np.diag(cov)[4:], 0.0)).reshape(2, 2)
    sig_c = np.hypot(err[:, 0], err[:, 1])
    # (the lines' statistical errors miss what is common along an edge: each coordinate
    # is given at least CORNER_ERR_FLOOR_PX; the largest corner's sigma is as fitted)
    err = np.hypot(err, CORNER_ERR_FLOOR_PX)
    rms_all = float(np.sqrt(np.mean([fits.stats[k][1] ** 2 for k in fits.stats])))
    return cal, float(sig_c.max()), rms_all, err


# ----------------------------------------------------------------------------- helpers

def _bow(t, s):
    """``(sagitta, stderr)`` in px of a parabola through an edge's points ``s(t)``: how far
    its middle lies from the chord between its ends (NaN for fewer than 30 points)."""
    if t.size < 30:
        return math.nan, math.nan
    half = 0.5 * float(t.max() - t.min())
    if not half > 0:
        return math.nan, math.nan
    z = (t - 0.5 * float(t.max() + t.min())) / half
    X = np.column_stack([np.ones_like(z), z, z * z])
    beta, *_ = np.linalg.lstsq(X, s, rcond=None)
    r = s - X @ beta
    var = float(r @ r) / max(t.size - 3, 1)
    cov = var * np.linalg.pinv(X.T @ X)
    # the chord joins z = -1 and z = 1; the middle departs from it by -c2
    return float(-beta[2]), float(math.sqrt(max(cov[2, 2], 0.0)))


def _max_bow(bows) -> float:
    """The largest significant bow (px) of ``bows`` (edge -> (sagitta, stderr)); 0 when
    none is significant, NaN when none was measured."""
    measured = [(b, e) for b, e in bows.values() if math.isfinite(b)]
    sig = [abs(b) for b, e in measured if abs(b) > BOW_SIGNIFICANCE * e]
    return max(sig, default=0.0 if measured else math.nan)


def _undistorted_edge(k1, image_size, t, s, vert):
    """An edge's points ``s(t)`` (image px; ``vert``: t is v, s is u) on the undistorted
    image, as ``(t, s)`` again."""
    u, v = (s, t) if vert else (t, s)
    uu, vv = _undistort(k1, image_size, u, v)
    return (vv, uu) if vert else (uu, vv)


def _estimate_k1(edge_pts, kept, names, image_size) -> float:
    """The radial distortion ``k1`` that makes the edges' points most nearly straight: the
    sum of their squared distances from a line per edge, minimised (the plumb-line
    method; the cell's inner edges are the plumb lines). 0 when that fails."""
    pts = {n: (edge_pts[n][0][kept[n]], edge_pts[n][1][kept[n]]) for n in names}

    def cost(k1):
        total = 0.0
        for n, (t, s) in pts.items():
            t2, s2 = _undistorted_edge(k1, image_size, t, s, n in ("left", "right"))
            A = np.column_stack([np.ones_like(t2), t2])
            beta, *_ = np.linalg.lstsq(A, s2, rcond=None)
            r = s2 - A @ beta
            total += float(r @ r)
        return total

    from scipy import optimize

    res = optimize.minimize_scalar(cost, bounds=(-0.2, 0.2), method="bounded",
                                   options={"xatol": 1e-7})
    if not (res.success and math.isfinite(res.x)) or abs(res.x) > 0.19:
        return 0.0
    return float(res.x)


def _longest_run(mask, bridge: int = 0) -> tuple[int, int] | None:
    """(first, last) index of the longest run of True in ``mask`` (None if none), runs
    separated by fewer than ``bridge`` False samples counting as one (under a pile the
    floor edge is sometimes found, between the frame and the pile)."""
    found = true_runs(mask)
    if not found:
        return None
    runs = [list(found[0])]
    for a, b in found[1:]:
        if a - runs[-1][1] < bridge:
            runs[-1][1] = b
        else:
            runs.append([a, b])
    a, b = max(runs, key=lambda r: r[1] - r[0])
    return int(a), int(b) - 1



def _crossings(profiles, k=3):
    """Sub-pixel 50 % crossing in each row of ``profiles`` (outside dark -> inside bright).

    Returns position (index units, NaN where there is no clean step) and the contrast.
    """
    dark = np.median(profiles[:, :k], axis=1)
    bright = np.median(profiles[:, -k:], axis=1)
    level = 0.5 * (dark + bright)
    above = profiles >= level[:, None]
    n = profiles.shape[1]
    centre = (n - 1) / 2
    # candidate crossings between i and i+1 where the profile goes from below to above
    up = ~above[:, :-1] & above[:, 1:]
    idx = np.arange(n - 1)
    dist = np.where(up, np.abs(idx - centre + 0.5), np.inf)
    j = np.argmin(dist, axis=1)
    found = np.isfinite(dist[np.arange(len(j)), j])
    rows = np.arange(len(j))
    p0 = profiles[rows, j]
    p1 = profiles[rows, np.minimum(j + 1, n - 1)]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(p1 != p0, (level - p0) / (p1 - p0), 0.5)
    pos = np.where(found & (bright > 1.8 * dark) & (bright > 0), j + np.clip(frac, 0, 1),
                   np.nan)
    return pos, bright - dark

