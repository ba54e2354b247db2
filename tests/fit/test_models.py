"""Tests of pilevision.fit.models: the explicit form, its inverse, derivatives, guesses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilevision.fit.models import (
    MODEL_NAMES,
    MODELS,
    get_model,
    guess_shape,
    h_derivatives,
    h_of_s,
    h_of_x,
    s_of_h,
    shape_length,
    slope_of_s,
    x_of_h,
)

CASES = [(15.0, 1.0, 0.5), (5.0, math.tan(math.radians(30)), 0.05), (20.0, 0.8, 2.0)]


@pytest.mark.parametrize("h_m, t_r, a", CASES)
def test_peak_and_inverse(h_m, t_r, a):
    assert h_of_s(0.0, h_m=h_m, t_r=t_r, a=a) == pytest.approx(h_m, rel=1e-13)
    h = np.geomspace(1e-3, h_m, 200)
    s = s_of_h(h, h_m=h_m, t_r=t_r, a=a)
    np.testing.assert_allclose(h_of_s(s, h_m=h_m, t_r=t_r, a=a), h, rtol=1e-11)
    x = x_of_h(h, x_p=3.0, h_m=h_m, t_r=t_r, a=a, direction=-1)
    np.testing.assert_allclose(h_of_x(x, x_p=3.0, h_m=h_m, t_r=t_r, a=a, direction=-1), h,
                               rtol=1e-11)


def test_explicit_form_stays_finite_where_exp_overflows():
    # h_m/a = 1e4: exp((h_m - s t_r)/a) overflows near the peak; omega does not
    s = np.array([-1.0, 0.0, 5.0, 20.0, 1e3])
    h = h_of_s(s, h_m=10.0, t_r=1.0, a=1e-3)
    assert np.all(np.isfinite(h))
    np.testing.assert_allclose(h[:3], 10.0 - s[:3], atol=0.02)  # wedge-like, a tiny
    assert h[-1] == 0.0 or h[-1] < 1e-300


@pytest.mark.parametrize("h_m, t_r, a", CASES + [(10.0, 1.2, 0.0)])
def test_analytic_derivatives_match_central_differences(h_m, t_r, a):
    s = np.linspace(-0.5, 0.9 * float(s_of_h(0.05 * h_m, h_m=h_m, t_r=t_r, a=a)), 25)
    h, ds, dt, da = h_derivatives(s, h_m=h_m, t_r=t_r, a=a)
    e = 1e-6

    def H(s=s, **kw):
        p = dict(h_m=h_m, t_r=t_r, a=a)
        p.update(kw)
        return h_derivatives(s, **p)[0]

    np.testing.assert_allclose(ds, (H(s=s + e) - H(s=s - e)) / (2 * e), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(dt, (H(t_r=t_r + e) - H(t_r=t_r - e)) / (2 * e), rtol=1e-5,
                               atol=1e-7)
    if a > 0:
        np.testing.assert_allclose(da, (H(a=a + e) - H(a=a - e)) / (2 * e), rtol=1e-5,
                                   atol=1e-7)
    # slope: -t_r h/(h + a) -> the angle of repose near the peak, flat in the tail
    np.testing.assert_allclose(slope_of_s(s[s >= 0], h_m=h_m, t_r=t_r, a=a),
                               ds[s >= 0], rtol=1e-12)


@pytest.mark.parametrize("h_m, t_r, a", CASES)
@pytest.mark.parametrize("direction", [1, -1])
def test_guess_recovers_noise_free_parameters(h_m, t_r, a, direction):
    x = 2.0 + direction * np.linspace(0, float(s_of_h(0.01, h_m=h_m, t_r=t_r, a=a)), 1000)
    h = h_of_x(x, x_p=2.0, h_m=h_m, t_r=t_r, a=a, direction=direction)
    x_p, t, aa = guess_shape(x, h, h_m=h_m, direction=direction)
    assert x_p == pytest.approx(2.0, abs=1e-6)
    assert t == pytest.approx(t_r, rel=1e-6) and aa == pytest.approx(a, rel=1e-5)
    x_p, t, aa = get_model("bcre").guess(x, h, h_m=h_m, direction=direction, t_r=t_r)
    assert t == t_r and aa == pytest.approx(a, rel=1e-5)


def test_guess_with_too_few_points_is_nan():
    assert all(math.isnan(v) for v in guess_shape([1.0, 2.0], [3.0, 2.0], h_m=4.0))


def test_model_specs_and_shape_length():
    assert tuple(MODELS) == MODEL_NAMES
    assert get_model("BCRE_growth").name == "bcre-growth"
    with pytest.raises(ValueError, match="model"):
        get_model("cone")
    with pytest.raises(ValueError, match="model"):
        shape_length("cone", t_r=1.0)
    assert get_model("wedge").param_names == ("x_p_cm", "angle_deg")
    assert get_model("bcre").shape_param == "v_cm_s"
    assert get_model("alonso-herrmann").params[2].unit == "cm"
    m = get_model("bcre-growth")
    a = m.a_from(t_r=1.0, value=10.0, gamma=20.0, u=2.0)
    assert a == pytest.approx(shape_length("bcre-growth", t_r=1.0, v=10.0, u=2.0, gamma=20.0))
    assert m.value_from(t_r=1.0, a=a, gamma=20.0, u=2.0)[0] == pytest.approx(10.0)
    ah = get_model("alonso-herrmann")
    assert ah.value_from(t_r=2.0, a=ah.a_from(t_r=2.0, value=0.7))[0] == pytest.approx(0.7)
    J = get_model("bcre").jacobian([5.0, 8.0], x_p=4.0, h_m=15.0, t_r=1.0, a=0.5)
    assert J.shape == (2, 3) and np.all(J[:, 0] > 0)  # moving the curve right raises h


def test_guess_shape_keeps_the_plain_fit_when_the_biweight_leaves_too_few_points():
    """Eight scattered points of a straight flank: the biweight pass is singular (fewer
    non-zero weights than parameters); the start is then the unweighted least-squares
    line, not NaN (or the garbage an exactly-zero pivot's neighbour gave before)."""
    x = np.array([3, 4.6, 6.2, 6.6, 8.5, 7.6, 10.8, 11.5])
    h = np.array([9.3, 8.2, 7.1, 6.8, 6.5, 6.1, 3.9, 3.4])
    x_p, t_r, a = guess_shape(x, h, h_m=10.0, tail=False)
    A = np.c_[np.ones_like(h), 10.0 - h]            # x = x_p + (h_m - h) / t_r
    (c0, inv_t), *_ = np.linalg.lstsq(A, x, rcond=None)
    assert (x_p, t_r, a) == pytest.approx((c0, 1 / inv_t, 0.0), rel=1e-9)
    assert all(math.isnan(v) for v in guess_shape(x, h, h_m=10.0, t_r=0.0))
