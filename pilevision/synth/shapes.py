"""Piles of other shapes than a growing heap, with their truth: a collapse deposit, a
flat-topped bed, a pile poured in the middle of the cell or against the right wall, and
any render mirrored left to right.

A deposit or a bed has straight flanks and no tail: the wedge describes them, a tail
model does not (the fit says so, flag ``model_misfit``). :class:`ShapedScene` is a
:class:`~pilevision.synth.scenes.Scene` whose surface is one of :data:`SHAPES`:

- ``"deposit"``: a heap left by a collapse, its top rounded (a circular arc of radius
  ``top_radius_cm`` tangent to both flanks), straight flanks at ``angle_deg`` on both
  sides of ``x_p_cm`` (the left one down to the wall), ending sharply on the floor;
- ``"bed"``: a flat-topped bed, level at ``h_m_cm`` from the left wall to ``x_p_cm``,
  then a straight slope at ``angle_deg`` down to the floor;
- ``"centre"``: the growing heap of :class:`Scene` (the model's tail) on *both* sides of
  a peak poured at ``x_p_cm``, as a pour in the middle of the cell makes it.

:func:`mirror` flips a render left to right (a pour at the right wall from one at the
left), the truth with it: ``x -> W - x``.

Examples
--------
>>> from pilevision.synth import Camera
>>> from pilevision.synth.shapes import ShapedScene, render_shaped
>>> r = render_shaped(ShapedScene(shape="bed", angle_deg=33, h_m_cm=6, x_p_cm=12),
...                   Camera(width=640, height=360), seed=1)
>>> float(r.truth.h_at(5.0)), round(float(r.truth.h_at(12 + 6 / 0.6494)), 3)
(6.0, 0.0)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..fit.models import h_of_s
from .scenes import Render, Scene, Truth, render

__all__ = ["SHAPES", "ShapedScene", "ShapedTruth", "render_shaped", "mirror", "mirror_x"]

SHAPES = ("deposit", "bed", "centre")


@dataclass(frozen=True)
class ShapedScene(Scene):
    """A :class:`Scene` whose surface is ``shape`` (see the module notes).

    Parameters
    ----------
    shape : {"deposit", "bed", "centre"}
    top_radius_cm : float
        The deposit's rounded top: radius of the arc joining its two flanks (cm).
    """

    shape: str = "deposit"
    top_radius_cm: float = 3.0
    model: str = "wedge"
    stream: bool = False
    airborne_grains: int = 0

    def __post_init__(self):
        super().__post_init__()
        if self.shape not in SHAPES:
            raise ValueError(f"shape must be one of {SHAPES}, got {self.shape!r}")
        if not (self.top_radius_cm >= 0 and math.isfinite(self.top_radius_cm)):
            raise ValueError(f"top_radius_cm must be >= 0, got {self.top_radius_cm!r}")

    def surface_height(self, x_cm) -> np.ndarray:
        """The surface height (cm) at ``x_cm`` (inside the cell)."""
        x = np.asarray(x_cm, dtype=float)
        t, hm, xp = self.t_r, self.h_m_cm, self.x_p_cm
        s = x - xp
        if self.shape == "bed":
            return np.where(s <= 0, hm, np.clip(hm - t * s, 0.0, None))
        if self.shape == "centre":
            return h_of_s(np.abs(s), h_m=hm, t_r=t, a=self.a_cm)
        # deposit: a cone |s| at slope t with its apex rounded by an arc of radius R
        # tangent to both flanks (the arc's centre below the apex on the axis)
        R = self.top_radius_cm
        cone = hm - t * np.abs(s)
        if R <= 0:
            return np.clip(cone, 0.0, None)
        th = math.atan(t)
        half = R * math.sin(th)                   # the arc spans |s| <= R sin(theta)
        yc = hm - R / math.cos(th)                # the arc's centre
        arc = yc + np.sqrt(np.clip(R * R - s * s, 0.0, None))
        return np.clip(np.where(np.abs(s) <= half, arc, cone), 0.0, None)

    @property
    def top_cm(self) -> float:
        """The highest point of the surface (cm): below ``h_m_cm`` for a rounded deposit."""
        if self.shape != "deposit" or self.top_radius_cm <= 0:
            return float(self.h_m_cm)
        return float(self.h_m_cm - self.top_radius_cm * (1 / math.cos(math.atan(self.t_r))
                                                          - 1))


@dataclass(frozen=True)
class ShapedTruth(Truth):
    """The :class:`Truth` of a :class:`ShapedScene` render (its scene dict has the shape's
    fields; ``h_at`` and the derived values come from the shaped scene)."""

    @property
    def _scene(self) -> ShapedScene:
        return ShapedScene(**self.scene)

    @property
    def shape(self) -> str:
        return self.scene["shape"]

    @property
    def top_cm(self) -> float:
        return self._scene.top_cm


def render_shaped(scene: ShapedScene, camera=None, seed: int | None = 0) -> Render:
    """:func:`~pilevision.synth.scenes.render` of a :class:`ShapedScene` (truth a
    :class:`ShapedTruth`)."""
    if not isinstance(scene, ShapedScene):
        raise TypeError(f"scene must be a ShapedScene, got {type(scene).__name__}")
    r = render(scene, camera, seed)
    t = r.truth
    truth = ShapedTruth(**{f.name: getattr(t, f.name) for f in dataclasses.fields(t)})
    return dataclasses.replace(r, truth=truth)


def mirror(r: Render) -> Render:
    """``r`` flipped left to right, its truth with it: the cell's x runs ``W - x`` of the
    original's (corners, homography, profile and pour point mirrored). The truth's scene
    keeps the original's numbers: compare positions through ``mirror_x``."""
    img = np.ascontiguousarray(r.image[:, ::-1])
    t = r.truth
    w_px = int(t.image_size[0])
    W = float(t.scene["cell_w_cm"])
    # u' = (w - 1) - u, x' = W - x: H' = F_px H F_cm
    F_px = np.array([[-1.0, 0, w_px - 1], [0, 1.0, 0], [0, 0, 1.0]])
    F_cm = np.array([[-1.0, 0, W], [0, 1.0, 0], [0, 0, 1.0]])
    H = F_px @ np.asarray(t.H_cm2px) @ F_cm
    c = np.asarray(t.corners_px)
    corners = np.c_[(w_px - 1) - c[[1, 0, 3, 2], 0], c[[1, 0, 3, 2], 1]]
    x = np.asarray(t.profile_x_cm)
    truth = dataclasses.replace(
        t, H_cm2px=H / H[2, 2], corners_px=corners,
        funnel_outlet_cm=(W - t.funnel_outlet_cm[0], t.funnel_outlet_cm[1]),
        profile_x_cm=(W - x)[::-1].copy(), profile_h_cm=np.asarray(t.profile_h_cm)[::-1].copy())
    return dataclasses.replace(r, image=img, encoded=b"", truth=truth)


def mirror_x(x_cm, W_cm: float):
    """The mirrored image's x of the original's ``x_cm`` (``W - x``)."""
    return W_cm - np.asarray(x_cm, float)
