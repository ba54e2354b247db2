"""A calibration from a scale: two points a known distance apart, and the floor line found.

For a camera square-on to the cell (no perspective): the scale gives the pixels per
centimetre, the floor edge found in the image (the dark frame below the lit interior) gives
the level ``h = 0`` and the rotation, the left inner wall (where it is found) the origin of
``x``. :func:`parse_scale` reads ``"x1,y1;x2,y2=30"``; :func:`from_scale_points` makes the
:class:`~pilevision.calibrate.Calibration` (``method="scale"``).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import CalibrationError
from ..io.images import to_linear
from ..io.response import resolve
from .calibration import Calibration, _cell_points, apply_h

__all__ = ["parse_scale", "from_scale_points"]


def parse_scale(text: str):
    """``"x1,y1;x2,y2=D"`` -> ``((x1, y1), (x2, y2), D)`` (px, px, cm); ``ValueError``
    naming ``--scale`` and what is wrong."""
    try:
        pts, dist = str(text).split("=")
        p1, p2 = pts.split(";")
        a = tuple(float(v) for v in p1.split(","))
        b = tuple(float(v) for v in p2.split(","))
        d = float(dist)
        if len(a) != 2 or len(b) != 2:
            raise ValueError
    except ValueError:
        raise ValueError(f"--scale {text!r}: give two points and their distance in cm, "
                         "x1,y1;x2,y2=D (e.g. \"100,500;900,500=30\")") from None
    if not all(math.isfinite(v) for v in (*a, *b, d)) or not d > 0:
        raise ValueError(f"--scale {text!r}: the points must be finite and the distance a "
                         "positive number of cm")
    if math.hypot(b[0] - a[0], b[1] - a[1]) < 2.0:
        raise ValueError(f"--scale {text!r}: the two points are less than 2 px apart")
    return a, b, d


def check_scale_in_image(scale, image_shape) -> None:
    """``ValueError`` naming ``--scale`` when a point lies outside the image."""
    rows, cols = int(image_shape[0]), int(image_shape[1])
    for u, v in scale[:2]:
        if not (-0.5 <= u <= cols - 0.5 and -0.5 <= v <= rows - 0.5):
            raise ValueError(f"--scale: the point ({u:g}, {v:g}) lies outside the {cols}x"
                             f"{rows} px image")


def from_scale_points(image, scale, *, cell_size_cm=(45.0, 22.0), response="auto",
                      source=None) -> Calibration:
    """Calibration from a scale and the floor line found in ``image``.

    Parameters
    ----------
    image : ndarray
        The image (grey or RGB).
    scale : ((u1, v1), (u2, v2), d_cm)
        Two image points ``d_cm`` apart in the cell plane (:func:`parse_scale`).
    cell_size_cm : (float, float)
        The cell's inner (width, height), as given: only the drawn outline uses it.
    response : str or float
        The camera's tone curve, undone before the floor edge is located.
    source : str, optional

    Raises
    ------
    ValueError
        A scale point outside the image (naming ``--scale``).
    CalibrationError
        No floor edge found.
    """
    from . import detect

    image = np.asarray(image)
    check_scale_in_image(scale, image.shape)
    (u1, v1), (u2, v2), d_cm = scale
    s = math.hypot(u2 - u1, v2 - v1) / float(d_cm)
    response = resolve(response, image)
    lin = to_linear(image, response)
    rows, cols = lin.shape
    f = max(1, int(round(max(rows, cols) / 640)))
    try:
        coarse = detect._coarse_edges(detect._bright_region(lin, f, source), source)
        tt, ss, *_ = detect._edge_points(lin, "bottom", coarse, f, cell_size_cm, source)
        a, b, keep, rms = detect._trimmed_line(tt, ss)
    except CalibrationError as exc:
        raise CalibrationError(f"{source or 'the image'}: --scale needs the floor line, "
                               f"which was not found ({exc}); pick the scale and the floor "
                               "by hand: pilevision calibrate IMAGE --pick --out "
                               "pick.html") from None
    try:
        la, lb, *_ = detect._trimmed_line(*detect._edge_points(
            lin, "left", coarse, f, cell_size_cm, source)[:2])
        u0 = (la + lb * a) / (1 - lb * b)      # the left wall meets the floor
    except CalibrationError:
        u0 = float(tt.min())                    # the floor's first point seen
    v0 = a + b * u0
    n = math.hypot(1.0, b)
    ex, ey = 1.0 / n, b / n                    # along the floor (x)
    hx, hy = b / n, -1.0 / n                   # up, perpendicular to it (h)
    H = np.array([[s * ex, s * hx, u0], [s * ey, s * hy, v0], [0.0, 0.0, 1.0]])
    w_cm, h_cm = (float(v) for v in cell_size_cm)
    corners = np.array(apply_h(H, *_cell_points(w_cm, h_cm).T)).T
    return Calibration(corners, w_cm, h_cm, image_size=(cols, rows), H_cm2px=H,
                       method="scale", source=None if source is None else str(source),
                       response=str(response), residual_px=rms)
