"""Transparent boxes: a cell without a dark frame, its inner edges seen as thin lines.

An acrylic box, or one framed by thin aluminium profiles, shows its inner edges as thin
lines (the plates' edges seen end-on, the profiles' inner faces) against whatever stands
behind it: a lit panel larger than the box (back-lit), or the room or a wall (front-lit,
:mod:`pilevision.synth.front`). :func:`render_box` renders such a scene with its truth:
the lines are centred on the cell's inner boundary, so the true corners are where the
lines' centre lines meet (``Truth.corners_px``, as for the framed cells).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from ..calibrate.calibration import apply_h
from .scenes import (
    Camera,
    Render,
    Scene,
    Truth,
    _camera_pipeline,
    _coverage,
    _linear_scene,
    _plain,
    _rect_coverage,
    homography,
    pile_height,
)

__all__ = ["Box", "render_box"]


@dataclass(frozen=True)
class Box:
    """How a transparent box's inner edges look.

    Parameters
    ----------
    line_width_cm : float
        Width of the line each inner edge makes (cm): 0.1-0.2 for an acrylic plate's edge,
        0.3-0.6 for a profile's face.
    line_level : float
        The line's linear level relative to what it covers: below 1 a dark line (a
        profile against a lit panel), above 1 a bright one (a plate's edge catching the
        lamp).
    extend_cm : float
        How far the lines run on beyond the corners (the box's walls go on).
    panel_margin_cm : float
        Back-lit: how far the lit panel reaches beyond the cell (the room beyond it).
    """

    line_width_cm: float = 0.15
    line_level: float = 0.3
    extend_cm: float = 3.0
    panel_margin_cm: float = 6.0

    def __post_init__(self):
        if not 0 < self.line_width_cm < 2:
            raise ValueError(f"line_width_cm must be in (0, 2), got {self.line_width_cm}")
        if not (self.line_level >= 0 and self.line_level != 1):
            raise ValueError(f"line_level must be >= 0 and not 1, got {self.line_level}")


def _cell_coords(H, width, height):
    """Cell-plane ``(x, h)`` of every pixel and the px per cm across x and h lines."""
    Hinv = np.linalg.inv(H).astype(np.float32)
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float32),
                         np.arange(height, dtype=np.float32))
    x, h = apply_h(Hinv, uu, vv)
    gx_inv, gh_inv = (1.0 / np.maximum(np.hypot(*np.gradient(f)), 1e-12) for f in (x, h))
    return x, h, gx_inv, gh_inv


def _lines(x, h, gx_inv, gh_inv, W, C, box):
    """Coverage (0-1) of the four edge lines, centred on the inner boundary."""
    hw, e = box.line_width_cm / 2, box.extend_cm
    along_x = _coverage((x + e) * gx_inv) * _coverage((W + e - x) * gx_inv)
    along_h = _coverage((h + e) * gh_inv) * _coverage((C + e - h) * gh_inv)
    cov = np.zeros_like(x)
    for d, gi, along in ((h - C, gh_inv, along_x), (h, gh_inv, along_x),
                         (x, gx_inv, along_h), (x - W, gx_inv, along_h)):
        # a band of width 2 hw: the coverage of |d| < hw, area-sampled
        c = np.clip(_coverage((hw - d) * gi) + _coverage((hw + d) * gi) - 1, 0, 1)
        cov = np.maximum(cov, c * along)
    return cov


def _funnel(scene, H, camera):
    """The funnel's coverage (as :func:`pilevision.synth.scenes._linear_scene` draws it)."""
    from .scenes import funnel_polygon_cm

    poly_cm = funnel_polygon_cm(scene)
    pu, pv = apply_h(H, poly_cm[:, 0], poly_cm[:, 1])
    m = np.zeros((camera.height, camera.width), np.uint8)
    cv2.fillPoly(m, [np.round(np.c_[pu, pv] * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
    return m.astype(np.float32) / 255.0


def render_box(scene: Scene | None = None, camera: Camera | None = None,
               box: Box | None = None, seed: int | None = 0) -> Render:
    """Render a transparent box (no dark frame: the inner edges are thin lines).

    ``scene.lighting`` "back": a lit panel behind, larger than the box, the room beyond
    it; "front": ``scene.front`` says what stands behind (a wall, the room). The truth is
    that of :func:`pilevision.synth.render` (corners on the lines' centre lines).
    """
    from .front import front_linear

    scene = dataclasses.replace(scene or Scene(), frame_cm=0.0)
    camera = camera or Camera()
    box = box or Box()
    rng = np.random.default_rng(seed)
    H = homography(scene, camera)
    W, C = scene.cell_w_cm, scene.cell_h_cm
    x, h, gx_inv, gh_inv = _cell_coords(H, camera.width, camera.height)
    if scene.lighting == "front":
        lin = front_linear(scene, camera, rng)       # frame_cm 0: the background around
    else:
        lin = _linear_scene(scene, camera, rng)
        inner = _rect_coverage(x, h, W, C, 0.0, gx_inv, gh_inv)
        panel = _rect_coverage(x, h, W, C, box.panel_margin_cm, gx_inv, gh_inv)
        xn, hn = x / W - 0.5, h / C - 0.5
        light = 0.82 * (1 + camera.gradient * (0.5 * xn - 0.35 * hn)) \
            * (1 - 0.12 * (xn ** 2 + hn ** 2))
        # outside the cell the renderer shows the room (about 0.06): the panel instead,
        # except where the funnel hangs in front of it
        funnel = _funnel(scene, H, camera)
        add = (1 - inner) * panel * (light - 0.06) * (1 - funnel)
        r2 = ((x * 0 + np.arange(camera.width)[None, :] - camera.width / 2) ** 2
              + (np.arange(camera.height)[:, None] - camera.height / 2) ** 2) \
            / ((camera.width / 2) ** 2 + (camera.height / 2) ** 2)
        add *= 1 - camera.vignetting * r2
        lin = lin + add[..., None].astype(np.float32)
    cov = _lines(x, h, gx_inv, gh_inv, W, C, box)
    lin = lin * (1 - cov * (1 - box.line_level))[..., None].astype(np.float32)
    image, encoded = _camera_pipeline(lin.astype(np.float32), camera, rng)
    cu, cv_ = apply_h(H, np.array([0, W, W, 0.0]), np.array([C, C, 0, 0.0]))
    xs = np.arange(0.0, W + 1e-9, 0.01)
    truth = Truth(scene=_plain(scene), camera=_plain(camera), seed=seed, H_cm2px=H,
                  corners_px=np.c_[cu, cv_], funnel_outlet_cm=(scene.x_p_cm,
                                                               scene.outlet_h_cm),
                  image_size=(camera.width, camera.height), profile_x_cm=xs,
                  profile_h_cm=pile_height(xs, scene))
    return Render(image=image, encoded=encoded, truth=truth)
