"""Transparent boxes: the inner edges thin lines against a lit panel, a wall or the room
(:func:`pilevision.synth.box.render_box`), found by :func:`pilevision.calibrate.thin.find_box`
(and by ``find_cell``, which falls back to it without a dark frame)."""

import functools

import numpy as np
import pytest

from pilevision.calibrate import find_cell
from pilevision.synth import Camera, FrontLight, Scene
from pilevision.synth.box import Box, render_box

CAMERA = Camera(width=1280, height=720, fill=0.8)
CASES = {
    "back-lit panel, dark acrylic edges": (Scene(), Box()),
    "front-lit grey wall, dark profiles": (
        Scene(lighting="front", front=FrontLight(background="grey wall", albedo=0.15)),
        Box(line_level=0.3, line_width_cm=0.4)),
    "front-lit room, bright plate edges": (
        Scene(lighting="front", front=FrontLight(background="room", albedo=0.15)),
        Box(line_level=2.5)),
}


@functools.cache
def _render(name, seed=1):
    scene, box = CASES[name]
    return render_box(scene, CAMERA, box, seed=seed)


@pytest.mark.parametrize("name", list(CASES))
def test_box_corners_within_a_third_of_a_pixel(name):
    r = _render(name)
    cal = find_cell(r.image, response="srgb", source="box.jpg")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert np.median(err) < 0.3 and err.max() < 0.5, err
    t = r.truth
    x, h = cal.px_to_cm(*t.cm_to_px(np.array([10.0, 30.0]), np.array([5.0, 15.0])))
    np.testing.assert_allclose(np.r_[x, h], [10, 30, 5, 15], atol=0.5 / cal.px_per_cm)


def test_a_frame_without_lines_still_fails_with_the_frames_reason():
    from pilevision.errors import CalibrationError

    img = np.full((360, 640), 200, np.uint8)
    with pytest.raises(CalibrationError, match="uniform"):
        find_cell(img)


@pytest.mark.parametrize("width, height, seed", [(640, 360, 0), (640, 360, 1), (960, 540, 0),
                                                 (960, 540, 1)])
def test_small_images_of_a_box_are_found_to_a_third_of_a_pixel(width, height, seed):
    """At these sizes a step (the pile's flank, the panel's border) out-scored the thin
    lines at the widest line width searched, and the cell was refused; the lines seen at
    full resolution decide now (``thin._best_seen``)."""
    r = render_box(Scene(), Camera(width=width, height=height, fill=0.8), Box(), seed=seed)
    cal = find_cell(r.image, response="srgb", source="box.jpg")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert np.median(err) < 0.3 and err.max() < 0.5, err


def test_a_room_behind_a_small_box_is_no_dark_frame():
    """A room whose dark wall frames the lit plate looked like a framed cell of the wrong
    aspect at 640x360 and stopped the search; the thin lines are looked for then too."""
    scene, box = CASES["front-lit room, bright plate edges"]
    r = render_box(scene, Camera(width=640, height=360, fill=0.8), box, seed=1)
    cal = find_cell(r.image, response="srgb", source="box.jpg")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert np.median(err) < 0.3, err


def _vignetted(name, width, height, seed, vignetting):
    scene, box = CASES[name]
    cam = (Camera(width=width, height=height, fill=0.8, vignetting=vignetting)
           if seed % 2 == 0 else
           Camera(width=width, height=height, fill=0.8, vignetting=vignetting,
                  rotation_deg=-2.0, keystone=(-0.02, 0.01)))
    return render_box(scene, cam, box, seed=seed)


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("seed", [2, 3])
def test_a_vignetted_box_is_found_on_every_background(name, seed):
    """A lens darkening the corners by a stop (vignetting 0.5) and a room behind whose
    shapes end next to the lines: each line's edges are taken against the level just
    outside it, on profiles sized to its measured width (a bottom corner before a room was
    2.4 px off at 640x360 with levels taken at the ends of profiles sized for 8 px)."""
    r = _vignetted(name, 640, 360, seed, 0.5)
    cal = find_cell(r.image, response="srgb", source="box.jpg")
    err = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
    assert np.median(err) < 0.3 and err.max() < 1.0, err


@pytest.mark.slow
@pytest.mark.parametrize("vignetting", [0.0, 0.3, 0.5])
@pytest.mark.parametrize("name", list(CASES))
def test_boxes_at_720p_under_every_vignetting(name, vignetting):
    """Before a room the pile lies under half of the floor's line: the line's depth, one
    for the whole line, sets each edge's level against its own side (with the core's
    level instead the bottom corners were up to 0.7 px off at 1280x720)."""
    errs = []
    for seed in (0, 1):
        r = _vignetted(name, 1280, 720, seed, vignetting)
        cal = find_cell(r.image, response="srgb", source="box.jpg")
        errs.append(np.hypot(*(cal.corners_px - r.truth.corners_px).T))
    err = np.concatenate(errs)
    assert np.median(err) < 0.3 and err.max() < 0.6, err
