"""Compiled loops of the fit's uncertainties: the residuals' autocorrelation along the
contour and the robust sandwich covariance with the correlated-noise meat.
"""

from __future__ import annotations

import math

import numpy as np

from .._numba import jit


@jit(warm=lambda: [(np.ones((8, 3)), _x(), _x(), _x(), np.ones(3, np.bool_), _x(), _i8(8), 1)])
def sandwich_cov(J_all, r, rho1, dpsi, free, xa, sa, K):
    """:func:`pilevision.fit._covariance._sandwich_py` in one call: ``(ok, C)``, the robust sandwich
    covariance of the free parameters with the residuals' correlation along each flank
    (``xa``, ``sa``: the active points' x and flank index)."""
    idx = np.flatnonzero(free)
    k = idx.size
    n = r.size
    C = np.zeros((k, k))
    if n <= k:
        return False, C
    J = np.empty((n, k))
    for i in range(n):
        for a in range(k):
            J[i, a] = J_all[i, idx[a]]
    A = np.zeros((k, k))
    for i in range(n):
        for a in range(k):
            ja = J[i, a] * dpsi[i]
            for b in range(k):
                A[a, b] += ja * J[i, b]
    psi = np.empty(n)
    for i in range(n):
        psi[i] = rho1[i] * r[i]
    ordered = K == 1
    if ordered:
        for i in range(1, n):
            if xa[i] < xa[i - 1]:
                ordered = False
                break
    if not ordered:       # along each flank: by flank, then x (stable, as np.lexsort)
        o1 = np.argsort(xa, kind="mergesort")
        o2 = np.argsort(sa[o1], kind="mergesort")
        order = o1[o2]
        Js = np.empty((n, k))
        ps = np.empty(n)
        ss = np.empty(n, np.int64)
        for i in range(n):
            Js[i] = J[order[i]]
            ps[i] = psi[order[i]]
            ss[i] = sa[order[i]]
        J, psi, s_sorted = Js, ps, ss
    else:
        s_sorted = sa
    n_runs = 1
    for i in range(1, n):
        if s_sorted[i] != s_sorted[i - 1]:
            n_runs += 1
    starts = np.empty(n_runs, np.int64)
    stops = np.empty(n_runs, np.int64)
    starts[0] = 0
    q = 0
    for i in range(1, n):
        if s_sorted[i] != s_sorted[i - 1]:
            stops[q] = i
            q += 1
            starts[q] = i
    stops[n_runs - 1] = n
    maxlag = max(2, min(200, n // 8))
    rho, delta = noise_correlation(residual_acf(psi, starts, stops, maxlag), n, k)
    B = np.zeros((k, k))
    s2 = 0.0
    for i in range(n):
        s2 += psi[i] * psi[i]
        for a in range(k):
            ga = J[i, a] * psi[i]
            for b in range(k):
                B[a, b] += ga * J[i, b] * psi[i]
    s2 /= n
    L = lagged_meat(J, starts, stops, rho)
    for a in range(k):
        for b in range(k):
            B[a, b] = (B[a, b] + s2 * L[a, b]) / (1.0 - delta)
    for a in range(k):
        for b in range(k):
            if not math.isfinite(A[a, b]):
                return False, C
    ev = np.abs(np.linalg.eigvalsh(A))
    if not (ev.min() > 0 and ev.max() <= 1e13 * ev.min()):
        return False, C
    Ai = np.linalg.inv(A)
    C = Ai @ B @ Ai
    for a in range(k):
        if not C[a, a] >= 0:
            return False, C
        for b in range(k):
            if not math.isfinite(C[a, b]):
                return False, C
    return True, C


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
    return acc / c0


@jit(warm=lambda: [(_x(), 100, 3)])
def noise_correlation(rho_hat, n, k):
    """:func:`pilevision.fit._covariance._noise_correlation` (see there): ``(rho[1..L], delta)``."""
    delta = k / n
    if rho_hat.size == 0:
        return rho_hat.copy(), delta
    csum = np.cumsum(rho_hat)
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
    return rho_hat[:rho_L] * (1.0 - delta) + delta, delta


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
    return 0.5 * (B + B.T)


def _x():
    return np.linspace(1.0, 2.0, 8)


def _i8(n):
    return np.zeros(n, np.int64)
