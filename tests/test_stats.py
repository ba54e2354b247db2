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
