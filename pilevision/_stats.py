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
