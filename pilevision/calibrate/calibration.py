"""Cell calibration: the four inner corners of the backlit cell and the px <-> cm homography.

Conventions (``docs/architecture.md``): the centre of pixel (row i, col j) is at
``(u=j, v=i)``; cell-plane ``x_cm`` runs from the inner left wall to the right, ``h_cm`` up
from the inner floor; corners are always ordered TL, TR, BR, BL, i.e. the cell-plane points
``(0, H), (W, H), (W, 0), (0, 0)``.

:func:`find_cell` finds the corners automatically. It thresholds a reduced copy of the
image, takes the largest bright region (the lit interior), finds each of the four inner
edges coarsely with a RANSAC line restricted to near-horizontal/vertical directions (the
pile, funnel and stray grains give outliers), then refines each edge at full resolution:
the 50 % crossing (in linear light) between the dark frame and the bright interior on
profiles across the edge, a trimmed least-squares line through those points, and the
corners as intersections of adjacent lines. Corners hidden behind the pile (the bottom-left
one usually is) are found by extrapolating the visible parts of the edges.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .._atomic import atomic_write_text
from .._stats import true_runs
from .._version import __version__
from ..errors import CalibrationError
from ..io.images import to_linear
from ..io.response import resolve
from ._kernels import apply_homography, segment_angle_spread

__all__ = ["Calibration", "find_cell", "from_corners", "from_scale"]

_METHODS = ("auto", "corners", "scale")


def _apply_h(H, x, y):
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim == 1 and x.shape == y.shape and x.size >= 64:
        # a profile's columns: one compiled pass, the same operations (same floats)
        return apply_homography(H, np.ascontiguousarray(x), np.ascontiguousarray(y))
    (a, b, c), (d, e, f), (g, h, i) = H.tolist()  # Python floats: cheaper than H[i, j]
    w = g * x + h * y + i
    return (a * x + b * y + c) / w, (d * x + e * y + f) / w


def _lens_frame(image_size):
    w, h = image_size
    cx, cy = 0.5 * (w - 1), 0.5 * (h - 1)
    return cx, cy, math.hypot(cx, cy)


def _undistort(k1, image_size, u, v):
    """Image px -> undistorted px (see :class:`Calibration`'s ``k1``)."""
    cx, cy, R = _lens_frame(image_size)
    du = (np.asarray(u, dtype=float) - cx) / R
    dv = (np.asarray(v, dtype=float) - cy) / R
    g = 1.0 + k1 * (du * du + dv * dv)
    return cx + du * g * R, cy + dv * g * R


def _distort(k1, image_size, u, v):
    """Undistorted px -> image px: :func:`_undistort` inverted by fixed-point iteration
    (converges to 1e-12 px in a few steps for the distortions of real lenses)."""
    cx, cy, R = _lens_frame(image_size)
    pu = (np.asarray(u, dtype=float) - cx) / R
    pv = (np.asarray(v, dtype=float) - cy) / R
    du, dv = pu, pv
    for _ in range(30):
        g = 1.0 + k1 * (du * du + dv * dv)
        nu, nv = pu / g, pv / g
        done = np.max(np.abs(nu - du), initial=0.0) < 1e-15 and \
            np.max(np.abs(nv - dv), initial=0.0) < 1e-15
        du, dv = nu, nv
        if done:
            break
    return cx + du * R, cy + dv * R


def _cell_points(w_cm, h_cm):
    return np.array([[0.0, h_cm], [w_cm, h_cm], [w_cm, 0.0], [0.0, 0.0]])


def _homography(corners_px, w_cm, h_cm):
    H = cv2.getPerspectiveTransform(_cell_points(w_cm, h_cm).astype(np.float32),
                                    np.asarray(corners_px, np.float32))
    # refine in float64 (getPerspectiveTransform solves in float64 from float32 inputs)
    src = _cell_points(w_cm, h_cm)
    dst = np.asarray(corners_px, float)
    A = []
    b = []
    for (x, y), (u, v) in zip(src, dst):
        A.append([x, y, 1, 0, 0, 0, -u * x, -u * y])
        b.append(u)
        A.append([0, 0, 0, x, y, 1, -v * x, -v * y])
        b.append(v)
    try:
        p = np.linalg.solve(np.array(A), np.array(b))
        H = np.append(p, 1.0).reshape(3, 3)
    except np.linalg.LinAlgError:
        H = H / H[2, 2]
    return H


@dataclass(frozen=True, eq=False)
class Calibration:
    """Mapping between image pixels and cell-plane centimetres.

    Parameters
    ----------
    corners_px : ndarray (4, 2)
        Inner corners ``(u, v)`` in px, ordered TL, TR, BR, BL.
    cell_w_cm, cell_h_cm : float
        Inner width (along x) and height (along h) of the cell.
    image_size : tuple (width, height) or None
        Size of the images the calibration belongs to.
    H_cm2px : ndarray (3, 3) or None
        Homography ``(x_cm, h_cm, 1) -> (u, v, w)``; computed from the corners when None.
    method : {"auto", "corners", "scale"}
        How it was obtained (:func:`find_cell`, :func:`from_corners`, :func:`from_scale`).
    version : str
        pilevision version that made it.
    uncertainty_cm : float
        Estimated 1-sigma uncertainty of the corner positions in cm (statistical, from the
        edge-line fits); NaN when unknown (manual calibrations).
    residual_px : float
        RMS distance of the edge points from the fitted edge lines (px); NaN if none.
    bow_px : float
        The largest significant bow of the cell's edges (px: how far a parabola through
        an edge's points departs from its chord in the middle; 0 when none is
        significant, NaN when not measured), as found: the cell's edges are straight, a
        bow is the lens's distortion (see :data:`BOW_FLAG_PX` and ``k1``).
    k1 : float
        Radial lens distortion (0: none): an image point at ``p`` lies at
        ``c + (p - c) (1 + k1 rho^2)`` on the undistorted (pinhole) image, ``c`` the image's
        centre, ``rho = |p - c| / R`` with ``R`` its half-diagonal; ``corners_px`` and
        ``H_cm2px`` are in undistorted pixels then (needs ``image_size``). :func:`find_cell`
        estimates it from the edges' bow when that exceeds :data:`BOW_CORRECT_PX`.
    bow_after_px : float
        The edges' largest significant bow left after the distortion's correction (NaN
        when nothing was corrected).
    source : str or None
        The image the calibration was made from.
    response : str or None
        The camera tone curve undone when the edges were located (``find_cell``); None for
        manual calibrations. A frame analysed with another response is flagged.
    """

    corners_px: np.ndarray
    cell_w_cm: float = 45.0
    cell_h_cm: float = 22.0
    image_size: tuple | None = None
    H_cm2px: np.ndarray | None = None
    method: str = "corners"
    version: str = __version__
    uncertainty_cm: float = math.nan
    residual_px: float = math.nan
    bow_px: float = math.nan
    k1: float = 0.0
    bow_after_px: float = math.nan
    source: str | None = field(default=None)
    response: str | None = None

    def __post_init__(self):
        c = np.array(self.corners_px, dtype=float)
        if c.shape != (4, 2) or not np.all(np.isfinite(c)):
            raise ValueError(f"corners_px must be a finite (4, 2) array, got {c.shape}")
        for name in ("cell_w_cm", "cell_h_cm"):
            v = float(getattr(self, name))
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {self.method!r}")
        # the quadrilateral must be convex and ordered TL, TR, BR, BL (clockwise on screen)
        cross = []
        for i in range(4):
            a, b, d = c[i], c[(i + 1) % 4], c[(i + 2) % 4]
            cross.append((b[0] - a[0]) * (d[1] - b[1]) - (b[1] - a[1]) * (d[0] - b[0]))
        if not all(x > 0 for x in cross):
            raise ValueError("corners_px must be a convex quadrilateral ordered TL, TR, BR, BL "
                             f"(u right, v down), got {c.tolist()}")
        c.setflags(write=False)
        object.__setattr__(self, "corners_px", c)
        if self.H_cm2px is None:
            H = _homography(c, self.cell_w_cm, self.cell_h_cm)
        else:
            H = np.array(self.H_cm2px, dtype=float)
            if H.shape != (3, 3):
                raise ValueError(f"H_cm2px must be 3x3, got {H.shape}")
            H = H / H[2, 2]
        H.setflags(write=False)
        object.__setattr__(self, "H_cm2px", H)
        inv = np.linalg.inv(H)
        inv.setflags(write=False)
        object.__setattr__(self, "_H_px2cm", inv)
        if self.image_size is not None:
            object.__setattr__(self, "image_size", (int(self.image_size[0]),
                                                    int(self.image_size[1])))
        object.__setattr__(self, "uncertainty_cm", float(self.uncertainty_cm))
        object.__setattr__(self, "residual_px", float(self.residual_px))
        object.__setattr__(self, "bow_px", float(self.bow_px))
        object.__setattr__(self, "bow_after_px", float(self.bow_after_px))
        k1 = float(self.k1)
        if not math.isfinite(k1) or (k1 != 0.0 and self.image_size is None):
            raise ValueError(f"k1 must be finite, and needs image_size when not 0, got {k1!r}")
        object.__setattr__(self, "k1", k1)

    # ---------------------------------------------------------------- mapping
    def px_to_cm(self, u, v):
        """Pixel ``(u, v)`` -> cell-plane ``(x_cm, h_cm)`` (arrays broadcast)."""
        if self.k1:
            u, v = _undistort(self.k1, self.image_size, u, v)
        return _apply_h(self._H_px2cm, u, v)

    def cm_to_px(self, x, h):
        """Cell-plane ``(x_cm, h_cm)`` -> pixel ``(u, v)`` (arrays broadcast)."""
        u, v = _apply_h(self.H_cm2px, x, h)
        if self.k1:
            u, v = _distort(self.k1, self.image_size, u, v)
        return u, v

    @functools.cached_property
    def outline_image_px(self) -> np.ndarray:
        """The cell's inner outline where the image shows it, ``(4 n, 2)`` px, TL -> TR ->
        BR -> BL: the four corners without a lens distortion, else 64 points along each
        edge (its edges bow then)."""
        if not self.k1:
            return self.corners_px
        W, C = self.cell_w_cm, self.cell_h_cm
        t = np.linspace(0.0, 1.0, 64, endpoint=False)
        x = np.concatenate([t * W, np.full_like(t, W), (1 - t) * W, np.zeros_like(t)])
        h = np.concatenate([np.full_like(t, C), (1 - t) * C, np.zeros_like(t), t * C])
        u, v = self.cm_to_px(x, h)
        out = np.column_stack([u, v])
        out.setflags(write=False)
        return out

    @functools.cached_property
    def corners_image_px(self) -> np.ndarray:
        """The inner corners where the image shows them (``corners_px`` through the lens's
        distortion; the same array without one)."""
        if not self.k1:
            return self.corners_px
        u, v = _distort(self.k1, self.image_size, self.corners_px[:, 0], self.corners_px[:, 1])
        c = np.column_stack([u, v])
        c.setflags(write=False)
        return c

    def slope_angle_error_deg(self, x_cm, h_cm) -> float:
        """Standard error (deg) of the angle of the segment between two cell-plane points
        that the corners' own uncertainty (``uncertainty_cm``, each coordinate of each
        corner independently) puts into it: a corner off tilts and stretches the cell's
        frame. 0 when the uncertainty is unknown or zero."""
        moved = self._corner_moved_inverses
        if moved is None:
            return 0.0
        (x0, x1), (h0, h1) = np.asarray(x_cm, float).tolist(), np.asarray(h_cm, float).tolist()
        # (compiled: two points through nine small maps, every frame)
        return math.degrees(segment_angle_spread(self.H_cm2px, moved, x0, h0, x1, h1))

    @functools.cached_property
    def _corner_moved_inverses(self) -> np.ndarray | None:
        """px -> cm maps ``(8, 3, 3)`` with one corner coordinate moved by its uncertainty;
        None when the uncertainty is unknown or zero. Computed once per calibration."""
        sig_px = float(self.uncertainty_cm) * self.px_per_cm
        if not (math.isfinite(sig_px) and sig_px > 0):
            return None
        out = []
        for k in range(4):
            for j in range(2):
                c = np.array(self.corners_px, float)
                c[k, j] += sig_px
                out.append(np.linalg.inv(_homography(c, self.cell_w_cm, self.cell_h_cm)))
        inv = np.ascontiguousarray(np.stack(out))
        inv.setflags(write=False)
        return inv

    @functools.cached_property
    def px_per_cm_x(self) -> float:
        """Mean length of the top and bottom edges in px, per cm of cell width."""
        c = self.corners_px
        return float((np.hypot(*(c[1] - c[0])) + np.hypot(*(c[2] - c[3])))
                     / 2 / self.cell_w_cm)

    @functools.cached_property
    def px_per_cm_h(self) -> float:
        """Mean length of the left and right edges in px, per cm of cell height."""
        c = self.corners_px
        return float((np.hypot(*(c[3] - c[0])) + np.hypot(*(c[2] - c[1])))
                     / 2 / self.cell_h_cm)

    @functools.cached_property
    def px_per_cm(self) -> float:
        """Mean of :attr:`px_per_cm_x` and :attr:`px_per_cm_h`."""
        return 0.5 * (self.px_per_cm_x + self.px_per_cm_h)

    def bbox_px(self, margin_px: int = 0, image_shape=None) -> tuple[int, int, int, int]:
        """Integer bounding box ``(u0, v0, u1, v1)`` (end exclusive) of the cell's inner
        outline in the image (:attr:`outline_image_px`: the corners without a lens
        distortion).

        Clipped to ``image_shape`` (rows, cols) when given, else to :attr:`image_size`.
        """
        u_lo, u_hi, v_lo, v_hi = self._extent(self.outline_image_px)
        u0 = int(math.floor(u_lo)) - margin_px
        v0 = int(math.floor(v_lo)) - margin_px
        u1 = int(math.ceil(u_hi)) + 1 + margin_px
        v1 = int(math.ceil(v_hi)) + 1 + margin_px
        if image_shape is not None:
            w, h = image_shape[1], image_shape[0]
        elif self.image_size is not None:
            w, h = self.image_size
        else:
            return u0, v0, u1, v1
        return max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)

    @staticmethod
    def _extent(points) -> tuple[float, float, float, float]:
        """``(u_min, u_max, v_min, v_max)`` of ``(n, 2)`` points (Python floats: every frame
        asks, and four numpy reductions cost more than the loop)."""
        u, v = zip(*points.tolist())
        return min(u), max(u), min(v), max(v)

    def check_image(self, image_shape, source=None) -> None:
        """Raise :class:`CalibrationError` unless the image fits this calibration."""
        name = source or "the image"
        h, w = int(image_shape[0]), int(image_shape[1])
        if self.image_size is not None and (w, h) != tuple(self.image_size):
            raise CalibrationError(
                f"calibration does not fit {name}: it was made for {self.image_size[0]}x"
                f"{self.image_size[1]} px images, this one is {w}x{h} px")
        u_lo, u_hi, v_lo, v_hi = self._extent(self.corners_px)
        if u_hi < 0 or v_hi < 0 or u_lo > w - 1 or v_lo > h - 1:
            raise CalibrationError(f"calibration does not fit {name}: the cell lies outside "
                                   f"the {w}x{h} px image")

    def edge_contrast(self, image, response="auto") -> dict:
        """Backlight inside over frame outside, across the left, right and top edges.

        For each edge, the median of the linear grey just inside (0.3 cm in) over the median
        just outside (0.3 cm out), sampled along its middle 80 %; NaN where the samples
        leave the image or lie within 2 px of each other. The floor edge is left out (a
        pile may cover it). On a calibration that fits the image, at least two are well
        above 1 (the lit cell against its dark frame; a pile against a wall darkens that
        wall's inside).
        """
        from ..io.images import to_linear

        img = np.asarray(image)
        rows, cols = img.shape[:2]
        t = np.linspace(0.1, 0.9, 41)
        d = 0.3
        W, Hc = self.cell_w_cm, self.cell_h_cm
        edges = {"left": (np.zeros_like(t), t * Hc, d, 0.0),
                 "right": (np.full_like(t, W), t * Hc, -d, 0.0),
                 "top": (t * W, np.full_like(t, Hc), 0.0, -d)}
        out = {}
        if d * min(self.px_per_cm_x, self.px_per_cm_h) < 2.0:   # the samples would touch
            return dict.fromkeys(edges, math.nan)
        for name, (x, h, dx, dh) in edges.items():
            vals = []
            for sign in (1.0, -1.0):                    # inside, then outside
                u, v = self.cm_to_px(x + sign * dx, h + sign * dh)
                ui, vi = np.round(u).astype(int), np.round(v).astype(int)
                if ui.min() < 0 or vi.min() < 0 or ui.max() >= cols or vi.max() >= rows:
                    vals = None
                    break
                vals.append(float(np.median(to_linear(img[vi, ui][:, None], response))))
            out[name] = (vals[0] / max(vals[1], 1e-6)) if vals else math.nan
        return out

    def fits_image(self, image, response="auto", source=None) -> None:
        """Raise :class:`CalibrationError` when the cell's edges are not where this
        calibration puts them in ``image`` (corners from another image size or another
        camera position): at least two of the left, right and top edges must show the lit
        cell against a darker frame (:meth:`edge_contrast` above 1.3); edges that cannot be
        sampled give no verdict."""
        self.check_image(np.shape(image), source)
        ratios = self.edge_contrast(image, response)
        known = {k: r for k, r in ratios.items() if math.isfinite(r)}
        bad = [k for k, r in known.items() if r < 1.3]
        if len(known) >= 2 and len(known) - len(bad) < 2:
            shown = ", ".join(f"{k} {known[k]:.2f}" for k in known)
            raise CalibrationError(
                f"the calibration does not fit {source or 'the image'}: the cell's edges are "
                f"not where its corners put them (inside/outside brightness {shown}; above "
                "1.3 expected): corners from an image of another size, or the camera moved")

    # ---------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        """Plain-JSON representation (NaN written as null)."""
        def num(v):
            return None if not math.isfinite(v) else float(v)
        return {"corners_px": self.corners_px.tolist(), "cell_w_cm": self.cell_w_cm,
                "cell_h_cm": self.cell_h_cm,
                "image_size": None if self.image_size is None else list(self.image_size),
                "H_cm2px": self.H_cm2px.tolist(), "method": self.method,
                "version": self.version, "uncertainty_cm": num(self.uncertainty_cm),
                "residual_px": num(self.residual_px), "bow_px": num(self.bow_px),
                "k1": self.k1, "bow_after_px": num(self.bow_after_px),
                "source": self.source,
                "response": self.response,
                "px_per_cm_x": self.px_per_cm_x, "px_per_cm_h": self.px_per_cm_h}

    @classmethod
    def from_dict(cls, d: dict) -> Calibration:
        """Inverse of :meth:`to_dict`; derived keys (px_per_cm_*) are ignored."""
        names = {f.name for f in dataclasses.fields(cls)}
        missing = {"corners_px", "cell_w_cm", "cell_h_cm"} - set(d)
        if missing:
            raise ValueError(f"calibration data lacks {sorted(missing)}")
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("uncertainty_cm", "residual_px", "bow_px", "bow_after_px"):
            if kw.get(k) is None:
                kw[k] = math.nan
        if kw.get("k1") is None:
            kw["k1"] = 0.0
        if kw.get("image_size") is not None:
            kw["image_size"] = tuple(kw["image_size"])
        return cls(**kw)

    def to_json(self, path=None) -> str:
        """JSON text; also written to ``path`` when given."""
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            atomic_write_text(path, text)
        return text

    @classmethod
    def from_json(cls, path) -> Calibration:
        """Load from a JSON file (or JSON text); :class:`CalibrationError` if unusable."""
        s = str(path)
        try:
            text = s if s.lstrip().startswith("{") else Path(s).read_text()
            return cls.from_dict(json.loads(text))
        except (OSError, ValueError, TypeError, KeyError) as exc:
            raise CalibrationError(f"cannot read calibration {s}: {exc}") from None


# ----------------------------------------------------------------------------- manual

def _ordered_size(corners, cell_size_cm, size_order):
    w_cm, h_cm = (float(v) for v in cell_size_cm)
    if not (w_cm > 0 and h_cm > 0):
        raise ValueError(f"cell_size_cm must be two positive numbers, got {cell_size_cm!r}")
    if size_order == "given":
        return w_cm, h_cm
    if size_order != "longer":
        raise ValueError(f"size_order must be 'longer' or 'given', got {size_order!r}")
    c = np.asarray(corners, float)
    wide = (np.hypot(*(c[1] - c[0])) + np.hypot(*(c[2] - c[3]))) / 2
    tall = (np.hypot(*(c[3] - c[0])) + np.hypot(*(c[2] - c[1]))) / 2
    lo, hi = sorted((w_cm, h_cm))
    return (hi, lo) if wide >= tall else (lo, hi)


def from_corners(corners_px, cell_size_cm=(45.0, 22.0), image_size=None, *,
                 size_order="longer", uncertainty_px=math.nan, source=None) -> Calibration:
    """Calibration from four inner corners given in px, ordered TL, TR, BR, BL.

    Parameters
    ----------
    corners_px : array-like (4, 2)
        ``(u, v)`` of the inner corners.
    cell_size_cm : (float, float)
        Inner size of the cell. With ``size_order="longer"`` the longer of the two goes to
        the longer side of the quadrilateral; ``"given"`` takes it as (width, height).
    image_size : (width, height) or None
    uncertainty_px : float
        Uncertainty of the clicked corners (px), if known; converted to cm.
    """
    c = np.asarray(corners_px, dtype=float)
    if c.shape != (4, 2):
        raise ValueError(f"corners_px must have shape (4, 2), got {c.shape}")
    w_cm, h_cm = _ordered_size(c, cell_size_cm, size_order)
    cal = Calibration(c, w_cm, h_cm, image_size=image_size, method="corners", source=source)
    if math.isfinite(uncertainty_px):
        cal = dataclasses.replace(cal, uncertainty_cm=uncertainty_px / cal.px_per_cm,
                                  H_cm2px=cal.H_cm2px)
    return cal


def from_scale(px_per_cm, floor_v_px, left_wall_u_px, *, cell_size_cm=(45.0, 22.0),
               image_size=None, px_per_cm_h=None, source=None) -> Calibration:
    """Calibration from a plain scale with the floor line and the left wall.

    The image is taken as square to the cell (no rotation or perspective): ``x_cm =
    (u - left_wall_u_px) / px_per_cm``, ``h_cm = (floor_v_px - v) / px_per_cm_h``.
    ``cell_size_cm`` is (width, height) as given.
    """
    s = float(px_per_cm)
    sh = s if px_per_cm_h is None else float(px_per_cm_h)
    if not (s > 0 and math.isfinite(s)):
        raise ValueError(f"px_per_cm must be positive, got {px_per_cm!r}")
    if not (sh > 0 and math.isfinite(sh)):
        raise ValueError(f"px_per_cm_h must be positive, got {px_per_cm_h!r}")
    u0, v0 = float(left_wall_u_px), float(floor_v_px)
    if not (math.isfinite(u0) and math.isfinite(v0)):
        raise ValueError("floor_v_px and left_wall_u_px must be finite numbers")
    w_cm, h_cm = (float(v) for v in cell_size_cm)
    H = np.array([[s, 0.0, u0], [0.0, -sh, v0], [0.0, 0.0, 1.0]])
    corners = np.array(_apply_h(H, *_cell_points(w_cm, h_cm).T)).T
    return Calibration(corners, w_cm, h_cm, image_size=image_size, H_cm2px=H,
                       method="scale", source=source)


# ----------------------------------------------------------------------------- automatic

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
#: the found quadrilateral's aspect (in cm, from its px/cm along and across) may differ
#: from the cell's by this factor at most
ASPECT_TOLERANCE = 1.07


def _fail(source, what):
    name = source or "the image"
    raise CalibrationError(f"no backlit cell found in {name}: {what}")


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


#: an edge bow (px) left above this (not straightened, or not by the lens model) is flagged
#: on every frame: at 1280x720 a radial distortion of 0.5 % of the half-diagonal at the
#: image's corners bows the edges by 0.7 px and puts v 2 % off (z about 5) uncorrected
BOW_FLAG_PX = 0.3
#: edges bowing more than this (px) are straightened: the lens's radial distortion is
#: estimated from them (``Calibration.k1``); undistorted renders stay below 0.15 px
BOW_CORRECT_PX = 0.15
#: the range of k1 the correction was checked on (renders at 960x540-1920x1080: v within
#: 0.5 %, corners within 0.4 px); frames calibrated outside it are flagged
K1_TESTED = (-0.05, 0.10)
#: a bow counts when it exceeds this many of its standard errors (the edge points' errors
#: are correlated along the edge, which the plain least-squares error does not see)
BOW_SIGNIFICANCE = 6.0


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


def find_cell(image, *, cell_size_cm=(45.0, 22.0), source=None, response="auto",
              size_order="longer") -> Calibration:
    """Find the backlit cell's four inner corners and calibrate px -> cm.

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
                      "from_corners)")
    M = lab == k
    inside = float(np.median(small[M]))
    ring = cv2.dilate(M.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    ring &= ~M & (bright == 0)
    outside = float(np.median(small[ring])) if ring.any() else 0.0
    if not inside > 1.5 * outside:
        _fail(source, f"the bright region is only {inside / max(outside, 1e-6):.1f} times "
                      "brighter than its surroundings")

    # --- coarse edges from the bright region (small-image pixel indices)
    rng = np.random.default_rng(0)
    has_r = M.any(axis=1)
    has_c = M.any(axis=0)
    rr = np.flatnonzero(has_r)
    cc = np.flatnonzero(has_c)
    first_c = np.argmax(M[rr], axis=1)
    last_c = sw - 1 - np.argmax(M[rr, ::-1], axis=1)
    first_r = np.argmax(M[:, cc], axis=0)
    last_r = sh - 1 - np.argmax(M[::-1, cc], axis=0)
    sides = {  # name: (t, s, vertical?)
        "left": (rr, first_c - 0.5, True), "right": (rr, last_c + 0.5, True),
        "top": (cc, first_r - 0.5, False), "bottom": (cc, last_r + 0.5, False)}
    coarse = {}
    for name, (t, s, _vert) in sides.items():
        res = _ransac_line(t.astype(float), s.astype(float), 0.2, 1.5, rng)
        if res is None or res[2].sum() < 10:
            _fail(source, f"the {name} inner edge of the cell is not visible")
        coarse[name] = res[:2]

    # --- refine each edge at full resolution (full-res coordinates)
    half = 2 * f + 6
    lines = {}
    stats_fit = {}
    bows: dict = {}              # edge -> (sagitta, stderr) px
    kept: dict = {}              # edge -> the line's points (mask)
    edge_pts: dict = {}          # edge -> (t, s, span, min_extent), image px

    def fit_edge(name, tt, ss, cover, span, min_extent):
        """The edge's line ``s = a + b t`` (for the floor under a thin tail with its
        lift) into ``lines``, ``stats_fit``, ``bows`` and ``kept``."""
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
                    # uncertain (on renders the corner's remaining error is up to ~5 %
                    # of its move)
                    move = (a_p + b_p * t0) - (a2 + b2 * t0)
                    return var_lift(t0) + (LIFT_MODEL_ERROR * move) ** 2
        if keep.sum() < 20 or (tt[keep].max() - tt[keep].min()) < min_extent:
            _fail(source, f"too little of the {name} inner edge is visible")
        if not (name == "bottom" and cover is not None):
            # (a floor edge lifted by a thin tail is not straight either: left out)
            bows[name] = _bow(tt[keep], ss[keep])
        lines[name] = (a2, b2)
        stats_fit[name] = (var_at, rms)
        kept[name] = keep

    def to_full(p):
        return (p + 0.5) * f - 0.5

    cover = None                 # t range where the pile covers the floor edge
    for name, (a, b) in coarse.items():
        vert = name in ("left", "right")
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
        # keep away from where something covers the edge (the pile against the wall, the
        # funnel): the edge is not clean next to it
        m = 4 * f + 4
        bad = (~good).astype(np.uint8)
        if bad.any():
            clean = np.convolve(bad, np.ones(2 * m + 1, np.uint8), mode="same") == 0
            if name == "bottom":
                # beyond the pile's visible foot its tail thins out over centimetres; a
                # layer a fraction of a pixel thick still lifts the edge and tilts the
                # floor line, so keep TAIL_MARGINS_CM away: the first margin that leaves a
                # fifth of the floor, else the first that leaves MIN_FLOOR_FRACTION of it
                # (a shorter baseline, whose larger error the uncertainty shows, rather
                # than the tail's points); else the floor is too covered to be found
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
                if pick is None:
                    _fail(source, f"the pile covers nearly all of the floor edge (less than "
                                  f"{MIN_FLOOR_FRACTION:.0%} of it is clear of the pile's "
                                  f"tail by {min(TAIL_MARGINS_CM):g} cm): calibrate on a "
                                  "frame with a smaller pile, or give the corners")
                clean = pick
                run = _longest_run(bad, bridge=int(round(2.0 * span / max(cell_size_cm))))
                if run is not None:
                    cover = (float(t_full[run[0]]), float(t_full[run[1]]))
            good &= clean
        if good.sum() < 20:
            _fail(source, f"the {name} inner edge of the cell shows no clean dark-to-bright "
                          "step")
        tt, ss = t_full[good].astype(float), s_edge[good]
        edge_pts[name] = (tt, ss, span, min_extent)
        fit_edge(name, tt, ss, cover, span, min_extent)

    # the lens: straight edges that bow (radial distortion) are straightened, and the lines
    # refitted on the undistorted points
    k1, bow_found, bow_after = 0.0, _max_bow(bows), math.nan
    if bow_found > BOW_CORRECT_PX:
        bowed = tuple(bows)
        k1 = _estimate_k1(edge_pts, kept, bowed, (cols, rows))
        if k1:
            first = (dict(lines), dict(stats_fit), dict(bows), dict(kept))

            def straighten(k1):
                for name, (tt, ss, span_e, min_ext) in edge_pts.items():
                    vert = name in ("left", "right")
                    t2, s2 = _undistorted_edge(k1, (cols, rows), tt, ss, vert)
                    cov2 = None
                    if name == "bottom" and cover is not None:
                        a_b, b_b = first[0]["bottom"]
                        ct = np.array(cover, dtype=float)
                        cov2 = tuple(_undistorted_edge(k1, (cols, rows), ct,
                                                       a_b + b_b * ct, False)[0].tolist())
                    fit_edge(name, t2, s2, cov2, span_e, min_ext)

            straighten(k1)
            # the first estimate saw only the points a straight line through the bowed
            # edge kept (its 3-sigma trimming drops the bow's ends: k1 2-3 % low at a bow
            # of 3 px); once straightened, the trimming keeps them: estimated again
            k1_again = _estimate_k1(edge_pts, kept, bowed, (cols, rows))
            if k1_again:
                k1 = k1_again
                straighten(k1)
            bow_after = _max_bow(bows)
            if not bow_after < 0.5 * bow_found:    # not the lens: keep the straight lines
                lines, stats_fit, bows, kept = (dict(d) for d in first)
                k1, bow_after = 0.0, math.nan

    tl = _intersect(lines["left"], lines["top"], True)
    tr = _intersect(lines["right"], lines["top"], True)
    br = _intersect(lines["right"], lines["bottom"], True)
    bl = _intersect(lines["left"], lines["bottom"], True)
    corners = np.array([tl, tr, br, bl])
    try:
        w_cm, h_cm = _ordered_size(corners, cell_size_cm, size_order)
        cal = Calibration(corners, w_cm, h_cm, image_size=(cols, rows), method="auto",
                          source=None if source is None else str(source))
    except ValueError as exc:
        _fail(source, f"the edges do not form a cell ({exc})")
    aspect_img = cal.px_per_cm_x * cal.cell_w_cm / (cal.px_per_cm_h * cal.cell_h_cm)
    aspect_cell = cal.cell_w_cm / cal.cell_h_cm
    # square pixels: the cell's two scales agree within ~1 % even under strong keystone;
    # the frame's outer edge (a translucent or overexposed frame) is off by ~10 %
    if not 1 / ASPECT_TOLERANCE < aspect_img / aspect_cell < ASPECT_TOLERANCE:
        _fail(source, f"the bright quadrilateral has aspect {aspect_img:.2f}, but the cell is "
                      f"{cal.cell_w_cm:g} x {cal.cell_h_cm:g} cm ({aspect_cell:.2f}): a pile "
                      "hiding the floor edge, a frame nearly as bright as the backlight, or "
                      "another cell size (pass cell_size_cm); "
                      "calibrate on a frame with a smaller pile, or give the corners")
    # statistical uncertainty of each corner from the two lines through it
    sig_c = []
    pairs = {0: ("left", "top"), 1: ("right", "top"), 2: ("right", "bottom"),
             3: ("left", "bottom")}
    for i, (l1, l2) in pairs.items():
        var = 0.0
        for ln in (l1, l2):
            t0 = corners[i][1] if ln in ("left", "right") else corners[i][0]
            var += stats_fit[ln][0](t0)
        sig_c.append(math.sqrt(var))
    rms_all = float(np.sqrt(np.mean([stats_fit[k][1] ** 2 for k in stats_fit])))
    return dataclasses.replace(cal, uncertainty_cm=max(sig_c) / cal.px_per_cm,
                               residual_px=rms_all, bow_px=bow_found, k1=k1,
                               bow_after_px=bow_after, H_cm2px=cal.H_cm2px,
                               response=str(response))


def _intersect(vline, hline, _unused=True):
    """Intersection of ``u = a + b v`` (vline) and ``v = c + d u`` (hline) -> (u, v)."""
    a, b = vline
    c, d = hline
    u = (a + b * c) / (1 - b * d)
    return float(u), float(c + d * u)
