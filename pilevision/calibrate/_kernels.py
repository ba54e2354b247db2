"""Compiled loops of the calibration: mapping points through a homography, and the spread
of a segment's angle over the corners' uncertainty.
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import jit, readonly


@jit(warm=lambda: [(readonly(np.eye(3)), _x(), _x()), (np.eye(3), _x(), _x())])
def apply_homography(H, x, y):
    """``(x, y)`` (1-D float arrays of one size) through the 3x3 homography ``H``, the same
    operations in the same order as :func:`pilevision.calibrate.apply_h`."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 0], H[1, 1], H[1, 2]
    g, h, i = H[2, 0], H[2, 1], H[2, 2]
    n = x.size
    X = np.empty(n)
    Y = np.empty(n)
    for k in range(n):
        wk = g * x[k] + h * y[k] + i
        X[k] = (a * x[k] + b * y[k] + c) / wk
        Y[k] = (d * x[k] + e * y[k] + f) / wk
    return X, Y


@jit(warm=lambda: [(readonly(np.eye(3)), readonly(np.zeros((8, 3, 3)) + np.eye(3)),
                    0.0, 1.0, 1.0, 0.0)])
def segment_angle_spread(H, inverses, x0, h0, x1, h1):
    """Root sum of squares (rad) of the change of the angle of the segment from ``(x0, h0)``
    to ``(x1, h1)`` (cell-plane cm) when its ends are mapped to the image by ``H`` and
    back by each of ``inverses`` (``(m, 3, 3)``; the angles' differences taken within
    (-pi, pi]); :meth:`pilevision.calibrate.calibration.Calibration.slope_angle_error_deg`."""
    us, vs = apply_homography(H, np.array([x0, x1]), np.array([h0, h1]))
    base = math.atan2(h1 - h0, x1 - x0)
    var = 0.0
    for k in range(inverses.shape[0]):
        xs, hs = apply_homography(inverses[k], us, vs)
        d = math.atan2(hs[1] - hs[0], xs[1] - xs[0]) - base
        d -= 2.0 * math.pi * np.rint(d / (2.0 * math.pi))
        var += d * d
    return math.sqrt(var)


def _x():
    return np.linspace(1.0, 2.0, 8)
