"""The peak height's own 1-sigma (pilevision.profile.apex) against the scatter it states."""

import math

import numpy as np
import pytest

from pilevision.profile.apex import apex_error


def _apex(rng, kernel, n_trial=300, sigma=0.02):
    """Stated errors and true errors of the two-line apex of a triangle under noise
    smoothed by ``kernel`` (points along x)."""
    x = np.arange(-1.5, 1.5 + 1e-9, 0.05)
    valid = np.abs(x) > 0.1
    truth = 10.0 - 0.8 * np.abs(x)
    stated, err = [], []
    for _ in range(n_trial):
        e = np.convolve(rng.normal(0, sigma, x.size + kernel.size - 1), kernel, "valid")
        h = truth + e
        lines = []
        for side in (-1, 1):
            s = valid & (side * x > 0)
            lines.append(np.polyfit(x[s], h[s], 1))
        (mL, cL), (mR, cR) = lines
        xp = (cR - cL) / (mL - mR)
        hm = mL * xp + cL
        # the point noise as second differences see it (a smoothed noise hides from them)
        d2 = h[1:-1] - 0.5 * (h[:-2] + h[2:])
        white = 1.4826 * np.median(np.abs(d2)) / math.sqrt(1.5)
        stated.append(apex_error(x, h, valid, xp, hm, 0.1, 1.5, white))
        err.append(hm - 10.0)
    return np.array(stated), np.array(err)


@pytest.mark.parametrize("width", [1, 6])
def test_apex_error_covers_white_and_correlated_noise(width):
    rng = np.random.default_rng(3)
    kernel = np.ones(width) / math.sqrt(width)
    stated, err = _apex(rng, kernel)
    z = err / stated
    assert np.all(np.isfinite(stated))
    assert np.mean(np.abs(z) < 2) >= 0.9
    # and not much larger than the scatter (white noise: the lines' own error only)
    ratio = np.median(stated) / np.std(err)
    assert ratio < 1.6


def test_apex_error_covers_the_other_reading():
    x = np.linspace(-1.5, 1.5, 61)
    h = 10.0 - 0.8 * np.abs(x)
    valid = np.abs(x) > 0.1
    assert apex_error(x, h, valid, 0.0, 10.0, 0.1, 1.5, 0.0, readings=(10.3,)) \
        == pytest.approx(0.3, rel=1e-6)
    assert math.isnan(apex_error(x, h, valid, math.nan, 10.0, 0.1, 1.5, 0.0))


def test_apex_seen_on_one_flank_is_uncertain_by_the_hidden_rise():
    x = np.linspace(-1.5, 1.5, 61)
    h = 10.0 - 0.8 * np.abs(x)
    valid = x > 0.1               # the left flank hidden up to the profile's end
    err = apex_error(x, h, valid, 0.1, float(h[valid].max()), 0.05, 1.5, 0.0)
    assert err == pytest.approx(0.5 * 0.8 * 1.6, rel=0.05)
