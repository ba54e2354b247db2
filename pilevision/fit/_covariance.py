"""The fit's noise: its level from the data, its autocorrelation along the contour, and
the robust sandwich covariance of the parameters (private to :mod:`pilevision.fit`)."""

from __future__ import annotations

import numpy as np

from .._stats import median
from . import _cov_kernels as _ck
from ._cov_kernels import lagged_meat, noise_correlation, residual_acf
from ._lsq import solver_engine
from ._solver_kernels import sandwich_cov

_NAN = float("nan")


def _segments(seg: np.ndarray):
    """(start, stop) of each run of equal consecutive values of ``seg`` (the flanks of a
    sorted ``seg``; the sources of a time-ordered table)."""
    cut = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    edges = np.concatenate(([0], cut, [seg.size]))
    return list(zip(edges[:-1].tolist(), edges[1:].tolist()))


def _run_arrays(runs):
    r = np.array(runs, dtype=np.int64).reshape(-1, 2)
    return np.ascontiguousarray(r[:, 0]), np.ascontiguousarray(r[:, 1])


def _residual_acf(psi: np.ndarray, runs, maxlag: int) -> np.ndarray:
    """Autocorrelation of ``psi`` at lags 1..maxlag, pairs within one flank (``runs``) only,
    normalised by the lag-0 sum."""
    return residual_acf(np.ascontiguousarray(psi, dtype=float), *_run_arrays(runs), maxlag)


def _noise_correlation(rho_hat: np.ndarray, n: int, k: int):
    """The noise's autocorrelation from the residuals' ``rho_hat`` (lags 1..).

    A fit of k parameters removes k smooth components from its residuals; for noise of
    integrated autocorrelation time ``tau = 1 + 2 sum rho`` this lowers their
    autocorrelation at every lag by about ``delta = tau k / n`` (and their variance by the
    factor ``1 - delta``): ``rho_hat ~ (rho - delta) / (1 - delta)``. Undone here, solved
    together with ``tau``; the sum runs up to the first lag where the corrected
    autocorrelation reaches zero. Returns ``(rho[1..L], delta)``
    (:func:`pilevision.fit._cov_kernels.noise_correlation`).
    """
    return noise_correlation(np.ascontiguousarray(rho_hat, dtype=float), int(n), int(k))


def _lagged_meat(J: np.ndarray, runs, rho: np.ndarray) -> np.ndarray:
    """``sum_{l=1..L} rho_l sum_i (J_i J_{i+l}^T + J_{i+l} J_i^T)`` within each flank."""
    return lagged_meat(np.ascontiguousarray(J, dtype=float), *_run_arrays(runs),
                       np.ascontiguousarray(rho, dtype=float))


def _along_flanks(prob, st, J, psi):
    """``J`` and ``psi`` (rows of the active points) in order along each flank, and the
    flanks' runs of rows."""
    act = st["active"]
    xa, sa = prob.x[act], prob.seg[act]
    if not (prob.K == 1 and np.all(np.diff(xa) >= 0)):
        order = np.lexsort((xa, sa))
        sa, J, psi = sa[order], J[order], psi[order]
    return J, psi, _segments(sa)


def _residual_correlation(psi, runs, n: int, k: int):
    """The noise's autocorrelation ``(rho[1..L], delta)`` from residual scores ordered
    along the flanks (:func:`_noise_correlation`)."""
    return _noise_correlation(_residual_acf(psi, runs, max(2, min(200, n // 8))), n, k)


def _sandwich(prob, st, free):
    """Robust sandwich covariance of the free parameters (None if singular):
    :func:`_sandwich_compiled` or :func:`_sandwich_py` (the same to the bit), by
    :func:`pilevision.fit._lsq.solver_engine`."""
    if solver_engine() == "python":
        return _sandwich_py(prob, st, free)
    return _sandwich_compiled(prob, st, free)


def _sandwich_compiled(prob, st, free):
    """:func:`_sandwich_py` in one compiled call
    (:func:`pilevision.fit._solver_kernels.sandwich_cov`)."""
    act = st["active"]
    f64 = np.ascontiguousarray
    ok, C = sandwich_cov(f64(st["J"], dtype=float), f64(st["r"], dtype=float),
                         f64(st["rho1"], dtype=float), f64(st["dpsi"], dtype=float),
                         f64(free, dtype=bool), f64(prob.x[act], dtype=float),
                         f64(prob.seg[act], dtype=np.int64), int(prob.K))
    return C if ok else None


def _py(kernel):
    return getattr(kernel, "py_func", kernel)


def _sandwich_py(prob, st, free):
    """Robust sandwich covariance of the free parameters (None if singular).

    Residuals correlated along the contour (blur, JPEG blocks, grain texture: edges traced
    on neighbouring image columns are not independent) carry less information than their
    number says. The middle term is ``sum_i g_i g_i^T`` (``g_i = J_i psi_i``, per point,
    robust to unequal noise) plus the lagged terms ``s^2 sum_l rho_l sum_i J_i J_{i+l}^T``
    with the noise's autocorrelation ``rho`` estimated from the residuals and corrected for
    what the fit removes from them (:func:`_noise_correlation`). Built from the Jacobian
    rather than from products of residual scores, whose sum the fit sets to zero (which
    makes a Newey-West estimate shrink as its bandwidth grows). For independent noise
    ``rho`` is about zero and this is the ordinary sandwich with the ``n / (n - k)``
    correction.

    The sums run point by point in order (``cumsum``, not numpy's pairwise sums or BLAS)
    and the k x k algebra is the compiled kernel's (:mod:`pilevision.fit._cov_kernels`,
    its plain-Python version), so that the result is :func:`_sandwich_compiled`'s to the
    bit.
    """
    r, J = st["r"], st["J"][:, free]
    n, k = J.shape
    if n <= k:
        return None
    rho1, dpsi = st["rho1"], st["dpsi"]     # the loss's weights at r (from weigh)
    A = np.cumsum((J * dpsi[:, None])[:, :, None] * J[:, None, :], axis=0)[-1]
    J, psi, runs = _along_flanks(prob, st, J, rho1 * r)
    rho, delta = _residual_correlation(psi, runs, n, k)
    g = J * psi[:, None]
    B = np.cumsum(g[:, :, None] * J[:, None, :] * psi[:, None, None], axis=0)[-1]
    s2 = float(np.cumsum(psi * psi)[-1]) / n
    B = (B + s2 * _lagged_meat(J, runs, rho)) / (1.0 - delta)
    if not np.all(np.isfinite(A)):
        return None
    ev_min, ev_max = _py(_ck._abs_eig_range)(A)
    if not (ev_min > 0 and ev_max <= 1e13 * ev_min):
        return None
    ok, Ai = _py(_ck._gauss_jordan_inv)(A)
    if not ok:
        return None
    C = _py(_ck._sandwich_product)(Ai, B)
    return C if np.all(np.isfinite(C)) and np.all(np.diag(C) >= 0) else None


def _noise_from_data(x, h, seg):
    """Vertical noise (cm) from the residual of linear interpolation between neighbours."""
    vals = []
    for k in np.unique(seg):
        o = np.argsort(x[seg == k], kind="stable")
        xs, hs = x[seg == k][o], h[seg == k][o]
        if xs.size < 5:
            continue
        dl, dr = xs[1:-1] - xs[:-2], xs[2:] - xs[1:-1]
        ok = (dl > 0) & (dr > 0)
        wl = np.where(ok, dr / np.where(ok, dl + dr, 1.0), 0.5)
        e = hs[1:-1] - (wl * hs[:-2] + (1 - wl) * hs[2:])
        vals.append((np.abs(e) / np.sqrt(1 + wl**2 + (1 - wl) ** 2))[ok])
    if not vals:
        return _NAN
    v = np.concatenate(vals)
    return float(1.4826 * median(v)) if v.size else _NAN
