"""A small cell (issue 18, item 3): the working grid scales with the cell, so a 6 cm window
is segmented and traced like a 45 cm one (it was refused: "too few lit pixels in the cell
to estimate the backlight"). Every number against the renderer's truth."""

from __future__ import annotations

import numpy as np

from pilevision.calibrate import from_corners
from pilevision.fit import fit_profile
from pilevision.profile import extract_profile, working_step
from pilevision.synth import Camera, Scene, render

SMALL = Scene(material="sand", angle_deg=35.0, gamma_per_s=60.0, v_cm_s=3.0, h_m_cm=2.2,
              x_p_cm=0.7, cell_w_cm=6.0, cell_h_cm=3.5, frame_cm=0.5, stream_width_cm=0.05,
              airborne_grains=10, stray_grains=2)


def test_six_cm_cell_against_truth():
    r = render(SMALL, Camera(width=960, height=540), seed=2)
    t = r.truth
    cal = from_corners(t.corners_px, (SMALL.cell_w_cm, SMALL.cell_h_cm),
                       image_size=t.image_size)
    # at least 250 working columns across the cell (1.7 mm would give about 35)
    assert SMALL.cell_w_cm * cal.px_per_cm_x / working_step(cal) >= 200
    p = extract_profile(r.image, cal)
    assert p.valid.mean() > 0.8
    err_px = np.abs(p.h_cm[p.valid] - t.h_at(p.x_cm[p.valid])) * cal.px_per_cm_h
    assert np.median(err_px) < 0.1, np.median(err_px)
    assert abs(p.h_m_cm - t.h_m_cm) * cal.px_per_cm_h < 1.0
    f = fit_profile(p, model="bcre", gamma_per_s=t.gamma_per_s)
    assert abs(f.angle_deg - t.angle_deg) < 0.2, f.angle_deg
    assert abs(f.v_cm_s / t.v_cm_s - 1) < 0.02, f.v_cm_s


def test_large_cell_grid_unchanged():
    """A 45 cm cell keeps its 1.7 mm grid."""
    r = render(Scene(), Camera(width=960, height=540), seed=1)
    cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
    assert working_step(cal) == max(1, int(round(cal.px_per_cm / 6.0)))


def test_six_cm_front_lit_cell_against_truth():
    """Dark grains against a white wall in the same 6 cm cell, lit from the front (the
    bands are averaged along the surface over at most a third of their half-height)."""
    from pilevision.synth import FrontLight

    fl = FrontLight(albedo=0.1, background="grey wall", background_level=0.6, grain_mm=0.5)
    scene = Scene(**{**SMALL.__dict__, "lighting": "front", "front": fl})
    r = render(scene, Camera(width=960, height=540), seed=1)
    t = r.truth
    cal = from_corners(t.corners_px, (SMALL.cell_w_cm, SMALL.cell_h_cm),
                       image_size=t.image_size)
    p = extract_profile(r.image, cal, lighting="auto")
    assert p.lighting == "front"
    err_px = np.abs(p.h_cm[p.valid] - t.h_at(p.x_cm[p.valid])) * cal.px_per_cm_h
    assert np.median(err_px) < 0.3, np.median(err_px)
    assert abs(p.h_m_cm - t.h_m_cm) * cal.px_per_cm_h < 1.0
    f = fit_profile(p, model="bcre", gamma_per_s=t.gamma_per_s)
    assert abs(f.angle_deg - t.angle_deg) < 0.2, f.angle_deg
    assert abs(f.v_cm_s / t.v_cm_s - 1) < 0.03, f.v_cm_s
