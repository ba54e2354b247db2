import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pilevision._stats import median, nanmedian

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=1, max_size=60))
def test_median_equals_numpy(values):
    assert median(np.array(values)) == np.median(values)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(finite, st.just(float("nan"))), min_size=1, max_size=40))
def test_nanmedian_and_nan_propagation(values):
    a = np.array(values)
    fin = a[np.isfinite(a)]
    got = nanmedian(a)
    if fin.size:
        assert got == np.median(fin)
    else:
        assert np.isnan(got)
    assert np.isnan(median(a)) == bool(np.isnan(a).any())


def test_empty_is_nan():
    assert np.isnan(median(np.empty(0)))
    assert np.isnan(nanmedian(np.empty(0)))


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 4), st.integers(0, 10_000))
def test_solve_small_equals_numpy(k, seed):
    from pilevision._stats import solve_small
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(k, k)) + 3 * np.eye(k)
    b = rng.normal(size=k)
    np.testing.assert_allclose(solve_small(A, b), np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)


def test_solve_small_singular_is_none():
    from pilevision._stats import solve_small
    assert solve_small(np.zeros((3, 3)), np.ones(3)) is None
    assert solve_small(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones(2)) is None


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(finite, st.sampled_from([0.0, 1.0, -2.5])), min_size=1,
                max_size=80))
def test_compiled_quickselect_median_equals_numpy(values):
    """The kernels' median (the peak's trimmed lines use it), ties included."""
    from pilevision._numba import _median
    a = np.array(values)
    assert _median(a) == np.median(a)
    np.testing.assert_array_equal(a, np.array(values))      # the input is left alone
