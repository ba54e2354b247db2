"""Front-lit scenes: the cell lit from the camera's side, the pile seen by the light it
reflects against whatever stands behind the cell.

The geometry (cell, frame, pile, stream, funnel) and the truth are those of the backlit
scenes (:mod:`pilevision.synth.scenes`); what changes is the light. Each pixel's linear
value is the lamp's illumination (a broad hotspot with a smooth falloff) times the
reflectance of what the pixel sees: the grains (an albedo, a colour, a granular texture of
the given grain size with darker gaps between grains), the background seen through the
cell (:data:`BACKGROUNDS`), or the dark frame; soft specular reflections of the lamps on
the front plate are added on top, over the pile too. Edges are area-sampled as in the
backlit renderer, so the true surface is still the 50 % crossing of linear intensity
between the local pile level and the local background.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["FrontLight", "BACKGROUNDS", "front_linear"]

#: what stands behind the cell: "dark board" (black card or cloth), "grey wall" (a plain
#: wall or a white board in dimmer light) and "room" (the laboratory seen through the
#: transparent cell: large out-of-focus shapes of many levels and colours, with edges)
BACKGROUNDS = ("dark board", "grey wall", "room")


@dataclass(frozen=True)
class FrontLight:
    """How a front-lit scene looks (used with ``Scene(lighting="front")``).

    Parameters
    ----------
    albedo : float
        Linear reflectance of the grains (0.8 white beads or sugar, 0.1 dark grains).
    colour : tuple of float
        Relative (R, G, B) tint of the grains (multiplied into the albedo; grey renders use
        its luma).
    background : str
        One of :data:`BACKGROUNDS`.
    background_level : float or None
        Mean linear reflectance of the background; default by kind (0.04 dark board, 0.35
        grey wall, 0.25 room).
    grain_mm : float or None
        Grain size (mm) of the pile's texture; default the material's.
    texture : float
        Relative contrast of the granular texture (gaps between grains are darker).
    speculars : int
        Number of soft bright reflections of the lamps on the front plate.
    specular_level : float
        Peak linear level added by a reflection.
    falloff : float
        Relative drop of the illumination from the lamp's hotspot to the image corners.
    reflection : float
        Level of the laboratory behind the camera reflected by the front plate, over the
        whole cell, the pile too (relative to a lit white: 0.04-0.08 for acrylic, 0 none):
        large soft shapes of many levels and colours, further out of focus than the room
        behind the cell.
    """

    albedo: float = 0.8
    colour: tuple = (1.0, 1.0, 1.0)
    background: str = "dark board"
    background_level: float | None = None
    grain_mm: float | None = None
    texture: float = 0.3
    speculars: int = 2
    specular_level: float = 0.12
    falloff: float = 0.3
    reflection: float = 0.0

    def __post_init__(self):
        if self.background not in BACKGROUNDS:
            raise ValueError(f"background must be one of {BACKGROUNDS}, "
                             f"got {self.background!r}")
        if not 0 < self.albedo <= 1:
            raise ValueError(f"albedo must be in (0, 1], got {self.albedo}")
        if len(self.colour) != 3:
            raise ValueError(f"colour must be (R, G, B), got {self.colour!r}")
        object.__setattr__(self, "colour", tuple(float(c) for c in self.colour))
        if not 0 <= self.reflection < 1:
            raise ValueError(f"reflection must be in [0, 1), got {self.reflection}")

    @property
    def level(self) -> float:
        """The background's mean linear reflectance."""
        if self.background_level is not None:
            return float(self.background_level)
        return {"dark board": 0.04, "grey wall": 0.35, "room": 0.25}[self.background]


def _map(H, x, y):
    """Points through the homography ``H`` (the projective map, elementwise)."""
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    return (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w


def _background(fl: FrontLight, shape, rng, colour: bool) -> np.ndarray:
    """Reflectance (rows, cols, 3) of what stands behind the cell, in image coordinates."""
    from .scenes import _smooth_noise

    rows, cols = shape
    base = fl.level
    small = _smooth_noise(rng, (max(rows // 32, 2), max(cols // 32, 2)), 2.0)
    slow = cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)
    if fl.background == "dark board":
        grey = base * (1 + 0.08 * slow)
        return np.repeat(grey[..., None], 3, axis=2).astype(np.float32)
    if fl.background == "grey wall":
        vv = np.linspace(-0.5, 0.5, rows, dtype=np.float32)[:, None]
        grey = base * (1 + 0.15 * vv + 0.05 * slow)
        return np.repeat(grey[..., None], 3, axis=2).astype(np.float32)
    # the room: out-of-focus shapes (shelves, boxes, a door, a window) of many levels
    out = np.empty((rows, cols, 3), np.float32)
    out[:] = (base * (1 + 0.2 * slow))[..., None]
    for _ in range(int(rng.integers(14, 22))):
        w, h = rng.uniform(0.05, 0.45) * cols, rng.uniform(0.05, 0.6) * rows
        u, v = rng.uniform(-0.1, 1.0) * cols, rng.uniform(-0.1, 1.0) * rows
        lvl = base * rng.uniform(0.25, 2.0)
        tint = rng.uniform(0.75, 1.25, 3) if colour else np.ones(3)
        pts = np.array([[u, v], [u + w, v + rng.normal(0, 0.05) * h],
                        [u + w, v + h], [u + rng.normal(0, 0.05) * w, v + h]])
        m = np.zeros((rows, cols), np.uint8)
        cv2.fillPoly(m, [np.round(pts * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
        m = m.astype(np.float32)[..., None] / 255.0
        out = out * (1 - m) + m * (lvl * tint).astype(np.float32)
    # out of focus: the camera focuses on the cell
    out = cv2.GaussianBlur(out, (0, 0), max(1.0, 0.004 * cols))
    return np.clip(out, 0.0, 0.9)


def _grain_texture(rng, shape, grain_px, contrast):
    """Multiplicative granular texture: bright grains of ``grain_px`` with darker gaps."""
    from .scenes import _smooth_noise

    n = _smooth_noise(rng, shape, max(grain_px / 3.0, 0.4))
    # |n| small between the crests of the field: the gaps between grains
    t = 1.0 + contrast * (np.tanh(1.5 * n) - 1.4 * np.exp(-4.0 * n ** 2) + 0.6)
    return np.clip(t, 0.2, None).astype(np.float32)


def _geometry(scene, camera) -> dict:
    """Cell-plane coordinates of every pixel and the coverages of the frame, the cell and
    the pile (area-sampled as in :func:`pilevision.synth.scenes._linear_scene`)."""
    from .scenes import _coverage, _local_scale, _signed_distance_px, homography, pile_height

    H = homography(scene, camera)
    Hinv = np.linalg.inv(H).astype(np.float32)
    uu, vv = np.meshgrid(np.arange(camera.width, dtype=np.float32),
                         np.arange(camera.height, dtype=np.float32))
    x, h = _map(Hinv, uu, vv)
    gx_inv, gh_inv = (1.0 / np.maximum(np.hypot(*np.gradient(f)), 1e-12) for f in (x, h))
    W, C, fr = scene.cell_w_cm, scene.cell_h_cm, scene.frame_cm
    inner = np.ones_like(x)
    for g, gi in ((x, gx_inv), (W - x, gx_inv), (h, gh_inv), (C - h, gh_inv)):
        inner *= _coverage(g * gi)
    outer = np.ones_like(x)
    for g, gi in ((x + fr, gx_inv), (W + fr - x, gx_inv), (h + fr, gh_inv),
                  (C + fr - h, gh_inv)):
        outer *= _coverage(g * gi)
    xs = np.linspace(0.0, W, 40001)
    g_pile = np.interp(np.clip(x, 0.0, W), xs, pile_height(xs, scene)) - h
    band = np.clip(_coverage(_signed_distance_px(g_pile)) - (1 - _coverage(h * gh_inv)),
                   0.0, None)
    return {"H": H, "x": x, "h": h, "inner": inner, "outer": outer,
            "pile_cov": np.minimum(band, inner),
            "scale": float(np.mean(_local_scale(H, W / 2, C / 2)))}


def front_linear(scene, camera, rng) -> np.ndarray:
    """Linear-light image (H, W, 3) of a front-lit scene, before blur and noise."""
    from .scenes import MATERIAL_LOOKS, _draw_dots, _smooth_noise, pile_height

    fl = scene.front
    g = _geometry(scene, camera)
    x, h, inner, outer, pile_cov, scale = (g[k] for k in ("x", "h", "inner", "outer",
                                                           "pile_cov", "scale"))
    h_img, w_img = x.shape
    W, C = scene.cell_w_cm, scene.cell_h_cm
    grain_mm = fl.grain_mm or MATERIAL_LOOKS[scene.material.lower()]["grain_mm"]
    grain_px = max(grain_mm / 10 * scale, 0.6)
    colour = camera.colour
    tint = np.asarray(fl.colour, float)
    if not colour:
        tint = np.full(3, float(tint @ np.array([0.2126, 0.7152, 0.0722])))
    bg = _background(fl, (h_img, w_img), rng, colour)
    frame_r = 0.05 * (1 + 0.05 * _smooth_noise(rng, (h_img, w_img), 3.0))
    tex = _grain_texture(rng, (h_img, w_img), grain_px, fl.texture)
    # shading across the pile: grains lower in the heap get a little less light
    shade = 1.0 - 0.1 * np.clip(pile_height(np.clip(x, 0, W), scene) - h, 0, None) / C
    grains = fl.albedo * tex * shade

    # what hangs in front: the stream and airborne grains (grain coloured)
    occl = np.zeros((h_img, w_img), np.float32)
    outlet = scene.outlet_h_cm
    if scene.stream and outlet > scene.h_m_cm:
        half = scene.stream_width_cm / 2
        cov = np.clip(0.5 + (half - np.abs(x - scene.x_p_cm)) * scale, 0, 1) \
            * np.clip(0.5 + (h - scene.h_m_cm + 0.1) * scale, 0, 1) \
            * np.clip(0.5 + (outlet + 0.5 - h) * scale, 0, 1)
        occl = np.maximum(occl, 0.85 * cov)
        k = scene.airborne_grains
        ax = scene.x_p_cm + rng.normal(0, 0.6, k)
        ah = rng.uniform(scene.h_m_cm + 0.3, outlet, k)
        cu, cv_ = _map(g["H"], ax, ah)
        r = rng.uniform(0.4, 0.7, cu.size) * grain_px
        occl = np.maximum(occl, 0.9 * _draw_dots((h_img, w_img), zip(cu, cv_), r))
    occl *= inner

    ref = np.empty((h_img, w_img, 3), np.float32)
    frac = pile_cov / np.maximum(inner, 1e-6)
    for c in range(3):
        cell = bg[..., c] * (1 - frac) + grains * tint[c] * frac
        cell = cell * (1 - occl) + occl * fl.albedo * tint[c] * tex
        ref[..., c] = bg[..., c] * (1 - outer) + frame_r * (outer - inner) + cell * inner
    # the lamp: a broad hotspot above the cell's middle, falling off to the corners
    vv, uu = np.mgrid[0:h_img, 0:w_img].astype(np.float32)
    cu0, cv0 = w_img * rng.uniform(0.35, 0.65), h_img * rng.uniform(0.2, 0.5)
    r2 = ((uu - cu0) ** 2 + (vv - cv0) ** 2) / (0.25 * (w_img ** 2 + h_img ** 2))
    illum = 0.95 * (1 - fl.falloff * np.clip(r2, 0, 1.5) / 1.5)
    out = ref * illum[..., None]
    # soft reflections of the lamps on the front plate (over the pile too)
    for _ in range(fl.speculars):
        su, sv = rng.uniform(0.1, 0.9) * w_img, rng.uniform(0.15, 0.85) * h_img
        sa, sb = rng.uniform(0.04, 0.12) * w_img, rng.uniform(0.04, 0.15) * h_img
        spot = fl.specular_level * np.exp(-0.5 * (((uu - su) / sa) ** 2 + ((vv - sv) / sb) ** 2))
        out += (spot * inner)[..., None]
    if fl.reflection > 0:
        # the laboratory behind the camera, reflected by the front plate (twice as far
        # as the room behind the cell: further out of focus)
        from dataclasses import replace

        lab = _background(replace(fl, background="room", background_level=1.0),
                          (h_img, w_img), rng, colour)
        lab = cv2.GaussianBlur(lab, (0, 0), max(2.0, 0.012 * w_img))
        out += (fl.reflection * lab * inner[..., None]).astype(np.float32)
    # the funnel: a dark cone above the cell
    from .scenes import funnel_polygon_cm

    poly_cm = funnel_polygon_cm(scene)
    pu, pv = _map(g["H"], poly_cm[:, 0], poly_cm[:, 1])
    funnel = np.zeros((h_img, w_img), np.uint8)
    cv2.fillPoly(funnel, [np.round(np.c_[pu, pv] * 16).astype(np.int32)], 255,
                 cv2.LINE_AA, 4)
    funnel = funnel.astype(np.float32)[..., None] / 255.0
    out = out * (1 - funnel) + 0.03 * funnel
    # the lens's vignetting (as the backlit renderer's)
    r2 = ((uu - w_img / 2) ** 2 + (vv - h_img / 2) ** 2) / ((w_img / 2) ** 2 + (h_img / 2) ** 2)
    out *= (1 - camera.vignetting * r2)[..., None].astype(np.float32)
    return np.clip(out, 0.0, None).astype(np.float32)
