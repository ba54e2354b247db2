"""The calibration: the map between image pixels and cell-plane centimetres.

Conventions (``docs/conventions.rst``): the centre of pixel (row i, col j) is at
``(u=j, v=i)``; cell-plane ``x_cm`` runs from the inner left wall to the right, ``h_cm`` up
from the inner floor; corners are always ordered TL, TR, BR, BL, i.e. the cell-plane points
``(0, H), (W, H), (W, 0), (0, 0)``.

:class:`Calibration` holds the four inner corners, the homography from the cell plane to the
(undistorted) image, and the lens's radial distortion ``k1``; :func:`from_corners` and
:func:`from_scale` make one by hand, :func:`pilevision.calibrate.detect.find_cell` finds the
cell in an image. :func:`apply_h` maps points through a homography.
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
from .._version import __version__
from ..errors import CalibrationError
from ._kernels import apply_homography, segment_angle_spread

__all__ = ["Calibration", "apply_h", "from_corners", "from_scale"]

_METHODS = ("auto", "corners", "scale", "board")


def apply_h(H, x, y):
    """Points ``(x, y)`` (arrays of one shape, or scalars) through the 3x3 homography
    ``H``: ``((a x + b y + c) / w, (d x + e y + f) / w)`` with ``w = g x + h y + i``.

    With a float64 ``H`` (every calibration's) the points are computed in float64, long
    1-D arrays (a profile's columns) in one compiled pass
    (:func:`pilevision.calibrate._kernels.apply_homography`: the same operations in the
    same order, the same floats). A float32 ``H`` keeps float32 points float32 (the
    synthetic renders map whole pixel grids that way).
    """
    if H.dtype != np.float32:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.ndim == 1 and x.shape == y.shape and x.size >= 64:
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



def _cv_lens(camera_matrix, dist_coeffs):
    fx, fy = camera_matrix[0, 0], camera_matrix[1, 1]
    cx, cy = camera_matrix[0, 2], camera_matrix[1, 2]
    k1, k2, p1, p2, k3 = dist_coeffs.tolist()
    return float(fx), float(fy), float(cx), float(cy), k1, k2, p1, p2, k3


def _cv_distort(camera_matrix, dist_coeffs, u, v):
    """Undistorted (pinhole) px -> image px through OpenCV's lens model (``k1, k2, p1, p2,
    k3`` of ``cv2.calibrateCamera``: radial and tangential terms in coordinates
    normalised by the focal length, about the principal point)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = _cv_lens(camera_matrix, dist_coeffs)
    x = (np.asarray(u, dtype=float) - cx) / fx
    y = (np.asarray(v, dtype=float) - cy) / fy
    r2 = x * x + y * y
    g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return cx + fx * xd, cy + fy * yd


def _cv_undistort(camera_matrix, dist_coeffs, u, v):
    """Image px -> undistorted px: :func:`_cv_distort` inverted by fixed-point iteration
    (as ``cv2.undistortPoints`` does, run to convergence: 1e-15 in normalised
    coordinates)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = _cv_lens(camera_matrix, dist_coeffs)
    xd = (np.asarray(u, dtype=float) - cx) / fx
    yd = (np.asarray(v, dtype=float) - cy) / fy
    x, y = xd, yd
    for _ in range(50):
        r2 = x * x + y * y
        g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        nx = (xd - 2.0 * p1 * x * y - p2 * (r2 + 2.0 * x * x)) / g
        ny = (yd - p1 * (r2 + 2.0 * y * y) - 2.0 * p2 * x * y) / g
        done = np.max(np.abs(nx - x), initial=0.0) < 1e-15 and \
            np.max(np.abs(ny - y), initial=0.0) < 1e-15
        x, y = nx, ny
        if done:
            break
    return cx + fx * x, cy + fy * y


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
    method : {"auto", "corners", "scale", "board"}
        How it was obtained (:func:`find_cell`, :func:`from_corners`, :func:`from_scale`,
        :func:`pilevision.calibrate.board.from_board`).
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
    camera_matrix : ndarray (3, 3) or None
        The lens as OpenCV models it, with ``dist_coeffs`` (a calibration from a printed
        board, :func:`pilevision.calibrate.board.from_board`): ``fx, fy, cx, cy`` (no skew).
        ``corners_px`` and ``H_cm2px`` are in undistorted pixels then, as with ``k1``
        (which must be 0). None: no OpenCV lens.
    dist_coeffs : ndarray (5,) or None
        OpenCV's ``k1, k2, p1, p2, k3`` (fewer are padded with zeros), with
        ``camera_matrix``.
    corners_err_px : ndarray (4, 2) or None
        1-sigma uncertainty of each corner's u and v (px, TL, TR, BR, BL); None: each
        coordinate ``uncertainty_cm`` (converted) where that is known.
    corners_inferred : tuple of 4 bool
        Which corners were inferred rather than seen: bottom corners the pile hides, placed
        from the walls, the top edge and the cell's size
        (:mod:`pilevision.calibrate.hidden`).
    source : str or None
        The image the calibration was made from.
    response : str or None
        The camera tone curve undone when the edges were located (``find_cell``); None for
        manual calibrations. A frame analysed with another response is flagged.
    exclusions : tuple of (x0, y0, x1, y1)
        Regions of the image (px rectangles, :mod:`pilevision.profile.exclude`) every
        frame measured with this calibration ignores: a burned-in timestamp, letterbox
        bands, a label (``calibrate --exclude/--mask``, or the ``--pick`` page's
        ``exclude_px``).
    funnel_outlet : tuple (x_cm, h_cm, h_err_cm) or None
        The funnel's outlet found once for the frames this calibration serves
        (:func:`pilevision.pipeline.with_outlet` on the image it was made from, or a
        source's first frame in a batch), which they reuse instead of looking again; all
        three NaN when it was looked for and not seen (the frames take the top edge,
        flag ``outlet_assumed``). None: not looked for, each frame looks.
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
    camera_matrix: np.ndarray | None = None
    dist_coeffs: np.ndarray | None = None
    exclusions: tuple = ()
    corners_err_px: np.ndarray | None = None
    corners_inferred: tuple = (False, False, False, False)
    funnel_outlet: tuple | None = None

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
        from ..profile.exclude import check_rects  # (the exclusions: x0 < x1, y0 < y1)
        object.__setattr__(self, "exclusions", check_rects(self.exclusions, "exclusions"))
        self._check_cv_lens()
        if self.corners_err_px is not None:
            e = np.array(self.corners_err_px, dtype=float)
            if e.shape != (4, 2) or not np.all(np.isfinite(e)) or np.any(e < 0):
                raise ValueError(f"corners_err_px must be a finite, non-negative (4, 2) "
                                 f"array, got {e.tolist()}")
            e.setflags(write=False)
            object.__setattr__(self, "corners_err_px", e)
        inf = tuple(bool(x) for x in self.corners_inferred)
        if len(inf) != 4:
            raise ValueError(f"corners_inferred must be 4 booleans, got {inf}")
        object.__setattr__(self, "corners_inferred", inf)
        if self.funnel_outlet is not None:
            o = tuple(math.nan if v is None else float(v) for v in self.funnel_outlet)
            if len(o) != 3:
                raise ValueError(f"funnel_outlet must be (x_cm, h_cm, h_err_cm), got {o}")
            object.__setattr__(self, "funnel_outlet", o)

    def _check_cv_lens(self):
        """``camera_matrix`` and ``dist_coeffs`` validated and stored read-only."""
        K, d = self.camera_matrix, self.dist_coeffs
        if K is None and d is None:
            return
        if K is None or d is None:
            raise ValueError("camera_matrix and dist_coeffs go together: one is None")
        K = np.array(K, dtype=float)
        d = np.array(d, dtype=float).ravel()
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 1] != 0 or \
                not (K[0, 0] > 0 and K[1, 1] > 0) or K[2].tolist() != [0.0, 0.0, 1.0]:
            raise ValueError(f"camera_matrix must be a finite 3x3 [[fx, 0, cx], [0, fy, cy], "
                             f"[0, 0, 1]] with fx, fy > 0, got {K.tolist()}")
        if d.size > 5 or not np.all(np.isfinite(d)):
            raise ValueError(f"dist_coeffs must be up to 5 finite numbers (k1, k2, p1, p2, "
                             f"k3), got {d.tolist()}")
        if self.k1:
            raise ValueError("k1 must be 0 with an OpenCV lens (camera_matrix, dist_coeffs)")
        d = np.concatenate([d, np.zeros(5 - d.size)])
        K.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "dist_coeffs", d)

    # ---------------------------------------------------------------- mapping
    def px_to_cm(self, u, v):
        """Pixel ``(u, v)`` -> cell-plane ``(x_cm, h_cm)`` (arrays broadcast)."""
        if self.k1:
            u, v = _undistort(self.k1, self.image_size, u, v)
        elif self.camera_matrix is not None:
            u, v = _cv_undistort(self.camera_matrix, self.dist_coeffs, u, v)
        return apply_h(self._H_px2cm, u, v)

    def cm_to_px(self, x, h):
        """Cell-plane ``(x_cm, h_cm)`` -> pixel ``(u, v)`` (arrays broadcast)."""
        u, v = apply_h(self.H_cm2px, x, h)
        if self.k1:
            u, v = _distort(self.k1, self.image_size, u, v)
        elif self.camera_matrix is not None:
            u, v = _cv_distort(self.camera_matrix, self.dist_coeffs, u, v)
        return u, v

    @property
    def has_lens(self) -> bool:
        """True when the image shows the cell through a lens distortion (``k1`` or an
        OpenCV lens): its straight edges bow in the image then."""
        return bool(self.k1) or self.camera_matrix is not None

    @functools.cached_property
    def outline_image_px(self) -> np.ndarray:
        """The cell's inner outline where the image shows it, ``(4 n, 2)`` px, TL -> TR ->
        BR -> BL: the four corners without a lens distortion, else 64 points along each
        edge (its edges bow then)."""
        if not self.has_lens:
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
        if not self.has_lens:
            return self.corners_px
        cu, cv_ = self.corners_px[:, 0], self.corners_px[:, 1]
        u, v = _distort(self.k1, self.image_size, cu, cv_) if self.k1 else \
            _cv_distort(self.camera_matrix, self.dist_coeffs, cu, cv_)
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

    def corner_height_deltas_cm(self, x_cm, h_cm) -> np.ndarray:
        """How the heights of cell-plane points move when each corner coordinate moves by
        its 1-sigma (the maps of :meth:`slope_angle_error_deg`): ``(8, n)`` cm, one row
        per corner coordinate (zeros when the uncertainty is unknown). The root sum of
        squares of a row's combination is the 1-sigma of that combination of heights
        (a height: one column; a difference of heights: the difference of two)."""
        x = np.atleast_1d(np.asarray(x_cm, float))
        h = np.atleast_1d(np.asarray(h_cm, float))
        moved = self._corner_moved_inverses
        if moved is None:
            return np.zeros((8, x.size))
        u, v = apply_h(self.H_cm2px, x, h)
        return np.stack([apply_h(inv, u, v)[1] - h for inv in moved])

    @functools.cached_property
    def _corner_moved_inverses(self) -> np.ndarray | None:
        """px -> cm maps ``(8, 3, 3)`` with one corner coordinate moved by its uncertainty
        (each by ``uncertainty_cm``, converted; inferred corners by their own
        ``corners_err_px``, which is larger); None when the uncertainty is unknown or zero.
        Computed once per calibration."""
        seen = [not i for i in self.corners_inferred]
        err = None
        if self.corners_err_px is not None and not all(seen):
            e = self.corners_err_px
            sig_seen = float(np.hypot(e[seen, 0], e[seen, 1]).max()) if any(seen) else 0.0
            err = np.where(np.array(seen)[:, None], sig_seen, e)
        else:
            sig_px = float(self.uncertainty_cm) * self.px_per_cm
            if math.isfinite(sig_px) and sig_px > 0:
                err = np.full((4, 2), sig_px)
        if err is None or not np.any(err > 0):
            return None
        out = []
        for k in range(4):
            for j in range(2):
                c = np.array(self.corners_px, float)
                c[k, j] += err[k, j]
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
        d = {"corners_px": self.corners_px.tolist(), "cell_w_cm": self.cell_w_cm,
             "cell_h_cm": self.cell_h_cm,
             "image_size": None if self.image_size is None else list(self.image_size),
             "H_cm2px": self.H_cm2px.tolist(), "method": self.method,
             "version": self.version, "uncertainty_cm": num(self.uncertainty_cm),
             "residual_px": num(self.residual_px), "bow_px": num(self.bow_px),
             "k1": self.k1, "bow_after_px": num(self.bow_after_px),
             "source": self.source,
             "response": self.response,
             "px_per_cm_x": self.px_per_cm_x, "px_per_cm_h": self.px_per_cm_h}
        d["corners_err_px"] = (None if self.corners_err_px is None
                               else self.corners_err_px.tolist())
        d["corners_inferred"] = list(self.corners_inferred)
        if self.camera_matrix is not None:     # (only then: other calibrations unchanged)
            d["camera_matrix"] = self.camera_matrix.tolist()
            d["dist_coeffs"] = self.dist_coeffs.tolist()
        if self.exclusions:
            d["exclusions"] = [list(r) for r in self.exclusions]
        if self.funnel_outlet is not None:     # (only when looked for)
            d["funnel_outlet"] = dict(zip(("x_cm", "h_cm", "h_err_cm"),
                                          map(num, self.funnel_outlet)))
        return d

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
        if kw.get("corners_inferred") is None:
            kw.pop("corners_inferred", None)
        if kw.get("image_size") is not None:
            kw["image_size"] = tuple(kw["image_size"])
        if isinstance(kw.get("funnel_outlet"), dict):
            o = kw["funnel_outlet"]
            kw["funnel_outlet"] = tuple(o.get(k) for k in ("x_cm", "h_cm", "h_err_cm"))
        if "exclusions" not in kw and d.get("exclude_px"):   # a --pick page's JSON
            kw["exclusions"] = d["exclude_px"]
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
    corners = np.array(apply_h(H, *_cell_points(w_cm, h_cm).T)).T
    return Calibration(corners, w_cm, h_cm, image_size=image_size, H_cm2px=H,
                       method="scale", source=source)



def __getattr__(name):
    # find_cell lives in .detect (which needs Calibration first); importing it from here
    # goes on working without a circular import
    if name == "find_cell":
        from .detect import find_cell
        return find_cell
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
