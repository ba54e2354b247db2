"""Pile segmentation: the dark pile resting on the floor of the backlit cell.

Works on a reduced copy of the cell's bounding box (about 1.7 mm per working pixel, finer
in a small cell, see :func:`working_step`), which is all the coarse mask needs; the
sub-pixel surface is then located at full resolution by :mod:`pilevision.profile.surface`.

Steps:

1. *Flatten the backlight*: a smooth tensor-product polynomial (degree 3 in u and in v) is
   fitted to the bright pixels inside the cell (twice, the second time without the pixels
   the first fit calls dark), and the image is divided by it, so that gradients and
   vignetting do not move the threshold.
2. *Threshold* the normalised image with Otsu's method over the cell interior.
3. *Clean*: bright specks inside the dark region (glints, gaps between grains) are filled;
   the dark components touching the floor are kept (pile, plus the stream joined to it).
4. *Columns*: per working column the surface is the boundary above the lowest bright pixel;
   columns whose space above the surface is mostly dark (the falling stream, a funnel
   reaching into the cell) are *obstructed*. Airborne and stray grains are small dark specks
   above the surface and are ignored; glare only brightens the backlight locally.
5. The resting pile is the cell interior below that surface (interpolated across
   obstructed columns).

Pixel convention: the centre of full-resolution pixel (row i, col j) is at ``(u=j, v=i)``;
working pixel ``(r, c)`` covers full-resolution rows ``v0 + r*step .. v0 + (r+1)*step - 1``,
its centre at ``v = v0 + (r + 0.5) * step - 0.5`` (likewise for u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..calibrate.calibration import Calibration
from ..errors import SegmentationError
from ..flags import FLAGS, Flag, flag
from ._segment_kernels import otsu_threshold, segment_columns
from .backlight import BANDS_RMS, _fit_backlight, _row_bands
from .front import FRONT_THRESHOLD, detect_lighting, front_normalised

__all__ = ["Segmentation", "segment_pile", "working_step", "FLAG_SATURATED",
           "SATURATED_FRACTION"]

#: flag of a frame whose lit cell is clipped at the top code value
FLAG_SATURATED = FLAGS["backlight_saturated"].text.split(":")[0]
#: more of the lit cell than this at full scale: flagged
SATURATED_FRACTION = 0.01
FLAG_BANDS = FLAGS["backlight_banded"].text.split(":")[0]
_FULL_SCALE = 1.0 - 1e-6
#: how the cell may be lit (:func:`segment_pile`'s ``lighting``)
LIGHTINGS = ("back", "front", "auto")    # linear light of the top code value, less rounding


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Result of :func:`segment_pile` (arrays at working resolution, see module notes).

    Attributes
    ----------
    mask : ndarray of bool (rows_w, cols_w)
        The resting pile.
    interior : ndarray of bool (rows_w, cols_w)
        Inside the cell.
    backlight : ndarray of float32 (rows_w, cols_w)
        Estimated empty-cell illumination (linear light).
    normalised : ndarray of float32 (rows_w, cols_w)
        Image divided by the backlight (1 = empty cell, ~0 = pile).
    origin_px : (int, int)
        Full-resolution ``(u0, v0)`` of working pixel (0, 0)'s top-left corner.
    step_px : int
        Working pixel size in full-resolution px.
    column_u_px : ndarray (cols_w,)
        Full-resolution u of each working column's centre.
    surface_v_px : ndarray (cols_w,)
        Coarse surface row (full-resolution v) per working column; NaN outside the cell or
        where obstructed.
    obstructed : ndarray of bool (cols_w,)
        Columns where the stream (or the funnel) hides the surface.
    threshold : float
        Otsu threshold on the normalised image.
    pile_level, backlight_level : float
        Median linear intensity of the pile and of the lit background.
    pile_fraction : float
        Fraction of the cell interior covered by the resting pile.
    flags : tuple of str
        Findings, e.g. "no pile found: the cell looks empty".
    lighting : str
        "back" or "front": how the cell was lit (front: ``backlight`` is 1 and
        ``normalised`` the image mapped per column with the pile at 0.1 and the background
        at 1, :mod:`pilevision.profile.front`).
    front_levels : tuple of ndarray or None
        Front light: the pile and background levels ``(P, B)`` per working column.
    front_weights : tuple or None
        Front light: ``(weights, offset)`` of the colour channels' combination the levels
        are of (:func:`pilevision.profile.front.separating_weights`); None: the grey.
    excluded : ndarray of bool (cols_w,) or None
        Columns whose surface lies in a region to ignore (:mod:`pilevision.profile.exclude`):
        their ``surface_v_px`` is NaN, they are never traced. None: no region ignored.
    """

    mask: np.ndarray
    interior: np.ndarray
    backlight: np.ndarray
    normalised: np.ndarray
    origin_px: tuple
    step_px: int
    column_u_px: np.ndarray
    surface_v_px: np.ndarray
    obstructed: np.ndarray
    threshold: float
    pile_level: float
    backlight_level: float
    pile_fraction: float
    flags: tuple = ()
    lighting: str = "back"
    front_levels: tuple | None = None
    front_weights: tuple | None = None
    excluded: np.ndarray | None = None

    @property
    def has_pile(self) -> bool:
        return self.pile_fraction > 0

    def full_mask(self, image_shape) -> np.ndarray:
        """The pile mask at full resolution, shape ``image_shape[:2]`` (nearest sampling)."""
        rows, cols = int(image_shape[0]), int(image_shape[1])
        out = np.zeros((rows, cols), bool)
        u0, v0 = self.origin_px
        s = self.step_px
        big = np.repeat(np.repeat(self.mask, s, axis=0), s, axis=1)
        r1, c1 = min(rows, v0 + big.shape[0]), min(cols, u0 + big.shape[1])
        out[v0:r1, u0:c1] = big[:r1 - v0, :c1 - u0]
        return out


#: the working grid has at least this many columns across the cell
WORKING_COLUMNS = 250


def working_step(calibration: Calibration) -> int:
    """Working pixel size (full-resolution px): about 1.7 mm, finer in a cell under about
    42 cm wide (at least :data:`WORKING_COLUMNS` across it), at least 1."""
    across = calibration.cell_w_cm * calibration.px_per_cm_x / WORKING_COLUMNS
    return max(1, int(round(min(calibration.px_per_cm / 6.0, across))))


def _sub(mask, step=3):
    """A strided subsample of a mask, to take medians cheaply."""
    return mask[::step, ::step]


def _interior_mask(cal, origin, step, shape):
    u0, v0 = origin
    c = getattr(cal, "outline_image_px", cal.corners_px)   # where the image shows it
    pts = np.c_[(c[:, 0] - u0 + 0.5) / step - 0.5, (c[:, 1] - v0 + 0.5) / step - 0.5]
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(pts * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    return m.astype(bool)


_GEOMETRY: dict = {}
#: the top of the normalised scale that Otsu's 8-bit histogram spans
_OTSU_HI = 1.5


def _geometry(calibration, origin, step, shape):
    """What the segmentation needs of the cell's shape on the working grid; the same for
    every frame of a video, so it is kept (read-only) for the last few calibrations."""
    key = (calibration.corners_px.tobytes(), calibration.H_cm2px.tobytes(),
           float(getattr(calibration, "k1", 0.0)), calibration.image_size,
           tuple(origin), int(step), tuple(shape))
    g = _GEOMETRY.get(key)
    if g is not None:
        return g
    rows, cols = shape
    u0, v0 = origin
    interior = _interior_mask(calibration, origin, step, shape)
    inner = cv2.erode(interior.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    any_in = inner.any(axis=0)
    floor_r = np.where(any_in, rows - 1 - np.argmax(inner[::-1], axis=0), -1)
    top_r = np.where(any_in, np.argmax(inner, axis=0), rows)
    col_u = u0 + (np.arange(cols) + 0.5) * step - 0.5
    # columns crossed by a slanted wall: their lowest interior pixel is on the wall, not the
    # floor; the "surface" found there is the wall, so they are not measured
    _, h_bottom = calibration.px_to_cm(col_u, v0 + (floor_r + 0.5) * step - 0.5)
    on_floor = np.abs(h_bottom) < 2.5 * step / calibration.px_per_cm_h
    g = {"interior": interior, "inner": inner, "any_in": any_in, "floor_r": floor_r,
         "top_r": top_r, "col_u": col_u, "on_floor": on_floor,
         "n_interior": int(interior.sum()), "inner_sub": _sub(inner)}
    for v in g.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    if len(_GEOMETRY) >= 8:
        _GEOMETRY.clear()
    _GEOMETRY[key] = g
    return g


def _backlit_dark(small, geo, name):
    """The backlight model, the normalised image, Otsu's threshold, the dark pixels and the
    backlight's flags of a backlit working image."""
    inner = geo["inner"]
    vals = _sub(small)[geo["inner_sub"]]
    if vals.size < 20:
        vals = small[inner]
    top = float(np.partition(vals, int(0.95 * (vals.size - 1)))[int(0.95 * (vals.size - 1))])
    if top < 0.02:
        raise SegmentationError(f"cannot segment {name}: the cell is dark (95th percentile "
                                f"{top:.3f} of full scale): no backlight")
    saturated = float(np.count_nonzero(vals >= _FULL_SCALE)) / vals.size
    # under a large pile the fit extrapolates: keep it within what a lit cell can be
    # (vignetting and gradients of a few tens of per cent), so the pile stays dark
    fitted = _fit_backlight(small, inner, lit_above=0.5 * top, lo=0.4 * top, hi=1.5 * top,
                            with_norm=True)
    if fitted is None:
        raise SegmentationError(f"cannot segment {name}: too few lit pixels in the cell to "
                                "estimate the backlight")
    bl, norm = fitted
    # Otsu's threshold of the cell's interior (every 3rd pixel, as _sub)
    thr = float(otsu_threshold(norm, inner, 3, _OTSU_HI, 0.2, 0.8))
    dark8 = ((norm < thr) & inner).astype(np.uint8)
    # fill bright specks inside the pile (glints, gaps between grains)
    dark = cv2.morphologyEx(dark8, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
    dark &= inner
    flags = []
    bands = _row_bands(norm, inner & (norm > thr))
    if bands > BANDS_RMS:
        flags.append(flag("backlight_banded", pct=100 * bands))
    if saturated > SATURATED_FRACTION:
        # clipped backlight: the half-level crossing of a blurred edge moves into the lit
        # side (by about a pixel at twice the exposure) and nothing in the image says so
        flags.append(flag("backlight_saturated", pct=100 * saturated))
    return bl, norm, thr, dark, flags


def _front_dark(small, geo, name, colour=None):
    """:func:`_backlit_dark` for a front-lit working image
    (:func:`pilevision.profile.front.front_normalised`, with the working image's colour
    when given): the levels per column instead of a
    backlight model, and the colour weights used (None: the grey)."""
    got = front_normalised(small, geo, colour)
    if got is None:
        J = np.ones_like(small)
        return J, J, FRONT_THRESHOLD, np.zeros(small.shape, bool), [], None, None
    J, dark, levels, weights = got
    return np.ones_like(small), J, FRONT_THRESHOLD, dark, [], levels, weights


def _segment_working(small, calibration, origin, step, source=None,
                     lighting="back", ignored=None, colour=None) -> Segmentation:
    """Segmentation of a working-resolution linear grey crop (see module notes).

    ``ignored``: the working pixels of regions to ignore (``small`` already filled there,
    :func:`pilevision.profile.exclude.fill_columns`); the columns whose coarse surface
    lies within ``EXCLUDE_REACH`` working pixels of one are dropped (``excluded``)."""
    rows, cols = small.shape
    u0, v0 = origin
    name = source or "the image"
    geo = _geometry(calibration, origin, step, small.shape)
    interior, inner = geo["interior"], geo["inner"]
    if geo["n_interior"] < 50:
        raise SegmentationError(f"cannot segment {name}: the cell is too small in the "
                                "image (fewer than 50 working pixels)")
    levels = weights = None
    if lighting == "auto":
        lighting = detect_lighting(small, geo)
    if lighting == "front":
        bl, norm, thr, dark, flags, levels, weights = _front_dark(small, geo, name, colour)
        flags.append(flag("lighting_front"))
    else:
        bl, norm, thr, dark, flags = _backlit_dark(small, geo, name)

    # Per working column: the pile is what is dark from the floor up to the lowest lit
    # pixel of the column (dark things not resting on the floor, stray or airborne grains,
    # never count); that pixel gives the coarse surface, refined to the 50 % crossing of
    # the normalised image. Obstructed columns: the stretch just above the surface is mostly
    # dark (stream, funnel; only that stretch matters: the stream may wander across other
    # columns higher up without hiding their surface), or the surface is at the very top of
    # the cell with nothing lit above it. The resting pile is the interior below the
    # surface, interpolated across obstructed columns; columns at the walls (crossed by a
    # slanted wall) take the nearest measured height. One compiled pass (segment_columns).
    any_in, top_r = geo["any_in"], geo["top_r"]
    # (1 cm above the surface in a 45 cm cell: a share of the cell's width)
    reach = max(3, int(round(calibration.cell_w_cm / 45.0 * calibration.px_per_cm / step)))
    margin = max(1, int(math.ceil(0.2 * calibration.px_per_cm / step)))
    surface_v, obstructed, rest, pile_fraction, empty, pile_level, backlight_level = \
        segment_columns(small, norm, dark, interior, inner, any_in, top_r, geo["floor_r"],
                        geo["on_floor"], reach, float(v0), int(step), margin, float(thr))
    if empty:
        text = flag("no_pile")
        cols_in = np.flatnonzero(any_in)
        below_top = np.minimum(top_r[cols_in] + 1, rows - 1)   # just under the cell's top
        if cols_in.size and float(dark[below_top, cols_in].mean()) > 0.3:
            text = Flag(text + " (but dark along its top edge: is the image upside down? "
                        "turn it upright)", text.code)
        flags.append(text)
    excluded = None
    if ignored is not None:
        excluded = _excluded_columns(surface_v, ignored, any_in, float(v0), int(step))
        surface_v = np.where(excluded, np.nan, surface_v)
    if obstructed.any():
        flags.append(flag("obstructed", n=int(obstructed.sum()), of=int(any_in.sum())))
    return Segmentation(mask=rest, interior=interior, backlight=bl, normalised=norm,
                        origin_px=(int(u0), int(v0)), step_px=int(step),
                        column_u_px=geo["col_u"],
                        surface_v_px=surface_v, obstructed=obstructed, threshold=thr,
                        pile_level=pile_level, backlight_level=backlight_level,
                        pile_fraction=pile_fraction, flags=tuple(flags), lighting=lighting,
                        front_levels=levels, front_weights=weights, excluded=excluded)


#: working pixels above and below a column's coarse surface that must not be ignored for
#: the column to be traced (the profile's band reaches about one and a half of them)
EXCLUDE_REACH = 3


def _excluded_columns(surface_v, ignored, any_in, v0, step):
    """Working columns whose coarse surface lies within :data:`EXCLUDE_REACH` working
    pixels of an ignored one, or that are ignored from top to bottom."""
    rows = ignored.shape[0]
    out = any_in & ignored.all(axis=0)
    c = np.flatnonzero(any_in & np.isfinite(surface_v) & ignored.any(axis=0))
    if c.size:
        cs = np.zeros((rows + 1, c.size), np.int32)
        np.cumsum(ignored[:, c], axis=0, out=cs[1:])
        r = np.rint((surface_v[c] - v0 + 0.5) / step - 0.5).astype(np.int64)
        lo = np.clip(r - EXCLUDE_REACH, 0, rows)
        hi = np.clip(r + EXCLUDE_REACH + 1, 0, rows)
        k = np.arange(c.size)
        out[c] |= (cs[hi, k] - cs[lo, k]) > 0
    return out


def working_crop(calibration: Calibration, image_shape, step=None):
    """Full-resolution crop ``(u0, v0, u1, v1)`` whose size is a multiple of ``step``."""
    step = step or working_step(calibration)
    u0, v0, u1, v1 = calibration.bbox_px(margin_px=2 * step, image_shape=image_shape)
    u1 = u0 + (u1 - u0) // step * step
    v1 = v0 + (v1 - v0) // step * step
    return u0, v0, u1, v1


def segment_pile(grey_linear, calibration: Calibration, *, step_px=None,
                 source=None, lighting="back") -> Segmentation:
    """Segment the resting pile in a linear-light grey image.

    Parameters
    ----------
    grey_linear : ndarray (rows, cols), float
        Linear light (see :func:`pilevision.io.images.to_linear`).
    calibration : Calibration
    step_px : int, optional
        Working pixel size (full-resolution px); default :func:`working_step`.
    source : str, optional
        Name for messages.
    lighting : {"back", "front", "auto"}
        "back": a backlit cell, the pile dark against the lit panel; "front": lit from the
        camera's side, the pile brighter or darker than what is behind the cell
        (:mod:`pilevision.profile.front`); "auto": told from the image
        (:func:`pilevision.profile.front.detect_lighting`), ``Segmentation.lighting`` says
        which.

    Returns
    -------
    Segmentation

    Raises
    ------
    SegmentationError
        When the cell is dark (no backlight) or too small to segment.
    """
    img = np.asarray(grey_linear)
    if img.ndim != 2:
        raise ValueError(f"grey_linear must be a 2-D array, got shape {img.shape}")
    if not isinstance(calibration, Calibration):
        raise ValueError(f"calibration must be a Calibration, got {type(calibration).__name__}")
    calibration.check_image(img.shape, source)
    _check_lighting(lighting)
    step = int(step_px) if step_px else working_step(calibration)
    if step < 1:
        raise ValueError(f"step_px must be >= 1, got {step_px!r}")
    u0, v0, u1, v1 = working_crop(calibration, img.shape, step)
    crop = np.ascontiguousarray(img[v0:v1, u0:u1], dtype=np.float32)
    small = cv2.resize(crop, ((u1 - u0) // step, (v1 - v0) // step),
                       interpolation=cv2.INTER_LINEAR) if step > 1 else crop
    return _segment_working(small, calibration, (u0, v0), step, source, lighting)


def _check_lighting(lighting):
    if lighting not in LIGHTINGS:
        raise ValueError(f"lighting must be one of {LIGHTINGS}, got {lighting!r}")
