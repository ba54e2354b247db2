"""Small numeric helpers for the per-frame hot paths.

``np.median`` costs ~40 us whatever the size (it sorts a copy through several layers of
dispatch); the per-frame stages take a dozen medians of a few hundred values each, so a
partition-based median that returns the same value is worth having.
"""

from __future__ import annotations

import math

import numpy as np

from ._numba import gauss_solve


def median(a) -> float:
    """Median of the values of ``a`` (as :func:`numpy.median`; NaN if empty or any NaN)."""
    a = np.asarray(a, dtype=float).ravel()
    n = a.size
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        part = np.partition(a, k)
        m = float(part[k])
    else:
        part = np.partition(a, (k - 1, k))
        m = 0.5 * (float(part[k - 1]) + float(part[k]))
    return math.nan if math.isnan(m) or np.isnan(part).any() else m


def robust_sd(a) -> float:
    """The standard deviation of ``a`` told by its median absolute deviation,
    ``1.4826 MAD`` (NaN if empty or any NaN)."""
    a = np.asarray(a, dtype=float).ravel()
    return 1.4826 * median(np.abs(a - median(a)))


def nanmedian(a) -> float:
    """Median of the finite values of ``a`` (NaN when there are none)."""
    a = np.asarray(a, dtype=float).ravel()
    return median(a[np.isfinite(a)])


def line_fit(x, y) -> tuple[float, float]:
    """The least-squares line ``(slope, intercept)`` through ``(x, y)``, 1-D float arrays
    (``np.polyfit(x, y, 1)``'s to rounding, in closed form about the means)."""
    xm, ym = float(x.mean()), float(y.mean())
    dx = x - xm
    m = float(dx @ (y - ym)) / max(float(dx @ dx), 1e-300)
    return m, ym - m * xm


def solve_small(A, b, damping=0.0):
    """Solve ``(A + damping diag(A)) x = b`` for a small (k <= 16 or so) system by
    Gaussian elimination with partial pivoting (a compiled loop: numpy's and LAPACK's
    per-call overhead dominates at this size); None when singular or not finite."""
    ok, x = gauss_solve(np.ascontiguousarray(A, dtype=float),
                        np.ascontiguousarray(b, dtype=float).ravel(), float(damping))
    return x if ok else None


def true_runs(mask) -> list[tuple[int, int]]:
    """``(start, stop)`` (stop exclusive) of each run of True in a 1-D boolean ``mask``."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist()))
