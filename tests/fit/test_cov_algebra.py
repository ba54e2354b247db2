"""The covariance kernel's hand-written k x k algebra and flank sort against numpy's
(``eigvalsh``, ``inv``, ``lexsort``), through their plain-Python versions (``py_func``;
compiled, they are called only from :func:`sandwich_cov`)."""

from __future__ import annotations

import numpy as np
import pytest

from pilevision.fit import _cov_kernels as C


def _fn(k):
    return getattr(k, "py_func", k)


def _normal_matrix(rng, k, n, spread):
    J = rng.normal(size=(n, k)) * 10.0 ** rng.uniform(-spread, spread, size=k)
    d = rng.uniform(0.05, 1.0, size=n)
    return J.T @ (d[:, None] * J)


@pytest.mark.parametrize("seed", range(20))
def test_eigen_range_and_inverse_match_numpy(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(2, 7))
    A = _normal_matrix(rng, k, int(rng.integers(k + 2, 60)), 3.0)
    ev = np.abs(np.linalg.eigvalsh(A))
    lo, hi = _fn(C._abs_eig_range)(A)
    assert abs(hi - ev.max()) <= 1e-13 * ev.max()
    assert abs(lo - ev.min()) <= 1e-13 * ev.max()
    ok, Ai = _fn(C._gauss_jordan_inv)(A)
    ref = np.linalg.inv(A)
    assert ok
    assert np.max(np.abs(Ai - ref)) <= 1e-13 * np.linalg.cond(A) * np.max(np.abs(ref))
    B = _normal_matrix(rng, k, 30, 1.0)
    P = _fn(C._sandwich_product)(ref, B)
    Q = ref @ B @ ref
    assert np.max(np.abs(P - Q)) <= 1e-12 * np.max(np.abs(Q))


def test_indefinite_and_singular():
    lo, hi = _fn(C._abs_eig_range)(np.diag([-4.0, 1.0, 2.0]))
    assert (lo, hi) == (1.0, 4.0)
    ok, _ = _fn(C._gauss_jordan_inv)(np.ones((3, 3)))
    assert not ok


@pytest.mark.parametrize("seed", range(10))
def test_flank_order_is_lexsort(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    sa = rng.integers(0, 3, size=n).astype(np.int64)
    xa = np.round(rng.normal(size=n), 1)            # ties within a flank
    assert np.array_equal(_fn(C._flank_order)(sa, xa), np.lexsort((xa, sa)))
    free = rng.random(6) > 0.5
    assert np.array_equal(_fn(C._free_indices)(free), np.flatnonzero(free))
