"""A printed chessboard in the cell plane, as the camera sees it, with its true corners.

The board is rendered through the same camera model as the piles
(:func:`pilevision.synth.scenes.homography` from the cell plane to the pinhole image, a
radial lens distortion, then the optics' blur, the noise and the tone curve of
``Camera``): the test of :func:`pilevision.calibrate.board.from_board`.

The lens is :class:`pilevision.calibrate.Calibration`'s ``k1`` model: an image point at
``p`` lies at ``c + (p - c) (1 + k1 rho^2)`` on the pinhole image (``c`` the image's centre,
``rho = |p - c| / R``, ``R`` its half-diagonal).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..calibrate.calibration import _distort, _undistort, apply_h
from .scenes import Camera, Scene, _camera_pipeline, homography

__all__ = ["Board", "BoardRender", "render_board"]


@dataclass(frozen=True)
class Board:
    """A chessboard lying in the cell plane.

    Parameters
    ----------
    cols, rows : int
        Inner corners along x and along h (as OpenCV counts them: squares less one).
    square_cm : float
        Side of a square.
    origin_cm : (float, float)
        Cell-plane position ``(x_cm, h_cm)`` of the board's first inner corner (the
        bottom-left one; x runs along the board's rows, h up).
    margin_squares : float
        White paper around the squares, in squares.
    """

    cols: int = 9
    rows: int = 6
    square_cm: float = 3.0
    origin_cm: tuple = (6.0, 3.0)
    margin_squares: float = 1.0

    def corners_cm(self) -> np.ndarray:
        """The inner corners' cell-plane ``(x_cm, h_cm)``, ``(rows * cols, 2)``, row by row
        from the origin (x fastest)."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        x = self.origin_cm[0] + self.square_cm * j.ravel()
        h = self.origin_cm[1] + self.square_cm * i.ravel()
        return np.column_stack([x, h]).astype(float)


@dataclass
class BoardRender:
    """A rendered board: ``image`` as a reader decodes it, the true corners where the image
    shows them (``corners_px``, ordered as :meth:`Board.corners_cm`), the homography from
    the cell plane to the pinhole image, and the lens's ``k1``."""

    image: np.ndarray
    corners_px: np.ndarray
    corners_cm: np.ndarray
    H_cm2px: np.ndarray
    k1: float
    image_size: tuple
    board: Board = field(default_factory=Board)


def render_board(board: Board | None = None, camera: Camera | None = None, *, k1: float = 0.0,
                 scene: Scene | None = None, seed: int = 0, supersample: int = 3
                 ) -> BoardRender:
    """Render ``board`` in the cell plane of ``scene`` (its cell size sets the camera's
    scale, as for a pile) through ``camera`` and a lens with radial distortion ``k1``.

    Each pixel is the mean of ``supersample``\\ ^2 samples of the board, taken where the
    lens puts them on the cell plane (exact edges, no resampling of an image); the grey
    is 0.03 (black squares), 0.85 (paper) and 0.35 beyond the paper.
    """
    board = board or Board()
    camera = camera or Camera(width=960, height=540, gradient=0.0, vignetting=0.0)
    scene = scene or Scene()
    rng = np.random.default_rng(seed)
    H = homography(scene, camera)
    Hinv = np.linalg.inv(H)
    w, h = camera.width, camera.height
    n = int(supersample)
    offs = (np.arange(n) + 0.5) / n - 0.5
    acc = np.zeros((h, w))
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    for dv in offs:
        for du in offs:
            u, v = uu + du, vv + dv
            if k1:
                u, v = _undistort(k1, (w, h), u, v)
            x, y = apply_h(Hinv, u, v)
            acc += _board_grey(board, x, y)
    lin = (acc / (n * n)).astype(np.float32)
    image, _ = _camera_pipeline(np.repeat(lin[..., None], 3, axis=2), camera, rng)
    cm = board.corners_cm()
    cu, cv_ = apply_h(H, cm[:, 0], cm[:, 1])
    if k1:
        cu, cv_ = _distort(k1, (w, h), cu, cv_)
    return BoardRender(image=image, corners_px=np.column_stack([cu, cv_]), corners_cm=cm,
                       H_cm2px=H, k1=float(k1), image_size=(w, h), board=board)


def _board_grey(board: Board, x, h) -> np.ndarray:
    """Linear grey of the board at cell-plane points ``(x, h)`` (cm)."""
    s = board.square_cm
    # square indices counted from the square left of and below the first inner corner
    i = np.floor((x - board.origin_cm[0]) / s) + 1
    k = np.floor((h - board.origin_cm[1]) / s) + 1
    on_squares = (i >= 0) & (i <= board.cols) & (k >= 0) & (k <= board.rows)
    m = board.margin_squares
    on_paper = (i >= -m) & (i <= board.cols + m) & (k >= -m) & (k <= board.rows + m)
    black = on_squares & (((i + k) % 2) == 0)
    return np.where(black, 0.03, np.where(on_paper, 0.85, 0.35))
