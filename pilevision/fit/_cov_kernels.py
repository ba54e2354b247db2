"""Compiled loops of the fit's uncertainties: the residuals' autocorrelation along the
contour, the correlated-noise meat and the sandwich covariance's small algebra (its
compiled whole, :func:`pilevision.fit._solver_kernels.sandwich_cov`, is apart).

The k x k algebra (k <= 6: the peak per flank, the slope, the tail) and the sort along the
flanks are hand loops (:func:`_abs_eig_range`, :func:`_gauss_jordan_inv`,
:func:`_flank_order`): numba's ``np.linalg.eigvalsh``/``inv`` and ``np.argsort(kind=
"mergesort")`` cost seconds of compilation each for work that takes microseconds here.
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import jit


# ----------------------------------------------------------------------------- covariance
@jit(warm=lambda: [(_x(), np.zeros(1, np.int64), np.full(1, 8, np.int64), 2)])
def residual_acf(psi, starts, stops, maxlag):
    """Autocorrelation of ``psi`` at lags 1..maxlag from pairs within one run
    ``[starts[k], stops[k])`` (one flank), normalised by the lag-0 sum."""
    acc = np.zeros(maxlag)
    c0 = 0.0
    for i in range(psi.size):
        c0 += psi[i] * psi[i]
    if not c0 > 0:
        return acc
    for k in range(starts.size):
        a, b = starts[k], stops[k]
        for lag in range(1, min(maxlag, b - a - 1) + 1):
            s = 0.0
            for i in range(a, b - lag):
                s += psi[i + lag] * psi[i]
            acc[lag - 1] += s
    for lag in range(maxlag):
        acc[lag] /= c0
    return acc


@jit(warm=lambda: [(_x(), 100, 3)])
def noise_correlation(rho_hat, n, k):
    """:func:`pilevision.fit._covariance._noise_correlation` (see there): ``(rho[1..L], delta)``."""
    delta = k / n
    if rho_hat.size == 0:
        return rho_hat.copy(), delta
    csum = np.empty(rho_hat.size)
    total = 0.0
    for i in range(rho_hat.size):
        total += rho_hat[i]
        csum[i] = total
    rho_L = 0
    for _ in range(50):
        thr = -delta / (1.0 - delta)
        rho_L = rho_hat.size
        for i in range(rho_hat.size):
            if rho_hat[i] <= thr:
                rho_L = i
                break
        tau = 1.0 + 2.0 * ((1.0 - delta) * (csum[rho_L - 1] if rho_L else 0.0)
                           + delta * rho_L)
        d_new = min(max(tau, 1.0) * k / n, 0.5)
        if abs(d_new - delta) <= 1e-9:
            delta = d_new
            break
        delta = d_new
    rho = np.empty(rho_L)
    for i in range(rho_L):
        rho[i] = rho_hat[i] * (1.0 - delta) + delta
    return rho, delta


@jit(warm=lambda: [(np.ones((8, 3)), np.zeros(1, np.int64), np.full(1, 8, np.int64), _x()[:2])])
def lagged_meat(J, starts, stops, rho):
    """``sum_{l=1..L} rho_l sum_i (J_i J_{i+l}^T + J_{i+l} J_i^T)`` over pairs within one
    run (flank): ``J^T R J`` with ``R_ik = rho_|i-k|`` for ``1 <= |i - k| <= L``.

    ``R J`` is built column by column as two shifted sums per lag over a contiguous copy
    of the run's columns (branch-free inner loops), then ``J^T (R J)``: 2.4x faster than
    row by row, the same sums in another order (1e-15 relative)."""
    P = J.shape[1]
    L = rho.size
    B = np.zeros((P, P))
    if L == 0:
        return B
    for k in range(starts.size):
        a, b = starts[k], stops[k]
        m = b - a
        Jt = np.empty((P, m))
        for i in range(m):
            for c in range(P):
                Jt[c, i] = J[a + i, c]
        RJ = np.zeros((P, m))
        for c in range(P):
            jc = Jt[c]
            oc = RJ[c]
            for lag in range(1, min(L, m - 1) + 1):
                r = rho[lag - 1]
                for i in range(m - lag):
                    oc[i] += r * jc[i + lag]
                for i in range(lag, m):
                    oc[i] += r * jc[i - lag]
        for c in range(P):
            for d in range(P):
                acc = 0.0
                for i in range(m):
                    acc += Jt[c, i] * RJ[d, i]
                B[c, d] += acc
    S = np.empty((P, P))
    for c in range(P):
        for d in range(P):
            S[c, d] = 0.5 * (B[c, d] + B[d, c])
    return S


# ----------------------------------------------------------------------------- small algebra
@jit(inner=True)
def _free_indices(free):
    """``np.flatnonzero(free)`` of a boolean vector."""
    n = 0
    for q in range(free.size):
        if free[q]:
            n += 1
    idx = np.empty(n, np.int64)
    n = 0
    for q in range(free.size):
        if free[q]:
            idx[n] = q
            n += 1
    return idx


@jit(inner=True)
def _flank_order(sa, xa):
    """The indices that sort the points by flank ``sa``, then by ``x`` ``xa``, ties in their
    order (``np.lexsort((xa, sa))``; ``xa`` finite): a bottom-up merge sort."""
    n = sa.size
    order = np.arange(n)
    tmp = np.empty(n, np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            i, j, o = lo, mid, lo
            while i < mid and j < hi:
                a, b = order[i], order[j]
                if sa[b] < sa[a] or (sa[b] == sa[a] and xa[b] < xa[a]):
                    tmp[o] = b
                    j += 1
                else:
                    tmp[o] = a
                    i += 1
                o += 1
            while i < mid:
                tmp[o] = order[i]
                i += 1
                o += 1
            while j < hi:
                tmp[o] = order[j]
                j += 1
                o += 1
        order, tmp = tmp, order
        width *= 2
    return order


@jit(inner=True)
def _abs_eig_range(A):
    """The smallest and largest ``|eigenvalue|`` of the symmetric ``A`` (its lower
    triangle, as ``np.linalg.eigvalsh``) by cyclic Jacobi rotations, to a few units of
    rounding relative to the largest."""
    k = A.shape[0]
    M = np.empty((k, k))
    for i in range(k):
        for j in range(i + 1):
            M[i, j] = A[i, j]
            M[j, i] = A[i, j]
    for _ in range(60):
        off = 0.0
        diag = 0.0
        for p in range(k):
            diag += M[p, p] * M[p, p]
            for q in range(p + 1, k):
                off += M[p, q] * M[p, q]
        if not off > 1e-34 * diag:
            break
        for p in range(k - 1):
            for q in range(p + 1, k):
                apq = M[p, q]
                if apq == 0.0:
                    continue
                theta = (M[q, q] - M[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for r in range(k):
                    mrp, mrq = M[r, p], M[r, q]
                    M[r, p] = c * mrp - s * mrq
                    M[r, q] = s * mrp + c * mrq
                for r in range(k):
                    mpr, mqr = M[p, r], M[q, r]
                    M[p, r] = c * mpr - s * mqr
                    M[q, r] = s * mpr + c * mqr
    lo, hi = math.inf, 0.0
    for p in range(k):
        v = abs(M[p, p])
        if not v >= lo:         # (NaN included)
            lo = v
        if not v <= hi:
            hi = v
    return lo, hi


@jit(inner=True)
def _gauss_jordan_inv(A):
    """``(ok, A^-1)`` by Gauss-Jordan elimination with partial pivoting; not ok when a
    pivot is zero or not finite."""
    k = A.shape[0]
    M = np.zeros((k, 2 * k))
    for i in range(k):
        for j in range(k):
            M[i, j] = A[i, j]
        M[i, k + i] = 1.0
    for c in range(k):
        piv, best = c, abs(M[c, c])
        for r in range(c + 1, k):
            if abs(M[r, c]) > best:
                piv, best = r, abs(M[r, c])
        if best == 0.0 or not math.isfinite(best):
            return False, np.zeros((k, k))
        if piv != c:
            for j in range(2 * k):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
        d = M[c, c]
        for j in range(2 * k):
            M[c, j] /= d
        for r in range(k):
            if r != c:
                f = M[r, c]
                if f != 0.0:
                    for j in range(2 * k):
                        M[r, j] -= f * M[c, j]
    out = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            out[i, j] = M[i, k + j]
    return True, out


@jit(inner=True)
def _sandwich_product(Ai, B):
    """``Ai @ B @ Ai`` of k x k matrices (``(Ai B) Ai``)."""
    k = Ai.shape[0]
    T = np.zeros((k, k))
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for q in range(k):
                acc += Ai[i, q] * B[q, j]
            T[i, j] = acc
    C = np.zeros((k, k))
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for q in range(k):
                acc += T[i, q] * Ai[q, j]
            C[i, j] = acc
    return C


def _x():
    return np.linspace(1.0, 2.0, 8)


def _i8(n):
    return np.zeros(n, np.int64)
