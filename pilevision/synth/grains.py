"""Piles drawn grain by grain: size distribution, shape, colour, packing, translucency.

A backlit quasi-2D pile seen by a camera is a silhouette of grains: coarse beads leave bright
gaps between them near the surface, glass beads pass light through their centres and show a
dark rim, white grains reflect the room's light, and the surface is a fuzzy layer of grains
rather than a line. :class:`Grains` describes such a look; :func:`grain_opacity` draws it
for :func:`pilevision.synth.scenes.render` (``Scene(grains=Grains(...))``).

Where the surface of a packing is
---------------------------------
A pile of grains has no sharp surface: its *mean occupancy* (the share of the cell plane
covered by grains, averaged along the surface) falls from the bulk value to zero over about
a grain. The surface h(x) of the truth is the middle of that transition: the height where
the mean occupancy is half its bulk value, which is also the equal-area (Gibbs) surface that
keeps the pile's area. The grains are drawn so that this holds for every look: their
centres lie below h(x) in strips of touching grains, each strip at a random phase (so the
top grains straddle h, their centres plus radius making the envelope a fraction of a grain
above it, and the centres lie at every depth equally often), every grain is symmetric
about its centre and grains never overlap;
then the mean occupancy at a height d below the surface is the bulk value times the
grains' vertical profile convolved with a step at d = 0, which is symmetric about d = 0.
Vacancies (``packing``) are drawn independently of depth; the rolling layer (``fuzz``)
lifts grains from a depth d to the same height d above the surface, which keeps the
transition symmetric. Grains rest on the floor: one that would reach below it sits on it
instead, kept with the chance of the share of it that lay above the floor, so that where
the tail is thinner than a grain it is a sparse layer of whole grains on the floor whose
area per length is, on average, the surface's height times the bulk occupancy (the
equal-area surface, which is the truth's there too). Loose grains bouncing at the apex
(``splash``) are not part of the pile: they are drawn in front of it, and the truth is
unchanged.

Deeper than a few grains (5 grains and at least 40 px) the pile is drawn at the grains'
measured mean opacity with a faint speckle (the texture there is never measured), which
keeps the cost at a few tens of thousands of grains per frame; from a third of that depth
on, the grains behind them across the cell's gap darken it (two more layers at the full
depth), far below where the surface is measured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Grains", "GRAIN_SIZES", "GRAIN_SHAPES", "TEXTURES", "grain_opacity",
           "splash_grains"]

GRAIN_SIZES = ("mono", "bidisperse", "wide")
GRAIN_SHAPES = ("round", "angular", "elongated")


@dataclass(frozen=True)
class Grains:
    """The look of a pile drawn grain by grain (backlit scenes).

    Parameters
    ----------
    size_mm : float
        Diameter of the largest grains (mm).
    sizes : str
        One of :data:`GRAIN_SIZES`: "mono" (all ``size_mm``), "bidisperse" (half of them
        0.65 ``size_mm``), "wide" (diameters uniform in 0.55-1 ``size_mm``).
    shape : str
        One of :data:`GRAIN_SHAPES`: "round" discs, "angular" centrally symmetric polygons
        of 10-14 corners, "elongated" ellipses of aspect 1.8 at random orientations.
    packing : float
        Share of the places in the packing holding a grain (0.3-1); the empty ones are gaps
        the backlight shows through.
    opacity : float
        Share of the backlight a grain stops (its rim, for a translucent grain).
    lens : float
        Translucency: a grain passes this share of what its rim stops through its middle
        (glass beads focus the backlight into a bright centre); 0 for opaque grains.
    albedo : float
        Room light reflected by the grains towards the camera, as a share of the
        backlight's mean level (white beads under a backlight are grey, not black).
    colour : tuple of float
        Per channel (R, G, B), a factor on the light the grains stop (mean about 1).
    spread : float
        Grain-to-grain spread of the opacity (relative sd).
    fuzz : float
        Share of the grains within ``fuzz_depth`` grains of the surface lifted to the same
        height above it (a loose rolling layer).
    fuzz_depth : float
        Depth of that layer, in grain diameters.
    splash : int
        Loose grains at the apex, resting on the surface or bouncing up to three grains
        above it within 1.2 cm of the peak (not part of the pile).
    seed_angle : bool
        Tilt the strips the grains sit in by a random 75-105 deg (else 80 deg).
    """

    size_mm: float = 1.0
    sizes: str = "mono"
    shape: str = "round"
    packing: float = 0.9
    opacity: float = 0.95
    lens: float = 0.0
    albedo: float = 0.0
    colour: tuple = (1.0, 1.0, 1.0)
    spread: float = 0.05
    fuzz: float = 0.0
    fuzz_depth: float = 2.0
    splash: int = 0
    seed_angle: bool = True

    def __post_init__(self):
        if isinstance(self.colour, list):
            object.__setattr__(self, "colour", tuple(self.colour))
        if self.sizes not in GRAIN_SIZES:
            raise ValueError(f"sizes must be one of {GRAIN_SIZES}, got {self.sizes!r}")
        if self.shape not in GRAIN_SHAPES:
            raise ValueError(f"shape must be one of {GRAIN_SHAPES}, got {self.shape!r}")
        if not 0.01 <= self.size_mm <= 50:
            raise ValueError(f"size_mm must be in [0.01, 50], got {self.size_mm}")
        if not 0.3 <= self.packing <= 1:
            raise ValueError(f"packing must be in [0.3, 1], got {self.packing}")
        if not 0 < self.opacity <= 1:
            raise ValueError(f"opacity must be in (0, 1], got {self.opacity}")
        if not 0 <= self.lens <= 1:
            raise ValueError(f"lens must be in [0, 1], got {self.lens}")
        if not 0 <= self.fuzz <= 1:
            raise ValueError(f"fuzz must be in [0, 1], got {self.fuzz}")
        if len(self.colour) != 3:
            raise ValueError(f"colour must have 3 values, got {self.colour!r}")


#: looks of the texture benchmark and tests (``benchmarks/texture_bias.py``)
TEXTURES = {
    "mono round 1 mm": Grains(),
    "bidisperse 1.2 mm": Grains(size_mm=1.2, sizes="bidisperse"),
    "wide 1.5 mm": Grains(size_mm=1.5, sizes="wide"),
    "angular 1 mm": Grains(shape="angular"),
    "elongated 1.2 mm": Grains(size_mm=1.2, shape="elongated"),
    "white beads 2 mm": Grains(size_mm=2.0, opacity=0.85, albedo=0.25, spread=0.15,
                               colour=(1.0, 1.0, 1.0)),
    "loose 1.5 mm": Grains(size_mm=1.5, packing=0.6),
    "glass beads 2 mm": Grains(size_mm=2.0, opacity=0.9, lens=0.7, packing=0.8),
    "sand 0.4 mm tan": Grains(size_mm=0.4, sizes="wide", shape="angular", packing=1.0,
                              opacity=0.98, colour=(0.97, 1.0, 1.03), spread=0.2),
    "rolling layer 1 mm": Grains(fuzz=0.35, splash=60),
}


def _outline(shape, rng, n):
    """Per grain: ``(semi-axes a, b as shares of the site radius, angle deg, corners)``;
    corners are the angular grains' vertex radii and angles (None otherwise)."""
    ang = rng.uniform(0, 180, n)
    if shape == "elongated":
        return np.ones(n), np.full(n, 1 / 1.8), ang, None
    if shape == "angular":
        k = rng.integers(5, 8, n)
        corners = []
        for m in k:
            # a centrally symmetric polygon (2 m corners, m free radii): symmetric about the
            # centre, as the module's truth needs
            t = np.sort(rng.uniform(0, np.pi, m))
            rad = rng.uniform(0.8, 1.0, m)
            corners.append((np.r_[t, t + np.pi], np.r_[rad, rad]))
        return np.ones(n), np.ones(n), ang, corners
    return np.ones(n), np.ones(n), ang, None


def _diameters(grains: Grains, rng, shape):
    """Grain diameters as shares of ``size_mm``."""
    if grains.sizes == "bidisperse":
        return np.where(rng.uniform(size=shape) < 0.5, 1.0, 0.65)
    if grains.sizes == "wide":
        return rng.uniform(0.55, 1.0, shape)
    return np.ones(shape)


def _strips(grains: Grains, rng, x_lo, x_hi, y_lo, y_hi):
    """Grain centres (cm) and diameters (shares of ``size_mm``) covering the box.

    The grains sit in parallel strips one largest grain wide, near vertical (at a random
    75-105 deg, never parallel to a surface), touching along each strip with a small gap;
    each strip starts at a random phase. So no two grains overlap, and the centres lie at
    every depth below any surface equally often (a lattice would not: along a flank that
    runs along one of its rows the phase of that row biases the whole flank).
    """
    g = grains.size_mm / 10
    s = g * 1.03                                        # strip width
    beta = rng.uniform(np.radians(75), np.radians(105)) if grains.seed_angle \
        else np.radians(80.0)
    e = np.array([math.cos(beta), math.sin(beta)])      # along the strips
    nrm = np.array([-e[1], e[0]])                       # across
    cx, cy = 0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)
    half = 0.5 * math.hypot(x_hi - x_lo, y_hi - y_lo) + 2 * g
    n_strips = int(2 * half / s) + 1
    n_along = int(2 * half / (0.55 * g)) + 2
    f = _diameters(grains, rng, (n_strips, n_along))
    gap = 0.03 * g
    step = 0.5 * g * (f[:, :-1] + f[:, 1:]) + gap
    t = np.concatenate([np.zeros((n_strips, 1)), np.cumsum(step, axis=1)], axis=1)
    t = t - half - rng.uniform(0, 0.5 * g * (f[:, :1] + 1.0) + gap, (n_strips, 1))
    k = (np.arange(n_strips) - n_strips // 2 + rng.uniform())[:, None] * s
    # across the strip: jitter within the room a grain leaves in it
    j = rng.uniform(-0.5, 0.5, f.shape) * (s - g * f)
    x = cx + t * e[0] + (k + j) * nrm[0]
    y = cy + t * e[1] + (k + j) * nrm[1]
    keep = (t <= half) & (x >= x_lo) & (x <= x_hi) & (y >= y_lo) & (y <= y_hi)
    return x[keep], y[keep], f[keep]


def grain_list(grains: Grains, surface, rng, *, x_range, depth_cm):
    """The grains within ``depth_cm`` below the surface ``surface(x)`` (cm), lifted ones
    included: ``(x, y, radius_cm, shape params, opacity)`` per grain."""
    x0, x1 = x_range
    xs = np.linspace(x0, x1, 2001)
    top = float(np.max(surface(xs)))
    pad = s_pad(grains)
    x, y, f = _strips(grains, rng, x0 - pad, x1 + pad, -2 * pad, top + pad)
    d = surface(x) - y
    keep = (d >= 0) & (d <= depth_cm) & (rng.uniform(size=x.size) < grains.packing)
    x, y, f = x[keep], y[keep], f[keep]
    n = x.size
    r = 0.5 * grains.size_mm / 10 * f
    # grains rest on the floor: one that would reach below it sits on it instead, kept with
    # the chance of the share of it that was above the floor (the grains' area above the
    # floor, the pile's mass, is the same on average)
    low = y < r
    yc = np.clip(y / np.maximum(r, 1e-12), -1.0, 1.0)
    share = (np.arccos(-yc) + yc * np.sqrt(1 - yc ** 2)) / np.pi
    stay = ~low | (rng.uniform(size=n) < share)
    y = np.where(low, r, y)
    x, y, r, f = x[stay], y[stay], r[stay], f[stay]
    n = x.size
    if grains.fuzz > 0:
        d = surface(x) - y
        lift = (d < grains.fuzz_depth * grains.size_mm / 10) & (rng.uniform(size=n)
                                                                < grains.fuzz)
        y = np.where(lift, y + 2 * d, y)
    a, b, ang, corners = _outline(grains.shape, rng, n)
    op = np.clip(grains.opacity * (1 + grains.spread * rng.standard_normal(n)), 0.02, 1.0)
    return x, y, r, (a, b, ang, corners), op


def s_pad(grains: Grains) -> float:
    return grains.size_mm / 10 * 2


def _draw(canvas, pts, r_px, outline, values, ss, shrink=1.0):
    """Draw the grains on ``canvas`` (uint8, supersampled ``ss`` times) with values."""
    a, b, ang, corners = outline
    sh = 4
    f = 1 << sh
    for k in range(pts.shape[0]):
        u = (pts[k, 0] + 0.5) * ss - 0.5
        v = (pts[k, 1] + 0.5) * ss - 0.5
        rr = r_px[k] * ss * shrink
        if not (-rr < u < canvas.shape[1] + rr and -rr < v < canvas.shape[0] + rr):
            continue
        val = int(values[k])
        if val <= 0:
            continue
        if corners is not None:
            t, rad = corners[k]
            t = t + math.radians(ang[k])
            poly = np.c_[u + rr * rad * np.cos(t), v + rr * rad * np.sin(t)]
            cv2.fillPoly(canvas, [np.round(poly * f).astype(np.int32)], val, cv2.LINE_AA, sh)
        elif b[k] < 1:
            cv2.ellipse(canvas, (int(round(u * f)), int(round(v * f))),
                        (max(int(round(rr * a[k] * f)), 1), max(int(round(rr * b[k] * f)), 1)),
                        float(ang[k]), 0, 360, val, -1, cv2.LINE_AA, sh)
        else:
            cv2.circle(canvas, (int(round(u * f)), int(round(v * f))),
                       max(int(round(rr * f)), 1), val, -1, cv2.LINE_AA, sh)


def grain_opacity(grains: Grains, surface, to_px, scale_px_cm, shape, depth_g, rng,
                  cell_w_cm, in_cell):
    """The pile's opacity image (float32, ``shape``): the grains within a few grains of
    the surface drawn one by one, the pile below at their mean opacity.

    Parameters
    ----------
    surface : callable
        True surface height (cm) of cell positions x (cm).
    to_px : callable
        Cell-plane ``(x, h)`` cm to pixel ``(u, v)``.
    scale_px_cm : float
        Pixels per cm at the cell's centre.
    depth_g : ndarray
        Per pixel, the depth below the surface ``h(x) - h`` (cm, > 0 inside the pile).
    in_cell : ndarray of bool
        The pixels inside the cell (where the grains' mean opacity is measured).
    """
    h_img, w_img = shape
    g_px = grains.size_mm / 10 * scale_px_cm
    depth_cm = max(5 * grains.size_mm / 10, 40.0 / scale_px_cm)
    x, y, r, outline, op = grain_list(grains, surface, rng, x_range=(0.0, cell_w_cm),
                                      depth_cm=depth_cm)
    u, v = to_px(x, y)
    pts = np.c_[u, v]
    r_px = r * scale_px_cm
    ss = int(np.clip(math.ceil(6.0 / max(g_px, 1e-3)), 1, 4))
    canvas = np.zeros((h_img * ss, w_img * ss), np.uint8)
    _draw(canvas, pts, r_px, outline, np.round(255 * op), ss)
    if grains.lens > 0:
        bright = np.zeros_like(canvas)
        _draw(bright, pts, r_px, outline, np.round(255 * op * grains.lens), ss, shrink=0.55)
        canvas = cv2.subtract(canvas, bright)
    o = canvas.astype(np.float32)
    if ss > 1:
        o = cv2.resize(o, (w_img, h_img), interpolation=cv2.INTER_AREA)
    o /= 255.0
    # the pile below the grains: their mean opacity, measured where they are all drawn
    g = grains.size_mm / 10
    band = in_cell & (depth_g > 2 * g) & (depth_g < depth_cm - 2 * g)
    level = float(o[band].mean()) if band.any() else float(grains.packing * grains.opacity)
    grad = np.hypot(*np.gradient(depth_g))
    deep = np.clip(0.5 + (depth_g - depth_cm) / np.maximum(grad, 1e-12), 0.0, 1.0)
    deep = deep.astype(np.float32)
    speckle = np.exp(0.1 * rng.standard_normal(shape, dtype=np.float32) - 0.005)
    o = o * (1 - deep) + np.clip(level * speckle, 0, 1) * deep
    # deeper than a third of that, the grains behind them across the cell's gap: two more
    # layers, from none at a third to all at the full depth
    behind = (1 - (1 - min(level, 1.0)) ** 2) \
        * np.clip((depth_g - depth_cm / 3) / (depth_cm / 3), 0.0, 1.0).astype(np.float32)
    return 1 - (1 - o) * (1 - behind), level


def splash_grains(grains: Grains, surface, x_p_cm, rng):
    """Loose grains at the apex: centres ``(x, h)`` (cm) and radii (cm), each resting on
    the surface or up to three grains above it within 1.2 cm of the peak."""
    k = grains.splash
    g = grains.size_mm / 10
    x = x_p_cm + rng.uniform(-1.2, 1.2, k)
    r = 0.5 * g * rng.uniform(0.6, 1.0, k)
    h = surface(x) + r + np.where(rng.uniform(size=k) < 0.5, 0.0, rng.uniform(0, 3 * g, k))
    return x, h, r
