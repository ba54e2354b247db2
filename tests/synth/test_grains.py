"""Piles drawn grain by grain (pilevision.synth.grains): the truth and where it lies."""

import numpy as np
import pytest

from pilevision.calibrate.calibration import apply_h
from pilevision.synth.grains import TEXTURES, Grains
from pilevision.synth.scenes import Camera, Scene, Truth, homography, pile_height, render

SCENE = dict(material="sand", angle_deg=39.0, gamma_per_s=20.0, v_cm_s=10.0)
#: noise-free, square-on, evenly lit: the linear image is the pile's light alone
CLEAN = Camera(width=640, height=360, rotation_deg=0.0, keystone=(0.0, 0.0), gradient=0.0,
               vignetting=0.0, photons=0, noise=0.0, blur_px=0.0, fmt="png",
               response="linear")


def test_the_truth_is_the_smooth_scenes_and_round_trips():
    g = TEXTURES["glass beads 2 mm"]
    r = render(Scene(**SCENE, grains=g), Camera(width=640, height=360), seed=3)
    smooth = render(Scene(**SCENE), Camera(width=640, height=360), seed=3)
    np.testing.assert_array_equal(r.truth.profile_h_cm, smooth.truth.profile_h_cm)
    back = Truth.from_json(r.truth.to_json())
    assert back._scene.grains == g
    assert not np.array_equal(r.image, smooth.image)


@pytest.mark.parametrize("bad", [dict(sizes="tri"), dict(shape="cubic"), dict(packing=0.1),
                                 dict(opacity=0.0), dict(lens=1.5), dict(colour=(1, 1))])
def test_bad_looks_are_refused(bad):
    with pytest.raises(ValueError):
        Grains(**bad)


def _occupancy_crossing_px(grains, seed):
    """Depth (px, + below the truth) where the mean occupancy over the flank, from the
    noise-free linear image, falls to half the bulk's."""
    sc = Scene(**SCENE, grains=grains, stream=False, stray_grains=0)
    r = render(sc, CLEAN, seed=seed, keep_linear=True)
    lin = r.linear[..., 1].astype(float)
    vv, uu = np.mgrid[0:CLEAN.height, 0:CLEAN.width].astype(float)
    x, h = apply_h(np.linalg.inv(homography(sc, CLEAN)), uu, vv)
    d = (pile_height(x, sc) - h) * r.truth.px_per_cm
    sel = (x > 6) & (x < 20) & (h > 0.5)
    edges = np.arange(-6, 6.01, 0.5)
    k = np.digitize(d[sel], edges)
    m = np.array([lin[sel][k == i].mean() for i in range(1, edges.size)])
    c = 0.5 * (edges[1:] + edges[:-1])
    occ = (m[c < -4].mean() - m) / (m[c < -4].mean() - m[(c > 3.5)].mean())
    j = int(np.flatnonzero(occ >= 0.5)[0])
    return c[j - 1] + (0.5 - occ[j - 1]) / (occ[j] - occ[j - 1]) * (c[j] - c[j - 1])


@pytest.mark.parametrize("name", ["mono round 1 mm", "elongated 1.2 mm", "glass beads 2 mm",
                                  "loose 1.5 mm"])
def test_the_mean_occupancy_falls_to_half_at_the_true_surface(name):
    # every look, every size: the truth is where the grains' mean occupancy is half the
    # bulk's (over 3 seeds; one flank's realisation wanders by a few tenths of a pixel)
    got = [_occupancy_crossing_px(TEXTURES[name], s) for s in range(3)]
    assert abs(np.mean(got)) < 0.25, got
