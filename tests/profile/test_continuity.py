"""The traced surface is one connected curve: stretches that step off it are dropped.

Unit checks of :func:`pilevision.profile.continuity.detached_stretches` on profiles drawn
here (a 38 deg heap, 0.04 cm between points, like a 1280x720 trace of a 45 cm cell), and
one front-lit render where a falling bead beside the stream is traced as surface without
the rule (white beads before a room, seed 2: h_m 10 mm high).
"""

from __future__ import annotations

import math

import numpy as np

from pilevision.calibrate import from_corners
from pilevision.profile import extract_profile
from pilevision.profile.continuity import detached_stretches
from pilevision.synth import Camera, FrontLight, Scene, render

X = np.arange(0.0, 30.0, 0.04)
TAN = math.tan(math.radians(38.0))


def _heap(x_p=10.0, h_m=12.0):
    return np.maximum(h_m - TAN * np.abs(X - x_p), 0.0)


def test_a_clean_heap_keeps_every_point():
    h = _heap() + np.random.default_rng(1).normal(0, 0.01, X.size)
    assert not detached_stretches(X, h, np.ones(X.size, bool), 0.3, 0.3).any()


def test_a_heap_with_its_apex_hidden_keeps_every_point():
    h = _heap()
    valid = np.abs(X - 10.0) > 1.0         # the stream hides 2 cm around the apex
    assert not detached_stretches(X, h, valid, 0.3, 0.3).any()


def test_a_patch_above_the_flank_is_dropped():
    h = _heap()
    patch = (X > 15.0) & (X < 15.5)        # the room behind the cell, 1 cm above the flank
    h = np.where(patch, h + 1.0, h)
    drop = detached_stretches(X, h, np.ones(X.size, bool), 0.3, 0.3)
    assert np.array_equal(drop, patch)


def test_a_dip_into_the_pile_is_dropped():
    h = _heap()
    dip = (X > 20.0) & (X < 20.3) & (h > 0)
    h = np.where(dip, h - 0.8, h)
    drop = detached_stretches(X, h, np.ones(X.size, bool), 0.3, 0.3)
    assert np.array_equal(drop, dip)


def test_a_grain_beside_the_hidden_apex_is_dropped():
    h = _heap()
    valid = np.abs(X - 10.0) > 1.0
    grain = (X > 11.0) & (X < 11.2)        # next to the stream, 3 cm above the flank
    h = np.where(grain, h + 3.0, h)
    drop = detached_stretches(X, h, valid, 0.3, 0.3)
    assert np.array_equal(drop, grain & valid)


def test_a_step_under_the_tolerance_is_kept():
    h = _heap()
    bump = (X > 15.0) & (X < 15.5)
    h = np.where(bump, h + 0.2, h)         # a grain resting on the flank
    assert not detached_stretches(X, h, np.ones(X.size, bool), 0.3, 0.3).any()


def test_a_falling_bead_beside_the_stream_is_not_the_apex():
    fl = FrontLight(albedo=0.8, background="room", grain_mm=3.0)
    r = render(Scene(lighting="front", front=fl, material="glass", angle_deg=38.0,
                     v_cm_s=9.0), Camera(width=1280, height=720), seed=2)
    t = r.truth
    p = extract_profile(r.image, from_corners(t.corners_px, image_size=t.image_size),
                        lighting="front")
    assert abs(p.h_m_cm - t.h_m_cm) < 0.1, (p.h_m_cm, t.h_m_cm)
    err = np.abs(p.h_cm[p.valid] - t.h_at(p.x_cm[p.valid]))
    assert err.max() < 0.3, err.max()
