"""Compiled loops of the batch layer's CSV writer: fixed six-decimal numbers formatted
as numpy's ``np.round(v, 6)`` and ``repr`` would give them, a block of rows at a time.
"""

from __future__ import annotations

import numpy as np

from .._numba import jit


@jit(warm=lambda: [(np.zeros((2, 3)),)])
def on_grid6(a):
    """Whether every value of ``a`` (2-D float) but NaN is below 1e9 in magnitude and a
    multiple of 1e-6 as ``np.round(v, 6)`` makes it (``rint(v * 1e6) / 1e6 == v``, numpy's
    formula)."""
    m, n = a.shape
    for i in range(m):
        for j in range(n):
            v = a[i, j]
            if v != v:
                continue
            if not abs(v) < 1e9 or np.rint(v * 1e6) / 1e6 != v:
                return False
    return True


# the prefix is read-only, as given
@jit(warm=lambda: [(np.zeros((2, 3)), np.frombuffer(b"x,0,", np.uint8))])
def fixed6_rows(a, prefix):
    """CSV lines of the rows of ``a`` (2-D float, every finite value a multiple of 1e-6
    below 1e9 in magnitude): ``prefix`` (bytes as uint8) then the cells with six decimals,
    NaN empty, comma-separated, one line each; returns the bytes (uint8)."""
    m, n = a.shape
    npre = prefix.size
    out = np.empty(m * (npre + n * 19 + 1), np.uint8)
    pos = 0
    digits = np.empty(20, np.uint8)
    for i in range(m):
        for q in range(npre):
            out[pos] = prefix[q]
            pos += 1
        for j in range(n):
            if j:
                out[pos] = 44                      # ','
                pos += 1
            v = a[i, j]
            if v != v:
                continue
            k = np.int64(np.rint(v * 1e6))
            if k < 0:
                out[pos] = 45                      # '-'
                pos += 1
                k = -k
            frac = k % 1000000
            whole = k // 1000000
            nd = 0
            while True:
                digits[nd] = 48 + whole % 10
                nd += 1
                whole //= 10
                if whole == 0:
                    break
            for q in range(nd - 1, -1, -1):
                out[pos] = digits[q]
                pos += 1
            out[pos] = 46                          # '.'
            pos += 1
            for q in range(5, -1, -1):
                out[pos + q] = 48 + frac % 10
                frac //= 10
            pos += 6
        out[pos] = 10                              # newline
        pos += 1
    return out[:pos]
