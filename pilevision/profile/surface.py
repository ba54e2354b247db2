"""The pile's surface profile h(x) in cell-plane centimetres, located to sub-pixel precision.

Pixel convention (the one place it is stated for this stage, as in
``docs/conventions.rst``): image arrays are ``(rows, cols[, 3])``; the centre of pixel
(row i, col j) is at ``(u=j, v=i)``, ``v`` grows downwards. Cell-plane ``x_cm`` runs from
the inner left wall to the right, ``h_cm`` up from the inner floor; pixels are mapped to cm
through the calibration's homography (points are mapped, the frame is never warped).

Method: :mod:`pilevision.profile.segment` gives a coarse surface per ~1 mm working column and the
columns the stream hides. For every full-resolution column of the cell, a short vertical
band of pixels around the coarse surface is taken, converted to linear light (the camera's
tone curve undone, ``response``), and the surface placed at the sub-pixel 50 % crossing
between the local backlight level (top of the band) and the local pile level (bottom of the
band), both smoothed along the surface over a few columns. Because the optics blur in
linear light symmetrically about the edge, this crossing is the true edge. Columns with no
clean step, a grain hanging just above the surface, or hidden by the stream are marked
invalid (``h_cm`` NaN), never guessed.

The peak (x_p, h_m) is the intersection of straight lines fitted to the two flanks within
a thirtieth of the cell's width of the apex (1.5 cm in a 45 cm cell), which is robust to
the stream landing on the peak (backlit, what lands on the apex above the flanks' lines,
loose grains, is left out: :func:`_peak_clear_of_landing`); the *away* flank is
the one towards the farther wall (running away from the pour point near the other: the
right flank when the peak is left of the cell's middle), its *foot* the first point where
the surface meets the floor within the noise. A peak right of the middle makes the left
flank the away one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from .._stats import line_fit, robust_sd, true_runs
from ..calibrate.calibration import Calibration
from ..errors import SegmentationError
from ..flags import codes, flag
from ..io.images import _LUMA, _lut
from ..io.response import decode, resolve
from ._kernels import (
    band_gather,
    band_prelude,
    band_surface,
    front_band_gather,
    peak_in_window,
    surface_finish,
    trimmed_line,
    working_grey8,
)
from .apex import apex_error
from .continuity import detached_stretches
from .exclude import fill_columns, ignore_mask
from .front import front_band
from .segment import (
    Segmentation,
    _check_lighting,
    _segment_working,
    working_crop,
    working_step,
)
from .texture import ROUGH_PX, edge_roughness_px, surface_average, surface_course

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["Profile", "extract_profile", "FLAG_TAIL_CUT", "FLAG_NO_PILE"]

#: front light: the bands are averaged over this much of the surface on either side
FRONT_ALONG_CM = 0.15

FLAG_NO_PILE = flag("no_pile")
#: points whose surface lies closer than this to the floor line are not valid heights
FLOOR_MARGIN_PX = 1.5
FLAG_TAIL_CUT = flag("tail_cut_right")
FLAG_TAIL_CUT_LEFT = flag("tail_cut_left")
FLAG_PEAK_HIDDEN = flag("peak_hidden")
FLAG_ONE_FLANK = flag("one_flank")
#: a column of the upper half of the pile whose contrast is below this share of the
#: typical there is a cloud of grains on the surface, not the surface: at 640x360 with 200
#: airborne grains such columns had 0.38-0.78 of it, the surface's own 0.83 and more
CLOUD_CONTRAST = 0.8
FLAG_PEAK_STREAM = flag("peak_stream_one_side")


@dataclass(frozen=True, eq=False)
class Profile:
    """Surface profile of a pile (see the module notes for the conventions).

    Attributes
    ----------
    x_cm, h_cm : ndarray (n,)
        Surface points, x increasing; ``h_cm`` NaN where not measured.
    quality : ndarray (n,)
        Edge contrast ``(backlight - pile) / backlight``; 0 where invalid.
    valid : ndarray of bool (n,)
    x_peak_cm, h_m_cm : float
        Peak position and height (NaN without a pile).
    away : int
        +1 when the flank running away from the pour point goes to increasing x, else -1.
    foot_x_cm : float
        Where the away flank meets the floor within the noise; NaN if it does not in the
        cell (then a "tail cut off" flag is set).
    noise_cm : float
        Estimated per-point noise of ``h_cm``.
    flags : tuple of str
    calibration : Calibration
    u_px, v_px : ndarray (n,)
        Image position of each point (v NaN where invalid).
    on_floor : ndarray of bool (n,) or None
        Valid points within ``FLOOR_MARGIN_PX`` of the floor line: there the surface cannot
        be told from the floor's own edge, so they say "no pile above the floor here" but
        carry no usable height; :meth:`flank` leaves them out.
    lighting : str
        "back" or "front": how the cell was lit (what ``lighting="auto"`` found).
    h_m_err_cm : float
        1-sigma of ``h_m_cm`` from the surface itself
        (:func:`pilevision.profile.apex.apex_error`: the flanks' lines at the apex, the
        rough layer's thickness, the apex's other readings); the calibration's share is
        :func:`pilevision.calibrate.funnel.height_errors`'. NaN when not measured.
    """

    x_cm: np.ndarray
    h_cm: np.ndarray
    quality: np.ndarray
    valid: np.ndarray
    x_peak_cm: float
    h_m_cm: float
    away: int
    foot_x_cm: float
    noise_cm: float
    flags: tuple
    calibration: Calibration
    u_px: np.ndarray | None = None
    v_px: np.ndarray | None = None
    on_floor: np.ndarray | None = None
    lighting: str = "back"
    h_m_err_cm: float = math.nan

    @property
    def x_p_cm(self) -> float:
        """Alias of :attr:`x_peak_cm`."""
        return self.x_peak_cm

    def flank(self, which: str = "away", *, floor: bool = False):
        """Valid points ``(x_cm, h_cm)`` of one flank, ordered from the peak outward.

        Points on the floor (``on_floor``) are left out unless ``floor=True``.
        """
        if which not in ("away", "toward"):
            raise ValueError(f"which must be 'away' or 'toward', got {which!r}")
        if not math.isfinite(self.x_peak_cm):
            return np.empty(0), np.empty(0)
        d = self.away if which == "away" else -self.away
        sel = self.valid & (d * (self.x_cm - self.x_peak_cm) > 0)
        if self.on_floor is not None and not floor:
            sel &= ~self.on_floor
        x, h = self.x_cm[sel], self.h_cm[sel]
        order = np.argsort(d * (x - self.x_peak_cm))
        return x[order], h[order]

    def to_frame(self) -> pd.DataFrame:
        """DataFrame with columns ``x_cm, h_cm, quality, valid, on_floor``."""
        import pandas as pd  # here: the per-frame stages do without it (30 MB a process)

        on_floor = (self.on_floor if self.on_floor is not None
                    else np.zeros(self.x_cm.shape, bool))
        return pd.DataFrame({"x_cm": self.x_cm, "h_cm": self.h_cm, "quality": self.quality,
                             "valid": self.valid, "on_floor": on_floor})


def _linearise_channels(raw, response):
    """Camera values -> float32 linear values, channel by channel."""
    if raw.dtype == np.uint8:
        return cv2.LUT(raw, _lut(response, 8)).astype(np.float32)
    if raw.dtype == np.uint16:
        return _lut(response, 16)[raw].astype(np.float32)
    return np.asarray(decode(raw, response), dtype=np.float32)


def _linearise(raw, response):
    """Camera values (``(..., 3)`` colour or grey) -> float32 linear grey."""
    colour = raw.ndim == 3 and raw.shape[-1] == 3
    if raw.dtype == np.uint8:
        lin = cv2.LUT(raw, _lut(response, 8))
    elif raw.dtype == np.uint16:
        lin = _lut(response, 16)[raw]
    else:
        lin = decode(raw, response)
    lin = np.asarray(lin, dtype=np.float32)
    if colour:
        lin = cv2.transform(lin, _LUMA[None, :]).reshape(raw.shape[:-1])
    return lin


def _working_image(crop, step, response):
    """Reduce a raw crop by ``step`` (camera values), then linear grey."""
    c = crop
    if (c.ndim == 2 and c.dtype == np.uint8 and step > 1 and c.shape[0] % step == 0
            and c.shape[1] % step == 0):   # (working_crop's are: the resize's own cells)
        return working_grey8(c, step, _lut(response, 8))
    if c.dtype not in (np.uint8, np.uint16):
        c = c.astype(np.float32)
    h, w = c.shape[0] // step, c.shape[1] // step
    # INTER_LINEAR at an integer factor averages the 2x2 pixels around each working
    # centre ((r + 0.5) * step - 0.5): cheap, and centred as the module notes say
    small = cv2.resize(c, (w, h), interpolation=cv2.INTER_LINEAR) if step > 1 else c
    if small.ndim == 3:
        if small.dtype == np.uint8 or small.dtype == np.uint16:
            small = cv2.transform(small, _LUMA[None, :]).reshape(h, w).astype(small.dtype)
        else:
            small = small @ _LUMA
    if small.dtype == np.uint8:
        return cv2.LUT(small, _lut(response, 8))
    return _linearise(small, response)


def _working_colour(crop, step, response, shape):
    """The working image's linear R, G, B ``(rows, cols, 3)``, float32: the crop reduced
    as :func:`_working_image` reduces it, each channel linearised."""
    rows, cols = shape
    c = crop if crop.dtype in (np.uint8, np.uint16) else crop.astype(np.float32)
    small = cv2.resize(c, (cols, rows), interpolation=cv2.INTER_LINEAR) if step > 1 else c
    if small.dtype == np.uint8:
        return cv2.LUT(small, _lut32(response))
    if small.dtype == np.uint16:
        return _lut(response, 16)[small].astype(np.float32)
    return np.asarray(decode(small, response), dtype=np.float32)


def _trimmed_line(x, y):
    """Line through ``(x, y)`` refitted once without points beyond 3 robust sigmas: the
    compiled :func:`pilevision.profile._kernels.trimmed_line` on contiguous float arrays
    (the cell's edge lines, :func:`pilevision.calibrate.lines._trimmed_line`, trim four
    times with another sigma floor through ``np.polyfit``: other floats, kept apart)."""
    return trimmed_line(np.ascontiguousarray(x, dtype=float),
                        np.ascontiguousarray(y, dtype=float))


#: the peak's flank lines are fitted within this share of the cell's width of the apex
#: (1.5 cm in a 45 cm cell)
PEAK_WINDOW_CELL = 1.5 / 45.0


def peak_window_cm(cal) -> float:
    """The peak window (cm): :data:`PEAK_WINDOW_CELL` of the cell's width."""
    return PEAK_WINDOW_CELL * float(cal.cell_w_cm)


def _peak(x, h, valid, gap_cm, window_cm=1.5):
    """Peak from the intersection of lines on both flanks; returns x_p, h_m, flags.

    Where the stream and the grains around it hide more than the window's share of one
    flank next to the apex, the window is widened (twice, then three times) before the
    peak falls back to the highest measured point.
    """
    xv, hv = x[valid], h[valid]
    if xv.size < 3:
        return math.nan, math.nan, ()
    for win in (window_cm, 2 * window_cm, 3 * window_cm):
        found = _peak_in_window(xv, hv, gap_cm, win)
        if not found[2]:
            return found
    across = _peak_across_gap(xv, hv, window_cm)
    return across if across is not None else found


def _widened(select, window_cm, times, n_min=6):
    """``select(w)`` (a mask) for ``w`` = 1, 2 ... ``times`` windows, the first with at least
    ``n_min`` points; None if none has."""
    for k in range(1, times + 1):
        sel = select(k * window_cm)
        if sel.sum() >= n_min:
            return sel
    return None


def _peak_across_gap(xv, hv, window_cm):
    """Peak hidden in a wide gap (a broad stream, a cloud of bouncing grains): the flanks'
    lines fitted next to the gap's two ends (``window_cm`` of points on each, widened up
    to three times for at least 6 points), intersected; the apex must lie in the gap.
    None when that fails. (A window centred on the highest measured point reaches too
    little of the far flank when the gap is wider than the window: h_m was the highest
    point, 6-16 mm low at 640x360 with 200 airborne grains.)"""
    o = np.argsort(xv, kind="stable")
    xs, hs = xv[o], hv[o]
    i0 = int(np.argmax(hs))
    dx = np.diff(xs)
    if dx.size == 0:
        return None
    step = float(np.median(dx))
    # the gap next to the highest point, on the side where the other flank lies
    gaps = [(float(dx[i0 - 1]), i0 - 1) if i0 > 0 else (0.0, -1),
            (float(dx[i0]), i0) if i0 < dx.size else (0.0, -1)]
    width, j = max(gaps)
    if j < 0 or width < 5 * step:
        return None
    lo, hi = float(xs[j]), float(xs[j + 1])
    lines = []
    for side in (-1, 1):
        sel = _widened(lambda w, side=side: (xs <= lo) & (xs >= lo - w) if side < 0
                       else (xs >= hi) & (xs <= hi + w), window_cm, 3)
        if sel is None:
            return None
        lines.append(_trimmed_line(xs[sel], hs[sel]))
    (mL, cL), (mR, cR) = lines
    if not (mL > 0.05 and mR < -0.05):
        return None
    xp = (cR - cL) / (mL - mR)
    if not lo - step <= xp <= hi + step:
        return None
    flags = (flag("peak_gap", width=width),) if width > window_cm else ()
    return float(xp), float(mL * xp + cL), flags


def _peak_under_stream(x, h, valid, hidden, x0, top, cell_w_cm, window_cm=1.5,
                       max_width_cm=3.0):
    """Apex under a stream that hides one flank (a wide stream next to the wall): the pile
    peaks where the grains land, so x_p is the middle of the hidden run next to the
    highest measured point and h_m the visible flank's line there. None when the run does
    not qualify (none next to the point, wider than ``max_width_cm``, reaching a wall) or
    the flank's line does not rise towards it. (Before, h_m was the highest measured point:
    7-12 mm low with a 1.5 cm stream at x_p = 1.5 cm.)"""
    if not (math.isfinite(x0) and hidden.any()):
        return None
    step = float(np.median(np.diff(x))) if x.size > 1 else math.nan
    runs = [(x[a], x[b - 1]) for a, b in true_runs(hidden)]
    near = [(lo, hi) for lo, hi in runs
            if min(abs(lo - x0), abs(hi - x0)) <= max(0.3, 5 * step)]
    if not near:
        return None
    lo, hi = min(near, key=lambda r: min(abs(r[0] - x0), abs(r[1] - x0)))
    if hi - lo > max_width_cm or lo < 0.2 or hi > cell_w_cm - 0.2:
        return None
    xc = 0.5 * (lo + hi)
    side = 1.0 if x0 >= xc else -1.0               # the visible flank's side
    sel = _widened(lambda w: valid & (side * (x - x0) >= 0) & (side * (x - x0) <= w),
                   window_cm, 2)
    if sel is None:
        return None
    m_, c_ = _trimmed_line(x[sel], h[sel])
    if not side * m_ < -0.05:
        return None
    h_c = m_ * xc + c_
    if not h_c >= top:
        return None
    return float(xc), float(h_c), (FLAG_PEAK_STREAM,)


#: a level top at least this wide (cm) is a plateau (a bed, a flat-topped heap), whose
#: flank begins at its edge; a growing pile's apex is level over a millimetre or less
PLATEAU_CM = 1.5


def _plateau_edge(x, h, valid, x_p, h_m, noise, cal):
    """``(x_edge, width)`` of a level top against a wall (a bed: level from the wall to
    its edge, then a flank down to the floor), or None. The top is the run of valid points
    within ``max(3 noise, 1 px)`` of ``h_m`` around ``x_p`` (gaps up to 3 mm bridged); at
    least :data:`PLATEAU_CM` wide and reaching a wall (within 5 mm), its other end is where
    the flank begins. (The highest point of a level top is where the noise puts it: the
    flank was fitted from the plateau's middle, the angle 2.4 deg low on a 35 deg bed.)"""
    if not (math.isfinite(x_p) and math.isfinite(h_m)):
        return None
    level = max(3 * (noise if math.isfinite(noise) else 0.0), 1.0 / cal.px_per_cm_h)
    xs = x[valid & (h >= h_m - level)]
    if xs.size < 3:
        return None
    xs = np.sort(xs)
    breaks = np.flatnonzero(np.diff(xs) > 0.3)
    starts, ends = np.r_[0, breaks + 1], np.r_[breaks, xs.size - 1]
    k = int(np.argmin([0.0 if xs[a] <= x_p <= xs[b] else min(abs(xs[a] - x_p),
                                                            abs(xs[b] - x_p))
                       for a, b in zip(starts, ends)]))
    lo, hi = float(xs[starts[k]]), float(xs[ends[k]])
    if hi - lo < PLATEAU_CM:
        return None
    if lo <= 0.5:
        return hi, hi - lo
    if hi >= cal.cell_w_cm - 0.5:
        return lo, hi - lo
    return None


def _upper_trimmed_line(x, y, floor_cm, start, rounds=5, k_up=2.5, k_down=5.0):
    """Least-squares line through ``(x, y)``, first through the points ``start`` only, then
    refitted without the points more than ``k_up`` robust sigmas (at least ``floor_cm``)
    above it or ``k_down`` below, ``rounds`` times; ``(slope, intercept, kept)``, NaN
    with fewer than 6 points kept."""
    keep = np.asarray(start, bool).copy()
    m = c = math.nan
    for _ in range(rounds):
        if np.count_nonzero(keep) < 6:
            return math.nan, math.nan, keep
        m, c = line_fit(x[keep], y[keep])
        r = y - (m * x + c)
        sd = max(robust_sd(r[keep]), floor_cm)
        new = (r < k_up * sd) & (r > -k_down * sd)
        if np.array_equal(new, keep):
            break
        keep = new
    return float(m), float(c), keep


def _peak_clear_of_landing(x, h, valid, x_p, h_m, gap_cm, noise, cal, window_cm=1.5,
                           reach=2.0):
    """The flanks' intersection with what lies above the flanks' lines left out.

    The stream lands on the apex and loose grains bounce and rest there: a mound above
    the two straight flanks that is not the pile, and that the lines fitted within
    ``window_cm`` of the apex lean towards (h_m read 4.6 mm high with 60 loose 1 mm grains
    at the apex). Each flank's line is fitted again on its valid points from ``gap_cm`` to
    ``reach`` windows from the apex: first on the outer half of them, then on all, leaving
    out, round by round, the points more than 2.5 robust sigmas (at least a pixel, or
    three times the profile's noise) above it; the lines are intersected. ``(x_p, h_m)``
    unchanged when fewer points within the window than a tenth of its columns (at least 6)
    lie above those lines (nothing lands there: the window's lines are nearer the apex,
    and the flank bends farther out), when a flank has fewer than 12 points there, the
    lines do not rise towards the apex, or the intersection moves by more than half a
    window.
    """
    if not (math.isfinite(x_p) and math.isfinite(h_m)):
        return x_p, h_m
    floor = max(1.0 / cal.px_per_cm_h, 3 * noise if math.isfinite(noise) else 0.0)
    lines = []
    n_above = 0
    for side in (-1, 1):
        d = side * (x - x_p)
        sel = valid & (d > gap_cm) & (d <= reach * window_cm)
        if sel.sum() < 12:
            return x_p, h_m
        # (first through the outer half, clear of what lands on the apex)
        m_, c_, kept = _upper_trimmed_line(x[sel], h[sel], floor,
                                           d[sel] > 0.5 * reach * window_cm)
        above = ~kept & (h[sel] > m_ * x[sel] + c_) & (d[sel] <= window_cm)
        n_above += int(above.sum())
        lines.append((m_, c_))
    if n_above < max(6, 0.1 * window_cm * cal.px_per_cm_x):
        return x_p, h_m         # nothing on the apex: the lines within the window stand
    (mL, cL), (mR, cR) = lines
    if not (mL > 0.05 and mR < -0.05):
        return x_p, h_m
    xp = (cR - cL) / (mL - mR)
    if not abs(xp - x_p) <= window_cm / 2:
        return x_p, h_m
    return float(xp), float(mL * xp + cL)


def _peak_in_window(xv, hv, gap_cm, window_cm):
    """Apex from the highest point: the flanks' lines within the window intersected, twice
    (:func:`pilevision.profile._kernels.peak_in_window`); ``(x_p, h_m, flags)``."""
    x0, top, one = peak_in_window(np.ascontiguousarray(xv, dtype=float),
                                  np.ascontiguousarray(hv, dtype=float), float(gap_cm),
                                  float(window_cm))
    return float(x0), float(top), ((FLAG_ONE_FLANK,) if one else ())


def extract_profile(image, calibration: Calibration, *, response="auto", source=None,
                    band_px=None, level_columns=9, min_contrast=0.3,
                    segmentation_out: list | None = None, lighting="back",
                    ignore=None) -> Profile:
    """Surface profile of the pile in one image.

    Parameters
    ----------
    image : ndarray
        As read (uint8/uint16/float, grey ``(rows, cols)`` or RGB ``(rows, cols, 3)``),
        camera values, not yet linearised.
    calibration : Calibration
        Must belong to images of this size.
    response : {"auto", "linear", "srgb", "bt709"} or float
        The camera's tone curve, undone before the edge is located: "srgb" for ordinary
        8-bit JPEGs, "bt709" for video that follows Rec. 709, "linear" for raw/scientific
        cameras; "auto" is "srgb" for 8-bit images and "linear" for 16-bit and float ones.
    source : str, optional
        Name for messages.
    band_px : int, optional
        Half-height of the search band around the coarse surface (full-res px); default
        ``1.5 * working step + 6``.
    level_columns : int
        Columns over which the pile and backlight levels are smoothed (median).
    min_contrast : float
        Smallest ``(backlight - pile) / backlight`` accepted for a point.
    segmentation_out : list, optional
        If given, the :class:`~pilevision.profile.segment.Segmentation` is appended to it.
    lighting : {"back", "front", "auto"}
        How the cell is lit (:func:`pilevision.profile.segment.segment_pile`): front-lit
        images are mapped per column to a scale with the background at 1 and the pile at
        0.1 (:mod:`pilevision.profile.front`) and traced as backlit ones.
    ignore : ndarray of bool (rows, cols), optional
        Pixels to ignore (:func:`pilevision.profile.exclude.ignore_mask`), besides the
        calibration's ``exclusions``: the columns whose surface they hide are dropped,
        flagged ``excluded``, never traced.

    Returns
    -------
    Profile

    Raises
    ------
    SegmentationError
        When the cell is dark (no backlight to measure against).
    CalibrationError
        When the calibration does not fit the image.
    """
    img = np.asarray(image)
    response = resolve(response, img)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise ValueError(f"image must be (rows, cols) or (rows, cols, 3), got {img.shape}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if not isinstance(calibration, Calibration):
        raise ValueError(f"calibration must be a Calibration, got {type(calibration).__name__}")
    calibration.check_image(img.shape, source)
    _check_lighting(lighting)
    cal = calibration
    step = working_step(cal)
    u0, v0, u1, v1 = working_crop(cal, img.shape, step)
    if u1 - u0 < 4 * step or v1 - v0 < 4 * step:
        raise SegmentationError(f"cannot measure {source or 'the image'}: the cell is only "
                                f"{u1 - u0}x{v1 - v0} px in the image")
    small = _working_image(img[v0:v1, u0:u1], step, response)
    # front light in colour: the working image's channels too (the pile told from its
    # background by colour where the grey cannot, pilevision.profile.front)
    ignored = _ignored(img.shape, cal, ignore)
    ignored_w = None
    if ignored is not None:
        ignored_w = _working_ignored(ignored[v0:v1, u0:u1], step, small.shape)
        small = fill_columns(small, ignored_w)

    def colour():      # (made only when the front path needs it)
        c = _working_colour(img[v0:v1, u0:u1], step, response, small.shape)
        return c if ignored_w is None else fill_columns(c, ignored_w)

    seg = _segment_working(small, cal, (u0, v0), step, source, lighting, ignored_w,
                           colour if img.ndim == 3 else None)
    if segmentation_out is not None:
        segmentation_out.append(seg)
    return _profile_from(img, cal, seg, response, band_px, level_columns, min_contrast,
                         ignored)


def _ignored(shape, cal, ignore):
    """The ignored pixels: ``ignore`` and the calibration's ``exclusions`` (None: none)."""
    rects = tuple(getattr(cal, "exclusions", None) or ())
    got = ignore_mask(shape, rects) if rects else None
    if ignore is not None:
        ig = np.asarray(ignore, bool)
        if ig.shape != tuple(shape[:2]):
            raise ValueError(f"ignore must be a {shape[1]}x{shape[0]} mask of the image's "
                             f"size, got {ig.shape[1]}x{ig.shape[0]}")
        got = ig if got is None else (got | ig)
    return got if got is not None and got.any() else None


def _working_ignored(crop, step, shape):
    """A working pixel is ignored when any of its full-resolution pixels is, or one of its
    eight neighbours is (the reduction's interpolation reaches into them)."""
    rows, cols = shape
    c = np.zeros((rows * step, cols * step), np.uint8)
    r0, c0 = min(crop.shape[0], rows * step), min(crop.shape[1], cols * step)
    c[:r0, :c0] = crop[:r0, :c0]
    # (the share of ignored pixels per working pixel, > 0: any of them)
    w = (cv2.resize(c * np.uint8(255), (cols, rows), interpolation=cv2.INTER_AREA) > 0)
    return cv2.dilate(w.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def _band_hits(ignored, base, u, w, spread):
    """Full-resolution columns ``u`` whose band (rows ``base - w`` to ``base + w``) meets
    an ignored pixel, widened by ``spread`` columns each way (what the front light's
    averaging across columns reaches)."""
    rows = ignored.shape[0]
    hit = np.zeros(u.size, bool)
    j = np.flatnonzero(ignored.any(axis=0)[u])     # only the columns with ignored pixels
    if j.size:
        cs = np.zeros((rows + 1, j.size), np.int32)
        np.cumsum(ignored[:, u[j]], axis=0, out=cs[1:])
        lo = np.clip(base[j] - w, 0, rows)
        hi = np.clip(base[j] + w + 1, 0, rows)
        k = np.arange(j.size)
        hit[j] = (cs[hi, k] - cs[lo, k]) > 0
    if spread > 0 and hit.any():
        hit = cv2.dilate(hit.astype(np.uint8)[None, :],
                         np.ones((1, 2 * spread + 1), np.uint8)).astype(bool)[0]
    return hit


_LUT32: dict = {}


def _lut32(response):
    """The 8-bit decoding table as a (1, 256) float32 array (for cv2.LUT)."""
    key = str(response)
    if key not in _LUT32:
        _LUT32[key] = np.ascontiguousarray(_lut(response, 8), dtype=np.float32).reshape(1, 256)
    return _LUT32[key]


def _front_gather(flat, idx, u, cols, response, cal, v_c=None, rows=None, along_cm=0.15,
                  img=None, base=None, w=None, weights=None):
    """The bands of a front-lit image in linear grey, each averaged over the columns
    within ``along_cm`` of its own along the coarse surface ``v_c`` (each neighbour's rows
    shifted by the surface's slope, to the nearest pixel) and smoothed along the surface
    (sigma 1.5 px): the grains' texture is damped, a straight edge's 50 % crossing stays
    where it is and its step is not widened. (One gather of all the columns, linearised
    at once.) With ``weights`` (``(weights, offset)`` of the segmentation's colour
    combination) a colour image's channels are combined by them instead of the luma."""
    # (at most a third of the band's half-height: the coarse surface's slope, by which
    # the neighbours are shifted, is not exact, and the step must stay inside the band)
    k = max(1, int(round(along_cm * cal.px_per_cm_x)))
    if w is not None:
        k = max(1, min(k, w // 3))
    # every second column beyond a few (the texture is damped as much, at half the cost)
    stride = 2 if k >= 3 else 1
    if img is not None and img.dtype == np.uint8 and v_c is not None:
        im3 = img if img.ndim == 3 else img[:, :, None]
        luma = _LUMA if im3.shape[2] == 3 else np.ones(1, np.float32)
        if weights is not None and im3.shape[2] == 3:
            luma = np.ascontiguousarray(weights[0], dtype=np.float32)
        slope = np.gradient(v_c) if v_c.size > 1 else np.zeros_like(v_c)
        lin = front_band_gather(im3, base, u, np.ascontiguousarray(slope, dtype=float), w,
                                k, stride, _lut32(response).reshape(256), luma)
        if weights is not None and im3.shape[2] == 3:
            lin += np.float32(weights[1])
        return np.ascontiguousarray(cv2.GaussianBlur(lin, (0, 0), sigmaX=1e-3, sigmaY=1.5))
    d = np.arange(-k, k + 1, stride, dtype=np.int32)
    dd = np.clip(d[None, :], -u[:, None], cols - 1 - u[:, None]).astype(np.int32)
    n, m = idx.shape
    if v_c is not None:
        slope = np.gradient(v_c) if v_c.size > 1 else np.zeros_like(v_c)
        shift = np.rint(dd * slope[:, None]).astype(np.int32)
        r0 = (idx // cols).astype(np.int32)
        rr = np.clip(r0[:, :, None] + shift[:, None, :], 0, rows - 1)
        full = rr * np.int32(cols) + (u.astype(np.int32)[:, None, None] + dd[:, None, :])
    else:
        full = idx[:, :, None] + dd[:, None, :]
    raw = np.take(flat, full.reshape(n * m, d.size), axis=0)
    if raw.dtype == np.uint8:
        # linear light per sample, luma, the mean over the columns (OpenCV: no threads)
        vals = cv2.LUT(raw, _lut32(response))
        if raw.ndim == 3:
            wt = _LUMA if weights is None else np.asarray(weights[0], np.float32)
            vals = cv2.transform(vals, wt[None, :])
        lin = cv2.reduce(vals.reshape(n * m, d.size), 1, cv2.REDUCE_AVG).reshape(n, m)
    elif raw.ndim == 3 and weights is not None:
        lin = (_linearise_channels(raw, response) @ np.asarray(weights[0], np.float32)
               ).reshape(n, m, d.size).mean(axis=2, dtype=np.float32)
    else:
        lin = _linearise(raw, response).reshape(n, m, d.size).mean(axis=2, dtype=np.float32)
    if raw.ndim == 3 and weights is not None:
        lin = lin + np.float32(weights[1])
    return np.ascontiguousarray(cv2.GaussianBlur(lin, (0, 0), sigmaX=1e-3, sigmaY=1.5))


def _back_gather(img, base, u, w, response, inside):
    """The search band of a backlit image in linear grey: column ``u[r]``, image rows
    ``base[r] - w`` to ``base[r] + w`` (clipped to the image unless ``inside``)."""
    if inside and img.ndim == 2 and img.dtype in (np.uint8, np.uint16):
        # grey camera values: gathered and linearised in one compiled pass
        return band_gather(img, base, u, w, _lut(response, 8 * img.itemsize))
    flat, idx = _band_index(img, base, u, w, inside)
    return np.ascontiguousarray(_linearise(np.take(flat, idx, axis=0), response))


def _band_index(img, base, u, w, inside):
    """``(the image's pixels as one flat array, the flat index of the band's pixels)``:
    column ``u[r]``, rows ``base[r] - w`` to ``base[r] + w`` (clipped unless ``inside``);
    np.take on the flat array is several times faster than 2-D fancy indexing."""
    rows, cols = img.shape[:2]
    if inside:
        idx = ((base - w) * cols + u)[:, None] + (np.arange(2 * w + 1) * cols)[None, :]
    else:
        offs = np.arange(-w, w + 1)
        idx = np.clip(base[:, None] + offs[None, :], 0, rows - 1) * cols + u[:, None]
    flat = img.reshape(rows * cols, -1) if img.ndim == 3 else img.reshape(-1)
    return flat, idx


def _mean_occupancy_pass(img, lin, base, u, w, response, inside, obstructed, args,
                         first):
    """The backlit edge where the mean occupancy along the surface is half the bulk's
    (:mod:`pilevision.profile.texture`): from the first, column-by-column edges ``first``
    (``(valid, v_edge, quality)`` of :func:`band_surface` with ``args``), the band
    centred again on the surface's course through them, averaged along it over a few grains
    (as many columns either side as the band's half-height), traced again. Returns the new
    ``(valid, v_edge, quality, base)``, or ``first`` and ``base`` where there is no course
    to follow."""
    valid, v_edge, quality = first
    ref = surface_course(v_edge, valid, w)
    if ref is None or not edge_roughness_px(v_edge, valid, ref) >= ROUGH_PX:
        return valid, v_edge, quality, base
    rows = img.shape[0]
    nb = np.rint(ref).astype(np.int64)
    nb = np.where(obstructed, base, nb)
    nb = np.clip(nb, w, rows - 1 - w) if inside else np.clip(nb, 0, rows - 1)
    if not np.array_equal(nb, base):
        lin = _back_gather(img, nb, u, w, response, inside)
    mean = surface_average(lin, nb, obstructed, ref, w)
    valid, v_edge, quality = band_surface(mean, nb, w, *args)
    return valid, v_edge, quality, nb


def _empty(cal, flags, lighting="back"):
    e = np.empty(0)
    return Profile(e, e, e, np.empty(0, bool), math.nan, math.nan, 1, math.nan, math.nan,
                   tuple(flags), cal, e, e, lighting=lighting)


def _profile_from(img, cal: Calibration, seg: Segmentation, response, band_px,
                  level_columns, min_contrast, ignored=None) -> Profile:
    flags = list(seg.flags)
    if "no_pile" in codes(flags):
        return _empty(cal, flags, seg.lighting)
    rows, cols = img.shape[:2]
    step = seg.step_px
    u0, _ = seg.origin_px
    good = np.isfinite(seg.surface_v_px)
    if good.sum() < 2:
        flags.append(flag("no_surface_column"))
        return _empty(cal, flags, seg.lighting)
    # full-resolution columns spanned by the interior's working columns
    cu = seg.column_u_px
    any_col = seg.interior.any(axis=0)
    ua = int(math.ceil(cu[any_col].min() - step / 2 + 0.5))
    ub = int(math.floor(cu[any_col].max() + step / 2 - 0.5))
    u = np.arange(max(ua, 0), min(ub, cols - 1) + 1)
    v_c = np.interp(u, cu[good], seg.surface_v_px[good])
    w = int(band_px) if band_px else max(9, step + 4)
    inside = rows >= 2 * w + 1   # the band lies inside the image (moved in at its edges)
    hidden_w = seg.obstructed if seg.excluded is None else (seg.obstructed | seg.excluded)
    base, obstructed, b_model = band_prelude(
        u, v_c, int(u0), float(seg.origin_px[1]), int(step),
        np.ascontiguousarray(hidden_w, dtype=bool), any_col, seg.backlight, rows, w,
        inside)
    stream = obstructed
    n_excluded = 0
    if ignored is not None:
        # the columns a region to ignore hides: never traced
        spread = max(1, int(round(0.15 * cal.px_per_cm_x))) if seg.lighting == "front" else 0
        hit = _band_hits(ignored, base, u, w, spread)
        if seg.excluded is not None:
            c_w = np.clip((u - int(u0)) // int(step), 0, seg.excluded.size - 1)
            hit |= seg.excluded[c_w]
            stream = obstructed & ~seg.excluded[c_w]
        n_excluded = int(hit.sum())
        obstructed = obstructed | hit
    if seg.lighting == "front" and img.dtype == np.uint8:
        # (gathered by one compiled pass from the image itself)
        lin = _front_gather(None, None, u, cols, response, cal, v_c, rows, FRONT_ALONG_CM,
                            img, base, w, seg.front_weights)
    elif seg.lighting == "front":
        flat, idx = _band_index(img, base, u, w, inside)
        lin = _front_gather(flat, idx, u, cols, response, cal, v_c, rows, FRONT_ALONG_CM,
                            img, base, w, seg.front_weights)
    else:
        lin = _back_gather(img, base, u, w, response, inside)
    # Backlight level: the segmentation's smooth backlight model at the surface, scaled to
    # this band's top rows by one robust factor (grains above the surface cannot bias it).
    # Near the floor the band's bottom rows reach the (brighter) frame below the floor:
    # where a thin layer of pile lies on the floor, its level is the pile's transmittance
    # (measured where the band is inside the pile) times the local backlight, else the edge
    # is placed too high; where the floor is bare the band's own (frame) level is right.
    # The levels, edges and checks: one compiled pass (band_surface).
    uf = u.astype(float)
    xc, _ = cal.px_to_cm(uf, v_c)
    _, v_floor = cal.cm_to_px(xc, np.zeros_like(xc))
    if seg.lighting == "front":
        lin, b_model = front_band(lin, u, cu, seg.front_levels, int(level_columns),
                                  base - w, v_floor)
    args = (b_model, obstructed, np.ascontiguousarray(v_floor, dtype=float),
            max(1, int(level_columns)), float(min_contrast), FLOOR_MARGIN_PX)
    valid, v_edge, quality = band_surface(lin, base, w, *args)
    if seg.lighting == "back":
        # grains: the surface is where the mean occupancy along it is half the bulk's
        valid, v_edge, quality, base = _mean_occupancy_pass(
            img, lin, base, u, w, response, inside, obstructed, args,
            (valid, v_edge, quality))
    if seg.lighting == "front":
        # bare floor: the segmentation found no pile in the column and, with a frame as
        # dark as the background, there is no edge to trace: the surface is the floor
        bare = ~valid & ~obstructed & (v_c >= v_floor - 0.5 * step)
        v_edge = np.where(bare, v_floor, v_edge)
        quality = np.where(bare, np.median(quality[valid]) if valid.any() else 0.0, quality)
        valid = valid | bare
    x, h = cal.px_to_cm(uf, np.where(valid, v_edge, v_c))
    # Points within 3 px of a wall are not measured. A cloud of bouncing grains resting on
    # the upper flanks has no lit pixel between it and the pile, so it is traced as the
    # surface; it lets light through between its grains, so it is lighter than the packed
    # pile below a true surface: where the pile is thick (the upper half: its transmittance
    # is uniform there) such columns are dropped. Within ~1.5 px of the floor the surface
    # cannot be told from the floor's own edge: such points show where the pile meets the
    # floor (the foot) but carry no height. Then the points in order of x, and the noise
    # from the second differences of consecutive valid heights (surface_finish).
    x, h, quality, valid, on_floor, uo, vo, order, n_cloud, noise = surface_finish(
        np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(h, dtype=float), valid,
        quality, v_edge, u, 3.0 / cal.px_per_cm_x, float(cal.cell_w_cm),
        FLOOR_MARGIN_PX / cal.px_per_cm_h, CLOUD_CONTRAST)
    # a few columns by the stream are routine (like the isolated jumps); a cloud over a
    # stretch of the surface is worth saying
    if n_excluded:
        flags.append(flag("excluded", n=n_excluded, of=int(u.size)))
    if n_cloud / cal.px_per_cm_x >= 0.3:
        flags.append(flag("cloud_dropped", n=int(n_cloud)))
    if valid.sum() < 10:
        flags.append(flag("few_surface_points"))
    noise = float(noise)
    if seg.lighting == "front":
        # the surface is one connected curve: what steps off it and back is not surface
        # (a step: beyond two working pixels, what the segmentation resolves, and the noise)
        tol = max(2.0 * step / cal.px_per_cm_h, 5 * noise if math.isfinite(noise) else 0.0)
        detached = detached_stretches(x, h, valid, tol, 0.3)
        if detached.any():
            valid = valid & ~detached
    # stream: hidden columns near the top; the gap to skip near the apex
    gap = max(3.0 / cal.px_per_cm_x, 0.03)
    win = peak_window_cm(cal)
    x_p, h_m, pflags = _peak(x, h, valid, gap, win)
    readings = [h_m]        # the apex's other reading (with what lands on it): covered
    if seg.lighting == "back" and not pflags:
        x_p, h_m = _peak_clear_of_landing(x, h, valid, x_p, h_m, gap, noise, cal, win)
    if FLAG_ONE_FLANK in pflags:
        under = _peak_under_stream(x, h, valid, stream[order], x_p, h_m, cal.cell_w_cm,
                                   win, 2 * win)
        if under is not None:
            x_p, h_m, pflags = under
    edge = _plateau_edge(x, h, valid, x_p, h_m, noise, cal)
    if edge is not None:
        x_p, width = edge
        pflags = tuple(f for f in pflags if f is not FLAG_ONE_FLANK) \
            + (flag("plateau", width=width),)
    flags.extend(pflags)
    if math.isfinite(x_p) and FLAG_PEAK_STREAM not in pflags:
        near = (np.abs(x - x_p) < 0.3) & ~valid
        if near.sum() > 3:
            flags.append(FLAG_PEAK_HIDDEN)
    away = 1 if not math.isfinite(x_p) or x_p <= cal.cell_w_cm / 2 else -1
    foot = math.nan
    if math.isfinite(x_p):
        thr = max(3 * (noise if math.isfinite(noise) else 0.0), 0.5 / cal.px_per_cm_h)
        sel = valid & (away * (x - x_p) > 0)
        xs, hs = x[sel], h[sel]
        if away < 0:        # (x is in increasing order: from the peak outward, reversed)
            xs, hs = xs[::-1], hs[::-1]
        low = np.flatnonzero(hs <= thr)
        if low.size:
            foot = float(xs[low[0]])
        elif xs.size:
            flags.append(FLAG_TAIL_CUT if away > 0 else FLAG_TAIL_CUT_LEFT)
    h_m_err = apex_error(x, h, valid, float(x_p), float(h_m), gap, win, noise, readings)
    return Profile(x_cm=x, h_cm=h, quality=quality, valid=valid, x_peak_cm=float(x_p),
                   h_m_cm=float(h_m), away=away, foot_x_cm=foot, noise_cm=noise,
                   flags=tuple(flags), calibration=cal, u_px=uo, v_px=vo, on_floor=on_floor,
                   lighting=seg.lighting, h_m_err_cm=float(h_m_err))
