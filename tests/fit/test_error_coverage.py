"""The stated 1-sigma errors of v, the angle, the tail and h_m cover the truth on renders
drawn grain by grain (and stay small on the renderer's smooth silhouette)."""

import dataclasses
import math

import numpy as np
import pytest

from pilevision.calibrate import from_corners
from pilevision.calibrate.funnel import height_errors
from pilevision.fit import fit_profile
from pilevision.profile import extract_profile
from pilevision.synth import Camera, Scene, render
from pilevision.synth.grains import TEXTURES

SCENE = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, v_cm_s=10.0)
CAMERA = Camera(width=1280, height=720)


def _z_and_err(grains, seed):
    r = render(dataclasses.replace(SCENE, grains=grains), CAMERA, seed=seed)
    t = r.truth
    cal = from_corners(t.corners_px, image_size=t.image_size)
    p = extract_profile(r.image, cal)
    f = fit_profile(p, model="bcre", gamma_per_s=t.gamma_per_s)
    h_err = math.hypot(height_errors(cal, p.x_peak_cm, p.h_m_cm)[0], p.h_m_err_cm)
    d = np.array([f.v_cm_s - t.v_cm_s, f.angle_deg - t.angle_deg,
                  f.tail_length_cm - t.tail_length_cm, p.h_m_cm - t.h_m_cm])
    e = np.array([f.v_err_cm_s, f.angle_err_deg, f.tail_length_err_cm, h_err])
    return d / e, e


@pytest.mark.slow
def test_errors_cover_the_truth_on_grain_renders():
    looks = ("mono round 1 mm", "white beads 2 mm", "loose 1.5 mm", "rolling layer 1 mm")
    Z = np.array([_z_and_err(TEXTURES[k], s)[0] for k in looks for s in range(3)])
    assert np.all(np.isfinite(Z))
    # v, angle, tail length, h_m: |z| < 2 in at least 90 % of the renders (11 of 12)
    assert np.all(np.mean(np.abs(Z) < 2, axis=0) >= 11 / 12)


@pytest.mark.slow
def test_errors_stay_small_on_smooth_renders():
    rows = [_z_and_err(None, s) for s in range(3)]
    Z = np.array([z for z, _ in rows])
    E = np.array([e for _, e in rows])
    assert np.all(np.abs(Z) < 2)
    # v within 0.5 %, the angle 0.02 deg, the tail 0.05 mm, h_m 0.1 mm (1-sigma)
    assert np.all(E[:, 0] < 0.005 * SCENE.v_cm_s)
    assert np.all(E[:, 1] < 0.02)
    assert np.all(E[:, 2] < 0.005)
    assert np.all(E[:, 3] < 0.01)
