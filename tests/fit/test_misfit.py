"""A pile the tail model does not describe (a collapse deposit, a flat-topped bed): the
result says so (flag model_misfit) and reports the wedge; the wedge's angle is reported
beside the tail model's on every frame; growing piles keep their numbers."""

import math

import numpy as np
import pytest

from pilevision.fit.flank import _fit_profile, _with_slope_error, fit_profile
from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, Scene, render
from pilevision.synth.shapes import ShapedScene, render_shaped

CAM = Camera(width=1280, height=720)

SHAPED = {
    "deposit 32": ShapedScene(shape="deposit", angle_deg=32, h_m_cm=7, x_p_cm=14,
                              top_radius_cm=4),
    "deposit 27": ShapedScene(shape="deposit", angle_deg=27, h_m_cm=5, x_p_cm=10,
                              top_radius_cm=2),
    "bed 41": ShapedScene(shape="bed", angle_deg=41, h_m_cm=10, x_p_cm=8),
}


@pytest.fixture(scope="module", params=sorted(SHAPED))
def shaped(request):
    sc = SHAPED[request.param]
    return sc, render_shaped(sc, CAM, seed=3)


@pytest.mark.parametrize("flank", ["away", "both"])
def test_a_pile_without_a_tail_gets_the_wedge_and_a_flag(shaped, flank):
    sc, r = shaped
    res = analyze_image(r.image, response="srgb", gamma_per_s=20.0, flank=flank)
    assert res.ok, res.message
    f = res.fit
    assert "model_misfit" in f.flags and "model_misfit" in res.to_row()["flag_codes"]
    assert f.model == "wedge" and res.model == "bcre"
    assert abs(f.angle_deg - sc.angle_deg) < 3 * f.angle_err_deg + 0.05
    assert f.wedge_angle_deg == f.angle_deg
    assert math.isnan(f.v_cm_s) and f.has_tail is False     # no tail, no v
    assert "misfit" in f.message
    # the wedge asked for gives the same angle, without the flag
    w = analyze_image(r.image, response="srgb", model="wedge", flank=flank)
    assert w.fit.angle_deg == pytest.approx(f.angle_deg, abs=1e-9)
    assert "model_misfit" not in w.fit.flags


def test_the_shaped_truth_is_the_drawn_surface():
    sc = SHAPED["deposit 32"]
    x = np.linspace(0, 45, 901)
    h = sc.surface_height(x)
    assert h.max() == pytest.approx(sc.top_cm, abs=1e-3) and sc.top_cm < sc.h_m_cm
    far = np.abs(x - sc.x_p_cm) > 4 * math.sin(math.radians(32)) + 0.1
    slope = np.gradient(h, x)[far & (h > 0.2)]
    assert np.allclose(np.abs(slope), math.tan(math.radians(32)), atol=1e-6)
    bed = SHAPED["bed 41"]
    assert np.all(bed.surface_height(np.linspace(0, 8, 50)) == 10.0)


@pytest.fixture(scope="module")
def growing():
    rng = np.random.default_rng(5)
    out = []
    for i in range(3):
        sc = Scene(material=["sand", "sugar", "glass"][i], angle_deg=float(rng.uniform(28, 50)),
                   gamma_per_s=20, v_cm_s=float(rng.uniform(3, 15)),
                   h_m_cm=float(rng.uniform(6, 16)), x_p_cm=float(rng.uniform(3, 8)))
        out.append((sc, render(sc, CAM, seed=i)))
    return out


@pytest.mark.parametrize("flank", ["away", "both"])
def test_growing_piles_keep_their_numbers_and_get_the_wedge_beside(growing, flank):
    for sc, r in growing:
        res = analyze_image(r.image, response="srgb", gamma_per_s=20.0, flank=flank)
        assert res.ok, res.message
        f = res.fit
        assert "model_misfit" not in f.flags and f.model == "bcre"
        # the tail model's own numbers are those of the fit without the wedge beside it
        alone = _with_slope_error(_fit_profile(res.profile, flank=flank, model="bcre",
                                               gamma_per_s=20.0), res.profile)
        for k in ("angle_deg", "angle_err_deg", "v_cm_s", "v_err_cm_s", "x_p_cm"):
            assert getattr(f, k) == getattr(alone, k)
        # the wedge beside: a straight line through a tailed flank lies lower
        assert 0 < f.angle_deg - f.wedge_angle_deg < 8
        assert f.wedge_angle_err_deg > 0
        row = res.to_row()
        assert row["wedge_angle_deg"] == f.wedge_angle_deg
        assert abs(f.v_cm_s - sc.v_cm_s) < 0.03 * sc.v_cm_s


def test_the_wedge_model_reports_its_own_angle_as_the_wedges(growing):
    sc, r = growing[0]
    res = analyze_image(r.image, response="srgb", model="wedge")
    assert res.fit.wedge_angle_deg == res.fit.angle_deg
    assert res.fit.summary()["wedge_angle_deg"] == res.fit.angle_deg
    p = fit_profile(res.profile, model="wedge")
    assert p.wedge_angle_err_deg == p.angle_err_deg


@pytest.mark.parametrize("flank", ["away", "both"])
def test_a_bed_s_flank_begins_at_the_plateau_s_edge(flank):
    sc = ShapedScene(shape="bed", angle_deg=35, h_m_cm=6, x_p_cm=10)
    r = render_shaped(sc, CAM, seed=0)
    res = analyze_image(r.image, response="srgb", gamma_per_s=20.0, flank=flank)
    assert res.ok, res.message
    assert "plateau" in res.to_row()["flag_codes"]
    assert abs(res.profile.x_peak_cm - sc.x_p_cm) < 0.2
    assert abs(res.profile.h_m_cm - sc.h_m_cm) < 0.05
    f = res.fit
    assert "model_misfit" in f.flags
    assert abs(f.angle_deg - sc.angle_deg) < 3 * f.angle_err_deg + 0.05
    assert f.angle_err_deg < 0.5
