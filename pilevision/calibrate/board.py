"""Calibration from a printed chessboard photographed in the cell plane: :func:`from_board`.

Where the cell's own edges cannot be found (no backlight, a frame as bright as the
interior) or the lens distorts more than the edges' bow can tell, a chessboard held flat
against the cell's front wall gives the map from pixels to the cell plane and the lens.

The board's frame
-----------------
The cm of the resulting :class:`~pilevision.calibrate.Calibration` are the board plane's:
the origin is the board's first inner corner, taken as the bottom-left one as the image
shows it; ``x_cm`` runs along the board's rows of corners (COLS of them, to the right),
``h_cm`` up along its columns (ROWS of them), in the board's printed squares
(``SQUARE_CM``). ``origin_cm`` says where that corner lies in the cell plane (e.g. a board
standing on the floor against the left wall, its first inner corner one square up and one
square in: ``origin_cm=(SQUARE_CM, SQUARE_CM)``); with the default ``(0, 0)`` the cell's
inner bottom-left corner is taken to be the board's first inner corner. The calibration's
cell is the rectangle of ``cell_size_cm`` (width, height) from the cell-plane origin.

Reuse: save it (``Calibration.to_json``, the CLI's calibrate output) from the board's
photograph and pass it with ``--calibration`` for the experiment's frames, taken with the
same camera at the same position and zoom (the lens and the homography belong to both).
The lens is stored as OpenCV's camera matrix and distortion coefficients
(``Calibration.camera_matrix``, ``dist_coeffs``) and used in ``px_to_cm``/``cm_to_px``.

The fit
-------
``cv2.findChessboardCornersSB`` finds the inner corners (sub-pixel); a single-view
``cv2.calibrateCamera`` gives the lens with what one view cannot determine fixed (the
principal point at the image's centre, square pixels, no tangential distortion, only
``k1, k2``); the homography from the board plane to the undistorted image and ``k1, k2``
are then refined together on the corners (an 8-parameter homography: a camera model whose
pose cannot represent every plane-to-image map leaves none of its misfit to the lens).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import CalibrationError
from .calibration import Calibration, _cell_points, _cv_distort, _cv_undistort, apply_h

__all__ = ["BoardSpec", "BoardSpecError", "from_board", "parse_board_spec"]

_SPEC = re.compile(r"^\s*chessboard\s*:\s*(\d+)\s*[xX]\s*(\d+)\s*:\s*([0-9.eE+-]+)\s*(cm)?\s*$")


class BoardSpecError(CalibrationError, ValueError):
    """A board specification (``--board``) that cannot be parsed."""


@dataclass(frozen=True)
class BoardSpec:
    """A chessboard: ``cols`` x ``rows`` inner corners (as OpenCV counts them), squares of
    ``square_cm``."""

    cols: int
    rows: int
    square_cm: float

    def object_points_cm(self) -> np.ndarray:
        """The inner corners' board-plane ``(x_cm, h_cm)``, row by row from the first
        (x fastest), ``(rows * cols, 2)``."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.column_stack([j.ravel(), i.ravel()]).astype(float) * self.square_cm


def parse_board_spec(spec) -> BoardSpec:
    """``"chessboard:COLSxROWS:SQUARE_CM"`` (inner corners, e.g. ``chessboard:9x6:2.5``) ->
    :class:`BoardSpec`; :class:`BoardSpecError` (a ValueError) naming ``--board`` and what
    is wrong."""
    if isinstance(spec, BoardSpec):
        return spec
    m = _SPEC.match(str(spec))
    if not m:
        raise BoardSpecError(f"--board {spec!r}: expected chessboard:COLSxROWS:SQUARE_CM "
                             "(inner corners and the square's side in cm, e.g. "
                             "chessboard:9x6:2.5)")
    cols, rows = int(m.group(1)), int(m.group(2))
    try:
        square = float(m.group(3))
    except ValueError:
        square = math.nan
    if cols < 3 or rows < 3:
        raise BoardSpecError(f"--board {spec!r}: a chessboard needs at least 3x3 inner "
                             f"corners, got {cols}x{rows}")
    if not (square > 0 and math.isfinite(square)):
        raise BoardSpecError(f"--board {spec!r}: the square's side must be a positive "
                             f"number of cm, got {m.group(3)!r}")
    return BoardSpec(cols, rows, square)


def from_board(image, spec, *, cell_size_cm=(45.0, 22.0), origin_cm=(0.0, 0.0),
               source=None, lens=True) -> Calibration:
    """Calibrate from a chessboard photographed in the cell plane.

    Parameters
    ----------
    image : ndarray
        Grey or RGB, uint8/uint16/float.
    spec : str or BoardSpec
        ``"chessboard:COLSxROWS:SQUARE_CM"``: inner corners (as OpenCV counts them) and the
        side of a square in cm.
    cell_size_cm : (float, float)
        The cell's inner (width, height): the calibration's cell from the cell-plane
        origin.
    origin_cm : (float, float)
        Cell-plane position of the board's first inner corner (see the module's text).
    source : str, optional
        File name, for messages and the calibration's record.
    lens : bool
        Fit the lens's radial distortion (``k1, k2``); False: a pinhole (homography only).

    Returns
    -------
    Calibration
        ``method="board"``, the lens in ``camera_matrix``/``dist_coeffs``, ``residual_px``
        the RMS reprojection error of the corners, ``uncertainty_cm`` the cell corners'
        1-sigma from the fit.

    Raises
    ------
    BoardSpecError
        ``spec`` cannot be parsed.
    CalibrationError
        The board is not found in the image, or the fit fails.
    """
    board = parse_board_spec(spec)
    grey = _grey8(image)
    rows, cols = grey.shape
    name = source or "the image"
    found, pts = cv2.findChessboardCornersSB(
        grey, (board.cols, board.rows),
        flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    if not found or pts is None or len(pts) != board.cols * board.rows:
        raise CalibrationError(f"--board chessboard:{board.cols}x{board.rows}: no such board "
                               f"found in {name} (count the inner corners, where four "
                               "squares meet; the whole board must be in the picture)")
    img_px = _oriented(pts.reshape(board.rows, board.cols, 2).astype(float)).reshape(-1, 2)
    obj_cm = board.object_points_cm()
    K, dist, H, fit = _fit(obj_cm, img_px, (cols, rows), lens, name)
    # the cell's frame: board coordinates shifted by the board origin's cell position
    ox, oh = (float(v) for v in origin_cm)
    H_cell = H @ np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oh], [0.0, 0.0, 1.0]])
    H_cell = H_cell / H_cell[2, 2]
    w_cm, h_cm = (float(v) for v in cell_size_cm)
    if not (w_cm > 0 and h_cm > 0):
        raise ValueError(f"cell_size_cm must be two positive numbers, got {cell_size_cm!r}")
    corners = np.column_stack(apply_h(H_cell, *_cell_points(w_cm, h_cm).T))
    resid = _residuals(obj_cm, img_px, H, K, dist)
    rms = float(np.sqrt(np.mean(resid ** 2)))
    try:
        cal = Calibration(corners, w_cm, h_cm, image_size=(cols, rows), H_cm2px=H_cell,
                          method="board", residual_px=rms, camera_matrix=K,
                          dist_coeffs=dist, source=None if source is None else str(source))
    except ValueError as exc:
        raise CalibrationError(f"--board: the board in {name} does not give a cell "
                               f"({exc}); is origin_cm right?") from None
    sig_cm = _corner_sigma_cm(fit, cal, K, dist[:2] if lens else None)
    return dataclasses.replace(cal, uncertainty_cm=sig_cm, H_cm2px=cal.H_cm2px)


def _grey8(image) -> np.ndarray:
    """The image as 8-bit grey (for the corner detector)."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = img[..., :3].astype(np.float32) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    elif img.ndim != 2:
        raise ValueError(f"image must be (rows, cols[, 3]), got shape {img.shape}")
    a = np.asarray(image)
    if a.dtype == np.uint8:
        top = 255.0
    elif a.dtype == np.uint16:
        top = 65535.0
    else:
        top = max(float(np.nanmax(img)), 1e-12)
    return np.clip(np.round(img.astype(np.float64) * (255.0 / top)), 0, 255).astype(np.uint8)


def _oriented(grid) -> np.ndarray:
    """The detector's ``(rows, cols, 2)`` corners reordered so that the first is the
    bottom-left one in the image: along a row u grows (right), from row to row v falls
    (up)."""
    if grid[0, -1, 0] < grid[0, 0, 0]:
        grid = grid[:, ::-1]
    if grid[-1, 0, 1] > grid[0, 0, 1]:
        grid = grid[::-1]
    return grid


def _fit(obj_cm, img_px, image_size, lens, name):
    """``(K, dist, H, fit)``: the lens (OpenCV's camera matrix and ``k1, k2, 0, 0, 0``), the
    homography from the board plane (cm) to the undistorted image, fitted to the corners,
    and the final least-squares result (its Jacobian gives the uncertainty)."""
    from scipy import optimize

    w, h = image_size
    R = math.hypot(0.5 * (w - 1), 0.5 * (h - 1))
    K0 = np.array([[R, 0.0, 0.5 * (w - 1)], [0.0, R, 0.5 * (h - 1)], [0.0, 0.0, 1.0]])
    obj3 = np.column_stack([obj_cm, np.zeros(len(obj_cm))]).astype(np.float32)
    dist = np.zeros(5)
    K = K0
    if lens:
        flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT
                 | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
        try:
            _, K, d, _, _ = cv2.calibrateCamera([obj3], [img_px.astype(np.float32)],
                                                (w, h), K0.copy(), np.zeros(5), flags=flags)
        except cv2.error as exc:
            raise CalibrationError(f"--board: the lens cannot be fitted to the board in "
                                   f"{name} ({str(exc).strip().splitlines()[-1]})") from None
        # one view hardly tells the focal length (a board square to the camera not at
        # all): the same radial polynomial in pixels is written with f set to the image's
        # half-diagonal, which keeps k1, k2 of order one's scale and the refit well posed
        f = float(K[0, 0])
        if not (f > 0 and math.isfinite(f)):
            f = R
        d = d.ravel()
        dist = np.array([d[0] * (R / f) ** 2, d[1] * (R / f) ** 4, 0.0, 0.0, 0.0])
        K = K0
    und = np.column_stack(_cv_undistort(K, dist, img_px[:, 0], img_px[:, 1]))
    H0, _ = cv2.findHomography(obj_cm, und, 0)
    if H0 is None:
        raise CalibrationError(f"--board: no homography fits the board's corners in {name}")
    H0 = H0 / H0[2, 2]
    H, dist, fit = _refine(obj_cm, img_px, H0, K, dist[:2] if lens else None, optimize)
    return K, dist, H, fit


def _unpack(p, K, k12):
    H = np.append(p[:8], 1.0).reshape(3, 3)
    k = p[8:10] if k12 is not None else (0.0, 0.0)
    return H, np.array([k[0], k[1], 0.0, 0.0, 0.0])


def _residuals(obj_cm, img_px, H, K, dist) -> np.ndarray:
    u, v = apply_h(H, obj_cm[:, 0], obj_cm[:, 1])
    u, v = _cv_distort(K, dist, u, v)
    return np.concatenate([u - img_px[:, 0], v - img_px[:, 1]])


def _refine(obj_cm, img_px, H0, K, k12, optimize):
    """The homography (8 parameters) and, when ``k12`` is given, ``k1, k2`` minimising the
    corners' reprojection error; returns ``(H, dist, result)``."""
    p0 = H0.ravel()[:8] if k12 is None else np.concatenate([H0.ravel()[:8], k12])

    def fun(p):
        H, dist = _unpack(p, K, k12)
        return _residuals(obj_cm, img_px, H, K, dist)

    res = optimize.least_squares(fun, p0, method="lm", x_scale="jac", xtol=1e-15,
                                 ftol=1e-15, gtol=1e-15)
    H, dist = _unpack(res.x, K, k12)
    return H, dist, res


def _corner_sigma_cm(fit, cal, K, k12) -> float:
    """The largest 1-sigma (cm, along the worse axis) of the cell-plane position the
    calibration gives the pixels at the cell's corners, over the fit's covariance of the
    homography and ``k1, k2`` (the residuals' scatter taken as their noise)."""
    J = fit.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    s2 = float(fit.fun @ fit.fun) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return math.nan
    pu, pv = cal.corners_image_px[:, 0], cal.corners_image_px[:, 1]
    shift = np.linalg.inv(cal.H_cm2px) @ _unpack(fit.x, K, k12)[0]   # board -> cell cm

    def cell_cm(p):
        H, dist = _unpack(p, K, k12)
        u, v = _cv_undistort(K, dist, pu, pv)
        return np.column_stack(apply_h(shift @ np.linalg.inv(H), u, v)).ravel()

    base = cell_cm(fit.x)
    Jc = np.empty((8, fit.x.size))           # d(corner x, h) / d(parameters)
    for k in range(fit.x.size):
        p = fit.x.copy()
        step = 1e-7 * max(abs(p[k]), 1e-6)
        p[k] += step
        Jc[:, k] = (cell_cm(p) - base) / step
    worst = max(float(np.max(np.linalg.eigvalsh(Jc[2 * c:2 * c + 2] @ cov
                                                  @ Jc[2 * c:2 * c + 2].T)))
                for c in range(4))
    return math.sqrt(max(worst, 0.0))
