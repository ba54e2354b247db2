"""Bottom corners hidden by the pile: inferred from the walls, the top edge and the cell's
size (:mod:`pilevision.calibrate.hidden`), with errors that cover the truth.

Piles covering 60, 80 and 100 % of the floor (:func:`pilevision.synth.floor_covering_scene`)
at 1280x720: no failed frame, every corner coordinate within 2 of its stated sigmas, and
the fitted angle, v and tail length within 2 of their stated errors. (More renders:
``benchmarks/hidden_corners.py``.)
"""

import functools
import json

import numpy as np
import pytest

from pilevision.calibrate import Calibration, find_cell
from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, floor_covering_scene, render

CAMERA = Camera(width=1280, height=720)


@functools.cache
def _render(fraction, seed):
    return render(floor_covering_scene(fraction), CAMERA, seed=seed)


@pytest.mark.parametrize("fraction, seed", [(0.6, 1), (0.8, 2), (1.0, 3)])
def test_hidden_corners_within_their_stated_errors(fraction, seed):
    r = _render(fraction, seed)
    cal = find_cell(r.image, response="srgb")
    d = cal.corners_px - r.truth.corners_px
    z = d / np.maximum(cal.corners_err_px, 1e-3)
    # the seen corners to 0.1 px; each coordinate within 2 sigma (or 0.05 px)
    assert np.hypot(*d[:2].T).max() < 0.1, d
    assert np.all((np.abs(z) < 2) | (np.abs(d) < 0.05)), (d, cal.corners_err_px)
    if fraction >= 0.8:
        assert cal.corners_inferred == (False, False, True, True)
        # the model's doubt: pixels at this keystone, not hundredths
        assert cal.corners_err_px[2:, 1].min() > 0.2
    else:
        assert not any(cal.corners_inferred)


@pytest.mark.parametrize("fraction, seed", [(0.8, 2), (1.0, 3)])
def test_frames_with_hidden_corners_fit_and_are_flagged(fraction, seed):
    r = _render(fraction, seed)
    t = r.truth
    res = analyze_image(r.image, response="srgb", gamma_per_s=20.0, source="pile.jpg")
    assert res.ok, res.message
    assert any(f.startswith("corner inferred: BR and BL") for f in res.flags)
    f = res.fit
    for got, want, err in ((f.angle_deg, t.angle_deg, f.angle_err_deg),
                           (f.v_cm_s, t.v_cm_s, f.v_err_cm_s),
                           (f.tail_length_cm, t.tail_length_cm, f.tail_length_err_cm)):
        assert abs(got - want) < 2 * err, (got, want, err)
    assert abs(res.profile.h_m_cm - t.h_m_cm) < 2 * res.calibration.uncertainty_cm + 0.02


def test_the_calibration_file_gives_the_corners_errors_and_which_were_inferred():
    cal = find_cell(_render(1.0, 3).image, response="srgb")
    d = json.loads(cal.to_json())
    assert np.asarray(d["corners_px"]).shape == (4, 2)
    assert np.asarray(d["corners_err_px"]).shape == (4, 2)
    assert d["corners_inferred"] == [False, False, True, True]
    back = Calibration.from_dict(d)
    np.testing.assert_array_equal(back.corners_err_px, cal.corners_err_px)
    assert back.corners_inferred == cal.corners_inferred


def test_h_m_and_H_errors_carry_the_inferred_corners():
    r = _render(1.0, 3)
    t = r.truth
    res = analyze_image(r.image, response="srgb", gamma_per_s=20.0, funnel_outlet_cm=22.0)
    seen = analyze_image(_render(0.6, 1).image, response="srgb", gamma_per_s=20.0)
    # pixels of corner doubt: millimetres of h_m doubt, against hundredths seen
    assert res.h_m_err_cm > 5 * seen.h_m_err_cm
    assert abs(res.profile.h_m_cm - t.h_m_cm) < 2 * res.h_m_err_cm
    assert res.H_err_cm == res.h_m_err_cm          # the outlet given: exact
