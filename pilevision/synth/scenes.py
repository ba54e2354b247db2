"""Synthetic scenes of a backlit 2D granular pile, with their ground truth.

The renderer is the oracle of every accuracy test and a tool for users ("can my camera
resolve this tail?"). From physical parameters (:class:`Scene`) and a camera
(:class:`Camera`) it renders what the camera sees and returns the image together with its
:class:`Truth`.

Rendering happens in linear light at pixel centres (pixel (row i, col j) has its centre at
``(u=j, v=i)``, see ``docs/conventions.rst``). Edges are area-sampled analytically: the
coverage of a pixel by the pile is a ramp of the signed distance to the true surface in
pixels (first-order level-set distance), which is what supersampling converges to for an
edge that is straight across a pixel. Then the optics blur (Gaussian, linear light), photon
(Poisson) and read (Gaussian) noise, the camera's tone curve, quantisation and the file
encoding (JPEG or PNG) follow, in that order. Because coverage and blur are symmetric about
the edge, the true surface is the 50 % crossing of linear intensity between the local pile
level and the local backlight.

Examples
--------
>>> from pilevision.synth.scenes import Scene, Camera, render
>>> r = render(Scene(material="sugar"), Camera(width=640, height=360), seed=1)
>>> r.image.shape, r.image.dtype
((360, 640, 3), dtype('uint8'))
>>> round(float(r.truth.h_at(r.truth.x_p_cm)), 6) == r.truth.h_m_cm
True
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .._atomic import atomic_write_text
from .._version import __version__
from ..calibrate.calibration import apply_h
from ..fit.models import MODEL_NAMES, h_of_s, shape_length
from ..io import response as _response
from .front import FrontLight, front_linear
from .grains import Grains, grain_opacity, splash_grains

__all__ = ["Scene", "Camera", "Truth", "Render", "render", "homography", "pile_height",
           "GrowthLaw", "growth_states", "render_growth", "funnel_polygon_cm",
           "FUNNEL_SHAPES",
           "MATERIAL_LOOKS"]

#: per-material look of the pile: linear transmittance tint (R, G, B) and grain size (mm)
MATERIAL_LOOKS = {
    "sugar": {"tint": (0.060, 0.058, 0.055), "grain_mm": 0.8},
    "sand": {"tint": (0.075, 0.050, 0.030), "grain_mm": 0.3},
    "glass": {"tint": (0.045, 0.060, 0.055), "grain_mm": 0.3},
    "glass-spherical": {"tint": (0.045, 0.060, 0.055), "grain_mm": 0.3},
    "glass-nonspherical": {"tint": (0.045, 0.060, 0.055), "grain_mm": 1.25},
    "pmma": {"tint": (0.050, 0.050, 0.060), "grain_mm": 0.5},
}


#: the funnels :class:`Scene` draws (``funnel_shape``)
FUNNEL_SHAPES = ("spout", "cone", "tube")


def funnel_polygon_cm(scene) -> np.ndarray:
    """The funnel's outline in cell-plane cm (its lowest edge at the outlet)."""
    fx, C, o = scene.x_p_cm, scene.cell_h_cm, scene.outlet_h_cm
    shape = getattr(scene, "funnel_shape", "spout")
    if shape == "cone":
        return np.array([[fx - 3.5, C + 9.0], [fx + 3.5, C + 9.0], [fx + 0.4, o],
                         [fx - 0.4, o]])
    if shape == "tube":
        return np.array([[fx - 0.3, C + 9.0], [fx + 0.3, C + 9.0], [fx + 0.3, o],
                         [fx - 0.3, o]])
    return np.array([[fx - 3.5, C + 9.0], [fx + 3.5, C + 9.0], [fx + 0.45, o + 2.2],
                     [fx + 0.35, o], [fx - 0.35, o], [fx - 0.45, o + 2.2]])


@dataclass(frozen=True)
class Scene:
    """The physical scene in cell-plane centimetres.

    Parameters
    ----------
    material : str
        Look of the grains (tint, grain size): one of :data:`MATERIAL_LOOKS`.
    model : str
        Surface-shape model of the flank right of the peak: "wedge", "alonso-herrmann",
        "bcre" or "bcre-growth".
    angle_deg : float
        Angle of repose theta_c (deg); t_r = tan(theta_c).
    gamma_per_s, v_cm_s, u_cm_s : float
        BCRE collision rate (1/s), rolling velocity (cm/s) and front velocity (cm/s).
    l_e_cm : float
        Alonso-Herrmann fitting length (cm).
    h_m_cm, x_p_cm : float
        Peak height and position (cm). Left of the peak a straight slope at the angle of
        repose runs down to the wall.
    cell_w_cm, cell_h_cm : float
        Inner size of the cell (cm).
    frame_cm : float
        Width of the opaque frame around the inner area (cm).
    funnel_outlet_h_cm : float or None
        Height of the funnel outlet above the floor (cm); default the cell's top edge.
    stream : bool
        Draw the falling stream of grains and airborne grains around it.
    stray_grains : int
        Grains stuck on the plate above the pile.
    glare : bool
        A faint diagonal glare streak on the front plate.
    lighting : str
        "back": a backlit panel behind the cell, the pile dark against it; "front": the
        cell lit from the camera's side, the pile seen against its background as ``front``
        describes (:mod:`pilevision.synth.front`).
    front : FrontLight
        The look of a front-lit scene (grains, background, reflections); unused when
        backlit.
    funnel_shape : str
        One of :data:`FUNNEL_SHAPES`: "spout" (a cone ending in a short spout 0.7 cm
        wide), "cone" (a cone narrowing straight to its 0.8 cm outlet), "tube" (a straight
        tube 0.6 cm wide).
    grains : Grains or None
        Backlit: draw the pile grain by grain with this look (size distribution, shape,
        colour, packing, translucency; :mod:`pilevision.synth.grains`, whose notes say
        where the surface of a packing is); None: a smooth silhouette with a speckle of
        the material's grain size.
    """

    material: str = "sugar"
    model: str = "bcre"
    angle_deg: float = 45.0
    gamma_per_s: float = 23.0
    v_cm_s: float = 11.5
    u_cm_s: float = 0.0
    l_e_cm: float = 0.0
    h_m_cm: float = 15.0
    x_p_cm: float = 4.0
    cell_w_cm: float = 45.0
    cell_h_cm: float = 22.0
    frame_cm: float = 2.5
    funnel_outlet_h_cm: float | None = None
    stream: bool = True
    stream_width_cm: float = 0.3
    airborne_grains: int = 40
    stray_grains: int = 8
    glare: bool = False
    lighting: str = "back"
    front: FrontLight = FrontLight()
    funnel_shape: str = "spout"
    grains: Grains | None = None

    def __post_init__(self):
        if isinstance(self.front, dict):    # (as read back from a truth's JSON)
            object.__setattr__(self, "front", FrontLight(**self.front))
        if isinstance(self.grains, dict):
            object.__setattr__(self, "grains", Grains(**self.grains))
        if self.funnel_shape not in FUNNEL_SHAPES:
            raise ValueError(f"funnel_shape must be one of {FUNNEL_SHAPES}, got "
                             f"{self.funnel_shape!r}")
        if self.lighting not in ("back", "front"):
            raise ValueError(f"lighting must be 'back' or 'front', got {self.lighting!r}")
        if self.model not in MODEL_NAMES:
            raise ValueError(f"model must be one of {MODEL_NAMES}, got {self.model!r}")
        if self.material.lower() not in MATERIAL_LOOKS:
            raise ValueError(f"material must be one of {sorted(MATERIAL_LOOKS)}, "
                             f"got {self.material!r}")
        if not 0 < self.angle_deg < 80:
            raise ValueError(f"angle_deg must be in (0, 80), got {self.angle_deg}")
        if not 0 < self.h_m_cm < self.cell_h_cm:
            raise ValueError(f"h_m_cm must be in (0, cell_h_cm), got {self.h_m_cm}")
        if not 0 < self.x_p_cm < self.cell_w_cm:
            raise ValueError(f"x_p_cm must be in (0, cell_w_cm), got {self.x_p_cm}")
        if self.model in ("bcre", "bcre-growth") and not self.gamma_per_s > 0:
            raise ValueError(f"gamma_per_s must be positive, got {self.gamma_per_s}")

    @property
    def t_r(self) -> float:
        return float(np.tan(np.radians(self.angle_deg)))

    @property
    def a_cm(self) -> float:
        """The length a of the explicit form (0 for the wedge)."""
        return shape_length(self.model, t_r=self.t_r, l_e=self.l_e_cm, v=self.v_cm_s,
                            u=self.u_cm_s, gamma=self.gamma_per_s)

    @property
    def outlet_h_cm(self) -> float:
        return self.cell_h_cm if self.funnel_outlet_h_cm is None else self.funnel_outlet_h_cm


@dataclass(frozen=True)
class Camera:
    """A camera in front of the cell.

    Parameters
    ----------
    width, height : int
        Image size in pixels (640x360 to 3840x2160 are typical).
    rotation_deg : float
        In-plane rotation of the cell in the image (deg, counter-clockwise).
    keystone : tuple of float or float
        Perspective (x, y): the relative size difference between the left and right
        (top and bottom) sides of the cell in the image. A float sets x only.
    fill : float
        Fraction of the image width taken by the outer edge of the frame.
    offset_px : tuple of float
        Shift of the cell centre from the image centre (px).
    blur_px : float
        Gaussian blur sigma of the optics (px, in linear light).
    photons : float
        Photo-electrons at full scale (Poisson noise); 0 for none.
    noise : float
        Gaussian read-noise sigma as a fraction of full scale.
    response : str or float
        Tone curve the camera writes: "linear", "srgb" or a gamma value.
    fmt : str
        "jpeg" or "png".
    jpeg_quality : int
    bit_depth : int
        8 or 16 (16 only with PNG, grey or colour).
    colour : bool
        RGB (True) or grey (False).
    gradient : float
        Relative illumination gradient of the backlight across the cell.
    vignetting : float
        Relative light loss at the image corners.
    """

    width: int = 1920
    height: int = 1080
    rotation_deg: float = 1.5
    keystone: tuple = (0.03, 0.015)
    fill: float = 0.94
    offset_px: tuple = (0.0, 0.0)
    blur_px: float = 1.0
    photons: float = 3000.0
    noise: float = 0.004
    response: str | float = "srgb"
    fmt: str = "jpeg"
    jpeg_quality: int = 90
    bit_depth: int = 8
    colour: bool = True
    gradient: float = 0.25
    vignetting: float = 0.3

    def __post_init__(self):
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ValueError(f"width and height must be 16..8192 px, got "
                             f"{self.width}x{self.height}")
        if self.fmt not in ("jpeg", "png"):
            raise ValueError(f"fmt must be 'jpeg' or 'png', got {self.fmt!r}")
        if self.bit_depth not in (8, 16):
            raise ValueError(f"bit_depth must be 8 or 16, got {self.bit_depth}")
        if self.bit_depth == 16 and self.fmt != "png":
            raise ValueError("bit_depth=16 needs fmt='png'")
        _response._check(self.response)

    @property
    def keystone_xy(self) -> tuple[float, float]:
        k = self.keystone
        if np.isscalar(k):
            return float(k), 0.0
        return float(k[0]), float(k[1])


def homography(scene: Scene, camera: Camera) -> np.ndarray:
    """The 3x3 homography from cell-plane cm ``(x, h, 1)`` to pixels ``(u, v, w)``."""
    outer_w = scene.cell_w_cm + 2 * scene.frame_cm
    scale = camera.fill * camera.width / outer_w  # px per cm at the centre
    outer_h = scene.cell_h_cm + 2 * scene.frame_cm
    scale = min(scale, 0.97 * camera.height / outer_h)
    # cm -> centred, v-down coordinates in px
    A = np.array([[scale, 0, -scale * scene.cell_w_cm / 2],
                  [0, -scale, scale * scene.cell_h_cm / 2],
                  [0, 0, 1.0]])
    th = np.radians(camera.rotation_deg)
    R = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1.0]])
    kx, ky = camera.keystone_xy
    half_w = scale * scene.cell_w_cm / 2
    half_h = scale * scene.cell_h_cm / 2
    # w = 1 + px*u + py*v: the side at u = +half_w is smaller by about kx
    P = np.array([[1, 0, 0], [0, 1, 0], [kx / (2 * half_w), ky / (2 * half_h), 1.0]])
    T = np.array([[1, 0, (camera.width - 1) / 2 + camera.offset_px[0]],
                  [0, 1, (camera.height - 1) / 2 + camera.offset_px[1]],
                  [0, 0, 1.0]])
    H = T @ P @ R @ A
    return H / H[2, 2]


def pile_height(x_cm, scene: Scene) -> np.ndarray:
    """True surface height (cm) of the pile at cell positions ``x_cm``.

    Right of the peak the chosen model; left of it a straight slope at the angle of
    repose down to the wall. Zero outside the cell. A scene of another shape
    (:mod:`pilevision.synth.shapes`) gives its own ``surface_height``.
    """
    x = np.asarray(x_cm, dtype=float)
    if hasattr(scene, "surface_height"):
        return np.where((x >= 0) & (x <= scene.cell_w_cm), scene.surface_height(x), 0.0)
    s = x - scene.x_p_cm
    right = h_of_s(np.clip(s, 0, None), h_m=scene.h_m_cm, t_r=scene.t_r, a=scene.a_cm)
    left = np.clip(scene.h_m_cm + s * scene.t_r, 0.0, None)
    h = np.where(s >= 0, right, left)
    return np.where((x >= 0) & (x <= scene.cell_w_cm), h, 0.0)


@dataclass(frozen=True)
class Truth:
    """Ground truth of a render: every parameter, the geometry and the true profile."""

    scene: dict
    camera: dict
    seed: int | None
    H_cm2px: np.ndarray
    corners_px: np.ndarray
    funnel_outlet_cm: tuple
    image_size: tuple
    profile_x_cm: np.ndarray = field(repr=False)
    profile_h_cm: np.ndarray = field(repr=False)
    pilevision_version: str = __version__

    # convenient views of the scene
    @property
    def _scene(self) -> Scene:
        return Scene(**self.scene)

    @property
    def material(self) -> str:
        return self.scene["material"]

    @property
    def model(self) -> str:
        return self.scene["model"]

    @property
    def x_p_cm(self) -> float:
        return float(self.scene["x_p_cm"])

    @property
    def h_m_cm(self) -> float:
        return float(self.scene["h_m_cm"])

    @property
    def angle_deg(self) -> float:
        return float(self.scene["angle_deg"])

    @property
    def a_cm(self) -> float:
        return self._scene.a_cm

    @property
    def tail_length_cm(self) -> float:
        """The log coefficient l_e = a / t_r (cm)."""
        return self.a_cm / self._scene.t_r

    @property
    def v_cm_s(self) -> float:
        return float(self.scene["v_cm_s"]) if self.model in ("bcre", "bcre-growth") else np.nan

    @property
    def gamma_per_s(self) -> float:
        return float(self.scene["gamma_per_s"])

    @property
    def H_cm(self) -> float:
        """Funnel drop height: outlet height above the floor minus h_m."""
        return float(self.funnel_outlet_cm[1] - self.h_m_cm)

    @property
    def px_per_cm(self) -> float:
        """Mean scale at the cell centre (px/cm), from the homography."""
        s = self._scene
        return float(np.mean(_local_scale(self.H_cm2px, s.cell_w_cm / 2, s.cell_h_cm / 2)))

    def h_at(self, x_cm) -> np.ndarray:
        """The exact true surface height (cm) at cell positions ``x_cm``."""
        return pile_height(x_cm, self._scene)

    def cm_to_px(self, x_cm, h_cm):
        return apply_h(self.H_cm2px, np.asarray(x_cm, float), np.asarray(h_cm, float))

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k, v in d.items():
            if isinstance(v, np.ndarray):
                d[k] = v.tolist()
        d["funnel_outlet_cm"] = list(self.funnel_outlet_cm)
        d["image_size"] = list(self.image_size)
        d["derived"] = {"H_cm": self.H_cm, "a_cm": self.a_cm, "t_r": self._scene.t_r,
                        "tail_length_cm": self.tail_length_cm,
                        "v_cm_s": None if np.isnan(self.v_cm_s) else self.v_cm_s,
                        "px_per_cm": self.px_per_cm}
        return d

    def to_json(self, path=None) -> str:
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            atomic_write_text(path, text)
        return text

    @classmethod
    def from_dict(cls, d: dict) -> Truth:
        d = dict(d)
        d.pop("derived", None)
        for k in ("H_cm2px", "corners_px", "profile_x_cm", "profile_h_cm"):
            d[k] = np.asarray(d[k], dtype=float)
        d["funnel_outlet_cm"] = tuple(d["funnel_outlet_cm"])
        d["image_size"] = tuple(d["image_size"])
        return cls(**d)

    @classmethod
    def from_json(cls, path_or_text) -> Truth:
        s = str(path_or_text)
        text = s if s.lstrip().startswith("{") else Path(s).read_text()
        return cls.from_dict(json.loads(text))


def _local_scale(H, x, h, eps=1e-3):
    u0, v0 = apply_h(H, x, h)
    ux, vx = apply_h(H, x + eps, h)
    uh, vh = apply_h(H, x, h + eps)
    return np.hypot(ux - u0, vx - v0) / eps, np.hypot(uh - u0, vh - v0) / eps


@dataclass(frozen=True)
class Render:
    """A rendered image: the decoded array, the encoded file bytes and the truth."""

    image: np.ndarray = field(repr=False)
    encoded: bytes = field(repr=False)
    truth: Truth
    linear: np.ndarray | None = field(default=None, repr=False)

    @property
    def suffix(self) -> str:
        return ".jpg" if self.truth.camera["fmt"] == "jpeg" else ".png"

    def save(self, path) -> Path:
        """Write the image file and its truth JSON beside it; returns the image path."""
        path = Path(path)
        if not path.suffix:
            path = path.with_suffix(self.suffix)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(self.encoded)
        self.truth.to_json(path.with_suffix(".json"))
        return path


# ----------------------------------------------------------------------------- rendering

def _coverage(d_px):
    """Pixel coverage from the signed distance (px, positive inside): a unit ramp."""
    return np.clip(0.5 + d_px, 0.0, 1.0)


def _rect_coverage(x, h, W, C, margin, gx_inv, gh_inv):
    """Per pixel, the anti-aliased coverage of the cell-plane rectangle [-margin, W +
    margin] x [-margin, C + margin] (cm): the product of its four half-plane coverages."""
    out = np.ones_like(x)
    for g, gi in ((x + margin, gx_inv), (W + margin - x, gx_inv), (h + margin, gh_inv),
                  (C + margin - h, gh_inv)):
        out *= _coverage(g * gi)
    return out


def _signed_distance_px(g):
    """First-order distance (px) to the zero level of the smooth field ``g``."""
    gy, gx = np.gradient(g)
    return g / np.maximum(np.hypot(gx, gy), 1e-12)


def _smooth_noise(rng, shape, sigma_px):
    n = rng.standard_normal(shape, dtype=np.float32)
    if sigma_px > 0.3:
        n = cv2.GaussianBlur(n, (0, 0), sigma_px)
        n /= max(float(n.std()), 1e-6)
    return n


def _draw_dots(shape, centres_px, radii_px):
    """Anti-aliased filled discs, as coverage in [0, 1]."""
    img = np.zeros(shape, np.uint8)
    shift = 4
    for (u, v), r in zip(centres_px, radii_px):
        if -r < u < shape[1] + r and -r < v < shape[0] + r:
            cv2.circle(img, (int(round(u * 16)), int(round(v * 16))),
                       max(int(round(r * 16)), 8), 255, -1, cv2.LINE_AA, shift)
    return img.astype(np.float32) / 255.0


def _linear_scene(scene: Scene, camera: Camera, rng: np.random.Generator) -> np.ndarray:
    """Linear-light image (H, W, 3) before blur and noise."""
    H = homography(scene, camera)
    Hinv = np.linalg.inv(H)
    h_img, w_img = camera.height, camera.width
    uu, vv = np.meshgrid(np.arange(w_img, dtype=np.float32), np.arange(h_img, dtype=np.float32))
    x, h = apply_h(Hinv.astype(np.float32), uu, vv)
    # |grad x| and |grad h| in cm per px: distances to the cell's straight edges in px
    gx_inv, gh_inv = (1.0 / np.maximum(np.hypot(*np.gradient(f)), 1e-12) for f in (x, h))
    W, C = scene.cell_w_cm, scene.cell_h_cm
    fr = scene.frame_cm
    scale = float(np.mean(_local_scale(H, W / 2, C / 2)))
    look = MATERIAL_LOOKS[scene.material.lower()]
    grain_px = max(look["grain_mm"] / 10 * scale, 0.6)

    # --- the room, the frame and the lit inner area
    small = _smooth_noise(rng, (max(h_img // 16, 2), max(w_img // 16, 2)), 2.5)
    room = 0.06 + 0.01 * cv2.resize(small, (w_img, h_img), interpolation=cv2.INTER_LINEAR)
    frame_level = 0.16
    inner = _rect_coverage(x, h, W, C, 0.0, gx_inv, gh_inv)
    outer = _rect_coverage(x, h, W, C, fr, gx_inv, gh_inv)
    xn, hn = x / W - 0.5, h / C - 0.5
    backlight = 0.82 * (1 + camera.gradient * (0.5 * xn - 0.35 * hn)) \
        * (1 - 0.12 * (xn ** 2 + hn ** 2))
    frame_tex = frame_level * (1 + 0.05 * _smooth_noise(rng, (h_img, w_img), 3.0))
    dark = room * (1 - outer) + frame_tex * (outer - inner)
    lit = backlight * inner

    # --- the pile: the band between the floor and the surface, as a fraction of the lit
    # (inner) part of each pixel, so that a pile of zero height leaves the floor edge alone
    xs = np.linspace(0.0, W, 40001)
    hs = pile_height(xs, scene)
    g_pile = np.interp(np.clip(x, 0.0, W), xs, hs) - h  # > 0 inside the pile
    band = np.clip(_coverage(_signed_distance_px(g_pile)) - (1 - _coverage(h * gh_inv)),
                   0.0, None)
    pile_cov = np.minimum(band, inner)
    pile_frac = pile_cov / np.maximum(inner, 1e-6)
    grains = scene.grains
    if grains is not None:
        # grain by grain: the opacity of the pile (the floor's frame hides what is below)
        opac, _ = grain_opacity(
            grains, lambda xq: pile_height(xq, scene),
            lambda xq, hq: apply_h(H, xq, hq), scale, (h_img, w_img), g_pile, rng, W,
            (x > 0) & (x < W) & (h > 0))
        opac *= (1 - _coverage(-h * gh_inv)).astype(np.float32)
        pile_t = None
    else:
        tex = _smooth_noise(rng, (h_img, w_img), grain_px / 2)
        pile_t = np.exp(0.35 * tex)  # grain speckle
    # glints: a few bright grains well inside the pile
    n_glints = int(0.002 * pile_cov.sum() / max(grain_px, 1) ** 2) + 3
    inside = np.flatnonzero(g_pile.ravel() * scale > 6 * grain_px + 6)
    if inside.size and pile_t is not None:
        pick = rng.choice(inside, size=min(n_glints, inside.size), replace=False)
        gl = np.zeros(h_img * w_img, np.float32)
        gl[pick] = 1.0
        gl = cv2.GaussianBlur(gl.reshape(h_img, w_img), (0, 0), max(grain_px / 3, 0.5))
        pile_t = pile_t + 6.0 * gl / max(gl.max(), 1e-6)

    # --- what hangs in front: the stream, airborne and stray grains (occlusion in [0, 1])
    occl = np.zeros((h_img, w_img), np.float32)
    outlet = scene.outlet_h_cm
    if scene.stream and outlet > scene.h_m_cm:
        n = 400
        hh = np.linspace(scene.h_m_cm - 0.1, outlet + 0.5, n)
        wob = np.cumsum(rng.normal(0, 0.004, n))
        wob -= wob[0]
        cx = scene.x_p_cm + wob
        half = scene.stream_width_cm / 2 * (1 + 0.25 * _smooth1d(rng, n, 8))
        dx = np.interp(h, hh, cx)
        hw = np.interp(h, hh, half)
        # near-vertical band: horizontal distance in cm times the scale is the distance in px
        cov = _coverage((hw - np.abs(x - dx)) * scale) \
            * _coverage((h - hh[0]) * scale) * _coverage((outlet + 0.5 - h) * scale)
        stex = _smooth_noise(rng, (h_img, w_img), grain_px / 2)
        occl = np.maximum(occl, cov * np.clip(0.75 + 0.2 * stex, 0.3, 0.95))
        # airborne grains around the stream and bouncing off the peak
        k = scene.airborne_grains
        ah = rng.uniform(scene.h_m_cm + 0.3, outlet, k)
        ax = scene.x_p_cm + rng.normal(0, 0.6, k)
        bx = scene.x_p_cm + rng.uniform(-1.5, 4.0, k // 2)
        bh = pile_height(bx, scene) + rng.uniform(0.4, 1.5, k // 2)
        cu, cv_ = apply_h(H, np.r_[ax, bx], np.r_[ah, bh])
        r = rng.uniform(0.4, 0.7, cu.size) * grain_px
        occl = np.maximum(occl, 0.9 * _draw_dots((h_img, w_img), zip(cu, cv_), r))
    if grains is not None and grains.splash:
        # loose grains at the apex, on the surface or just above it: not pile
        sx, sh, sr = splash_grains(grains, lambda xq: pile_height(xq, scene), scene.x_p_cm,
                                   rng)
        cu, cv_ = apply_h(H, sx, sh)
        occl = np.maximum(occl, grains.opacity * _draw_dots((h_img, w_img), zip(cu, cv_),
                                                            sr * scale))
    if scene.stray_grains:
        k = scene.stray_grains
        sx = rng.uniform(1.0, W - 1.0, 4 * k)
        sh = rng.uniform(0.5, C - 0.5, 4 * k)
        ok = sh > pile_height(sx, scene) + 1.0
        sx, sh = sx[ok][:k], sh[ok][:k]
        cu, cv_ = apply_h(H, sx, sh)
        r = rng.uniform(0.5, 1.0, cu.size) * grain_px
        occl = np.maximum(occl, 0.95 * _draw_dots((h_img, w_img), zip(cu, cv_), r))
    occl *= inner

    # --- the funnel: a dark cone above the cell's top-left, its spout ending at the outlet
    poly_cm = funnel_polygon_cm(scene)
    pu, pv = apply_h(H, poly_cm[:, 0], poly_cm[:, 1])
    funnel = np.zeros((h_img, w_img), np.uint8)
    cv2.fillPoly(funnel, [np.round(np.c_[pu, pv] * 16).astype(np.int32)], 255,
                 cv2.LINE_AA, 4)
    funnel = funnel.astype(np.float32) / 255.0

    out = np.empty((h_img, w_img, 3), np.float32)
    tint = look["tint"] if camera.colour else (float(np.mean(look["tint"])),) * 3
    if grains is not None:
        col = np.asarray(grains.colour, float)
        col = col if camera.colour else np.full(3, col.mean())
        ambient = grains.albedo * 0.82 * inner
    for c in range(3):
        if grains is None:
            t_c = tint[c] * pile_t
            img = dark + lit * (1 - pile_frac * (1 - t_c))
        else:
            o_c = np.clip(opac * col[c], 0.0, 1.0)
            img = dark + lit * (1 - o_c) + ambient * o_c
        img = img * (1 - occl * (1 - 0.5 * tint[c]))
        img = img * (1 - funnel) + 0.09 * funnel
        out[..., c] = img
    if scene.glare:
        # a faint streak reflected by the front plate
        d = (x - 0.55 * W) * np.cos(0.9) + (h - 0.5 * C) * np.sin(0.9)
        out += (0.06 * np.exp(-0.5 * (d / 1.2) ** 2) * inner)[..., None].astype(np.float32)
    r2 = ((uu - w_img / 2) ** 2 + (vv - h_img / 2) ** 2) / ((w_img / 2) ** 2 + (h_img / 2) ** 2)
    out *= (1 - camera.vignetting * r2)[..., None].astype(np.float32)
    return out


def _smooth1d(rng, n, sigma):
    z = rng.standard_normal(n + 6 * sigma)
    k = np.exp(-0.5 * (np.arange(-3 * sigma, 3 * sigma + 1) / sigma) ** 2)
    z = np.convolve(z, k / k.sum(), mode="same")[3 * sigma:3 * sigma + n]
    return z / max(z.std(), 1e-9)


def _camera_pipeline(lin: np.ndarray, camera: Camera, rng) -> tuple[np.ndarray, bytes]:
    if camera.blur_px > 0:
        lin = cv2.GaussianBlur(lin, (0, 0), camera.blur_px)
    if not camera.colour:
        lin = lin @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    # photon noise (Gaussian limit of Poisson, exact enough at >= 100 electrons) + read noise
    if camera.photons > 0 or camera.noise > 0:
        var = np.clip(lin, 0, None) / camera.photons if camera.photons > 0 else 0.0
        sd = np.sqrt(var + camera.noise ** 2, dtype=np.float32)
        lin = lin + sd * rng.standard_normal(lin.shape, dtype=np.float32)
    val = _response.encode(lin, camera.response)
    top = 255 if camera.bit_depth == 8 else 65535
    q = np.round(val * top).astype(np.uint8 if camera.bit_depth == 8 else np.uint16)
    bgr = q[..., ::-1] if q.ndim == 3 else q
    if camera.fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(camera.jpeg_quality)])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:  # pragma: no cover
        raise RuntimeError("image encoding failed")
    encoded = buf.tobytes()
    dec = cv2.imdecode(np.frombuffer(encoded, np.uint8), cv2.IMREAD_UNCHANGED)
    if dec.ndim == 3:
        dec = np.ascontiguousarray(dec[..., ::-1])
    return dec, encoded


def _plain(obj) -> dict:
    """A dataclass as JSON-native types (tuples become lists), so truth round-trips."""
    return json.loads(json.dumps(dataclasses.asdict(obj)))


def render(scene: Scene | None = None, camera: Camera | None = None, seed: int | None = 0,
           keep_linear: bool = False) -> Render:
    """Render a scene as the camera sees it.

    Parameters
    ----------
    scene, camera : Scene, Camera
        Defaults: the paper's sugar pile, a 1920x1080 camera writing sRGB JPEG.
    seed : int
        Seeds every random element (texture, grains, noise): the same arguments give the
        same bytes.
    keep_linear : bool
        Keep the noise-free, unblurred linear image in ``Render.linear`` (for tests).

    Returns
    -------
    Render
        ``image`` is the array as a reader decodes the written file (uint8 RGB (H, W, 3),
        uint8 grey (H, W) or uint16 grey (H, W)); ``truth`` the ground truth.
    """
    scene = scene or Scene()
    camera = camera or Camera()
    rng = np.random.default_rng(seed)
    H = homography(scene, camera)
    lin = (front_linear if scene.lighting == "front" else _linear_scene)(scene, camera, rng)
    image, encoded = _camera_pipeline(lin, camera, rng)
    W, C = scene.cell_w_cm, scene.cell_h_cm
    cu, cv_ = apply_h(H, np.array([0, W, W, 0.0]), np.array([C, C, 0, 0.0]))
    xs = np.arange(0.0, W + 1e-9, 0.01)
    truth = Truth(scene=_plain(scene), camera=_plain(camera),
                  seed=seed, H_cm2px=H, corners_px=np.c_[cu, cv_],
                  funnel_outlet_cm=(scene.x_p_cm, scene.outlet_h_cm),
                  image_size=(camera.width, camera.height),
                  profile_x_cm=xs, profile_h_cm=pile_height(xs, scene))
    return Render(image=image, encoded=encoded, truth=truth,
                  linear=lin if keep_linear else None)


# ----------------------------------------------------------------------------- growing pile

@dataclass(frozen=True)
class GrowthLaw:
    """v of the rolling layer as a function of the funnel drop height H (cm).

    ``v^2/2 = c0 + g_eff * max(H - H_star, 0)``: linear in H for larger H (energy
    conservation with losses), levelling off to ``c0`` below ``H_star``.
    """

    c0_cm2_s2: float = 32.0
    g_eff_cm_s2: float = 4.0
    H_star_cm: float = 9.0

    def v_cm_s(self, H_cm):
        H = np.asarray(H_cm, dtype=float)
        return np.sqrt(2 * (self.c0_cm2_s2 + self.g_eff_cm_s2 * np.clip(H - self.H_star_cm,
                                                                         0, None)))


def _pile_area(scene: Scene) -> float:
    xs = np.linspace(0, scene.cell_w_cm, 9001)
    return float(np.trapezoid(pile_height(xs, scene), xs))


def growth_states(base: Scene, law: GrowthLaw, *, h_m_start_cm: float, h_m_end_cm: float,
                  n_frames: int, fps: float, h_ref_cm: float = 1.0) -> list[dict]:
    """Pile states of a pile fed at constant flux (area linear in time).

    Returns one dict per frame: frame, time_s, h_m_cm, H_cm, v_cm_s, a_cm, area_cm2,
    x_ref_cm (where the away flank crosses ``h_ref_cm``) and u_cm_s (its rate).
    """
    from scipy.optimize import brentq

    from ..fit.models import s_of_h

    def scene_at(h_m):
        H = base.outlet_h_cm - h_m
        return dataclasses.replace(base, h_m_cm=float(h_m), v_cm_s=float(law.v_cm_s(H)))

    a0, a1 = _pile_area(scene_at(h_m_start_cm)), _pile_area(scene_at(h_m_end_cm))
    times = np.arange(n_frames) / fps
    duration = max((n_frames - 1) / fps, 1e-9)
    rows = []
    for i, t in enumerate(times):
        target = a0 + (a1 - a0) * t / duration
        h_m = brentq(lambda hm, a: _pile_area(scene_at(hm)) - a,
                     0.5 * h_m_start_cm, min(h_m_end_cm * 1.2, base.cell_h_cm - 0.05),
                     args=(target,), xtol=1e-10)
        sc = scene_at(h_m)
        x_ref = sc.x_p_cm + float(s_of_h(h_ref_cm, h_m=sc.h_m_cm, t_r=sc.t_r, a=sc.a_cm))
        rows.append({"frame": i, "time_s": float(t), "h_m_cm": sc.h_m_cm,
                     "H_cm": base.outlet_h_cm - sc.h_m_cm, "v_cm_s": sc.v_cm_s,
                     "a_cm": sc.a_cm, "angle_deg": sc.angle_deg,
                     "gamma_per_s": sc.gamma_per_s, "x_p_cm": sc.x_p_cm,
                     "area_cm2": _pile_area(sc), "x_ref_cm": x_ref})
    x_ref = np.array([r["x_ref_cm"] for r in rows])
    u = np.gradient(x_ref, times) if n_frames > 1 else np.zeros(1)
    for r, ui in zip(rows, u):
        r["u_cm_s"] = float(ui)
        r["half_v2_cm2_s2"] = 0.5 * r["v_cm_s"] ** 2
    return rows


def encode_video(out_video, camera: Camera, frames, *, fps: float, seed: int, crf: int,
                 frames_dir=None):
    """Render ``frames`` (``(frame number, Scene)`` pairs, in order) through JPEG (q 90,
    kept in ``frames_dir`` when given) into an H.264 MP4 at ``out_video``; each frame's
    seed is ``seed * 100003 + frame``. Returns the first frame's truth (None if none)."""
    import av

    out_video = Path(out_video)
    out_video.parent.mkdir(parents=True, exist_ok=True)
    if frames_dir is not None:
        frames_dir = Path(frames_dir)
        frames_dir.mkdir(parents=True, exist_ok=True)
    cam_jpeg = dataclasses.replace(camera, fmt="jpeg", colour=True, bit_depth=8)
    first_truth = None
    with av.open(str(out_video), mode="w") as container:
        vs = container.add_stream("libx264", rate=int(round(fps)) if float(fps).is_integer()
                                  else fps)
        vs.width, vs.height, vs.pix_fmt = camera.width, camera.height, "yuv420p"
        vs.options = {"crf": str(crf), "preset": "medium"}
        vs.codec_context.thread_count = 1
        for number, sc in frames:
            rend = render(sc, cam_jpeg, seed=seed * 100003 + number)
            if first_truth is None:
                first_truth = rend.truth
            if frames_dir is not None:
                (frames_dir / f"frame_{number:04d}.jpg").write_bytes(rend.encoded)
            img = rend.image if rend.image.ndim == 3 else np.repeat(rend.image[..., None], 3, 2)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            for packet in vs.encode(frame):
                container.mux(packet)
        for packet in vs.encode():
            container.mux(packet)
    return first_truth


def render_growth(out_video, base: Scene | None = None, camera: Camera | None = None,
                  law: GrowthLaw | None = None, *, h_m_start_cm: float = 5.0,
                  h_m_end_cm: float = 15.0, n_frames: int = 30, fps: float = 5.0,
                  seed: int = 0, frames_dir=None, crf: int = 18) -> list[dict]:
    """Render a growing pile as an H.264 MP4 (PyAV/libx264) and optionally a JPEG folder.

    Writes ``out_video``, ``<stem>_truth.csv`` (one row per frame: frame, time_s, h_m_cm,
    H_cm, v_cm_s, a_cm, u_cm_s, half_v2_cm2_s2, ...) and ``<stem>_truth.json`` (the
    scene, camera, law and the truth of frame 0). Returns the per-frame truth rows.

    Each frame is the base scene's model at that frame's h_m and v (the law's): with
    ``model="bcre"`` the quasi-static shape, a = v / gamma, whatever the front velocity.
    ``u_cm_s`` in the truth is the measured advance of those shapes (at ``h_ref_cm`` of
    :func:`growth_states`), not an input of the shape: the frames are not steady-growth
    (``bcre-growth``) shapes, so fitting them with that model and the measured u gives
    v = a gamma + u, about u above the truth's v. Each video frame passes through JPEG (q
    90) before H.264.
    """
    import pandas as pd

    base = base or Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0)
    camera = camera or Camera(width=960, height=540)
    law = law or GrowthLaw()
    if camera.width % 2 or camera.height % 2:
        raise ValueError("video width and height must be even")
    rows = growth_states(base, law, h_m_start_cm=h_m_start_cm, h_m_end_cm=h_m_end_cm,
                         n_frames=n_frames, fps=fps)
    out_video = Path(out_video)
    first_truth = encode_video(
        out_video, camera, ((r["frame"], dataclasses.replace(base, h_m_cm=r["h_m_cm"],
                                                             v_cm_s=r["v_cm_s"]))
                            for r in rows),
        fps=fps, seed=seed, crf=crf, frames_dir=frames_dir)
    stem = out_video.with_suffix("")
    pd.DataFrame(rows).to_csv(f"{stem}_truth.csv", index=False, float_format="%.9g")
    meta = {"scene": dataclasses.asdict(base), "camera": dataclasses.asdict(camera),
            "law": dataclasses.asdict(law), "fps": fps, "n_frames": n_frames, "seed": seed,
            "h_m_start_cm": h_m_start_cm, "h_m_end_cm": h_m_end_cm,
            "frame0": first_truth.to_dict() if first_truth else None,
            "pilevision_version": __version__}
    Path(f"{stem}_truth.json").write_text(json.dumps(meta, indent=1))
    return rows
