"""Small numeric helpers for the per-frame hot paths.

``np.median`` costs ~40 us whatever the size (it sorts a copy through several layers of
dispatch); the per-frame stages take a dozen medians of a few hundred values each, so a
partition-based median that returns the same value is worth having.
"""

from __future__ import annotations

import math

import numpy as np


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


def nanmedian(a) -> float:
    """Median of the finite values of ``a`` (NaN when there are none)."""
    a = np.asarray(a, dtype=float).ravel()
    return median(a[np.isfinite(a)])


def solve_small(A, b, damping=0.0):
    """Solve ``(A + damping diag(A)) x = b`` for a small (k <= 4) system by Gaussian
    elimination with partial pivoting in Python floats (numpy's per-call overhead dominates
    at this size); None when singular or not finite."""
    k = len(b)
    M = [row + [v] for row, v in zip(np.asarray(A, float).tolist(),
                                     np.asarray(b, float).tolist())]
    if damping:
        for i in range(k):
            M[i][i] += damping * (M[i][i] + 1e-300)
    for c in range(k):
        piv, best = c, abs(M[c][c])
        for r in range(c + 1, k):
            v = abs(M[r][c])
            if v > best:
                piv, best = r, v
        if best == 0.0 or not math.isfinite(best):
            return None
        M[c], M[piv] = M[piv], M[c]
        rc = M[c]
        for r in range(c + 1, k):
            rr = M[r]
            f = rr[c] / rc[c]
            if f:
                for j in range(c, k + 1):
                    rr[j] -= f * rc[j]
    x = [0.0] * k
    for i in range(k - 1, -1, -1):
        row = M[i]
        acc = row[k]
        for j in range(i + 1, k):
            acc -= row[j] * x[j]
        x[i] = acc / row[i]
    if not all(math.isfinite(v) for v in x):
        return None
    return np.array(x)


def true_runs(mask) -> list[tuple[int, int]]:
    """``(start, stop)`` (stop exclusive) of each run of True in a 1-D boolean ``mask``."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist()))
