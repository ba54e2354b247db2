"""Pour side and shape by symmetry: a pour at the left wall, at the right (the mirrored
image) and in the middle, and a half-heap against a wall. The mirrored image gives the
same angle, tail and v within their errors, and x mirrored (x -> W - x)."""

import math

import numpy as np
import pytest

from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, Scene, render
from pilevision.synth.shapes import ShapedScene, mirror, mirror_x, render_shaped

CAM = Camera(width=1280, height=720)
W = 45.0


def _scenes():
    return {
        "left": render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9,
                             h_m_cm=12), CAM, seed=2),
        "centre": render_shaped(ShapedScene(shape="centre", model="bcre", material="sand",
                                            angle_deg=36, gamma_per_s=20, v_cm_s=8,
                                            h_m_cm=10, x_p_cm=21, stream=True,
                                            airborne_grains=40), CAM, seed=2),
        "half-heap at the wall": render(Scene(material="sand", angle_deg=40, gamma_per_s=20,
                                              v_cm_s=9, h_m_cm=12, x_p_cm=0.6), CAM, seed=2),
    }


@pytest.fixture(scope="module", params=["left", "centre", "half-heap at the wall"])
def pour(request):
    return _scenes()[request.param]


def _z(a, b, ea, eb):
    return abs(a - b) / math.hypot(ea, eb)


@pytest.mark.parametrize("flank", ["away", "both"])
def test_the_mirrored_image_gives_the_same_pile_mirrored(pour, flank):
    res = [analyze_image(r.image, response="srgb", gamma_per_s=20.0, flank=flank)
           for r in (pour, mirror(pour))]
    for r in res:
        assert r.ok, r.message
        assert "model_misfit" not in r.fit.flags
    a, b = (r.fit for r in res)
    # the pour side is found from the image: the fitted flank runs the other way
    assert a.direction == -b.direction
    assert _z(a.angle_deg, b.angle_deg, a.angle_err_deg, b.angle_err_deg) < 3
    assert _z(a.v_cm_s, b.v_cm_s, a.v_err_cm_s, b.v_err_cm_s) < 3
    assert _z(a.tail_length_cm, b.tail_length_cm, a.tail_length_err_cm,
              b.tail_length_err_cm) < 3
    px = 1.0 / res[0].calibration.px_per_cm
    assert abs(b.x_p_cm - mirror_x(a.x_p_cm, W)) < max(3 * math.hypot(a.x_p_err_cm,
                                                                       b.x_p_err_cm), px)
    assert abs(res[1].profile.x_peak_cm - mirror_x(res[0].profile.x_peak_cm, W)) < 2 * px
    # and both against the truth
    for r, t in zip(res, (pour.truth, mirror(pour).truth)):
        assert abs(r.fit.v_cm_s / t.v_cm_s - 1) < 0.03
        assert abs(r.fit.angle_deg - t.angle_deg) < 0.3


def test_mirror_moves_the_truth_with_the_image(pour):
    m = mirror(pour)
    t, tm = pour.truth, m.truth
    x = np.array([1.0, 10.0, 30.0])
    h = np.array([0.5, 2.0, 1.0])
    u, v = t.cm_to_px(x, h)
    um, vm = tm.cm_to_px(mirror_x(x, W), h)
    np.testing.assert_allclose(um, (t.image_size[0] - 1) - u, atol=1e-9)
    np.testing.assert_allclose(vm, v, atol=1e-9)
    np.testing.assert_allclose(np.interp(mirror_x(x, W), tm.profile_x_cm, tm.profile_h_cm),
                               np.interp(x, t.profile_x_cm, t.profile_h_cm), atol=1e-9)
    assert np.array_equal(m.image, pour.image[:, ::-1])
