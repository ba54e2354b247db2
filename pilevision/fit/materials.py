"""Material presets from the paper's Table 1 (Jin, Xu & Makse).

A preset's angle is a default and a starting value, not a truth: angles of repose depend
on the cell and on how the pile was prepared. gamma is known only for sugar (23/s) and
sand (20/s) (Makse, Ball, Stanley & Warr, PRE 58, 3357, 1998); elsewhere it is NaN and
``v`` cannot be computed from a fit (``a_cm`` and ``tail_length_cm`` still can).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Material", "MATERIALS", "MATERIAL_NAMES", "get_material"]


@dataclass(frozen=True)
class Material:
    """One granular material.

    Attributes
    ----------
    name : str
        Preset key (lower case, e.g. ``"glass-spherical"``).
    shape : str
        Grain shape (Table 1).
    angle_deg : float
        Angle of repose theta_c (deg): a default / starting value.
    grain_size_mm : float
        Typical grain size (mm); ``grain_size_range_mm`` gives the quoted range.
    grain_size_range_mm : tuple of float
        (low, high) grain size (mm).
    gamma_per_s : float
        BCRE rate gamma (1/s), NaN when unknown.
    has_tail : bool
        Whether the paper reports a curved tail.
    surface : str
        Grain surface ("smooth" or "rough").
    colour_rgb : tuple of float
        Tint of the pile for the renderer, linear RGB in [0, 1]. Backlit, the pile is
        dark: these are dark tints, not the material's colour in reflected light.
    """

    name: str
    shape: str
    angle_deg: float
    grain_size_mm: float
    grain_size_range_mm: tuple
    gamma_per_s: float
    has_tail: bool
    surface: str
    colour_rgb: tuple

    @property
    def t_r(self) -> float:
        """tan(angle of repose)."""
        return math.tan(math.radians(self.angle_deg))

    @property
    def model(self) -> str:
        """The natural model: ``"bcre"`` with a tail, else ``"wedge"``."""
        return "bcre" if self.has_tail else "wedge"

    def fit_kwargs(self) -> dict:
        """Keywords for :func:`pilevision.fit.flank.fit_flank`: model, gamma, starting angle."""
        g = self.gamma_per_s
        return {"model": self.model, "gamma_per_s": None if math.isnan(g) else g,
                "angle_guess_deg": self.angle_deg}


_NAN = float("nan")

MATERIALS = {
    m.name: m for m in (
        Material("glass-spherical", "spherical", 30.0, 0.3, (0.3, 0.3), _NAN, False,
                 "smooth", (0.06, 0.07, 0.08)),
        Material("glass-nonspherical", "non-spherical", 39.0, 1.25, (1.25, 1.25), _NAN,
                 True, "rough", (0.07, 0.07, 0.08)),
        Material("pmma", "spherical", 37.0, 0.475, (0.45, 0.5), _NAN, True, "smooth",
                 (0.08, 0.06, 0.06)),
        Material("sugar", "cubic", 45.0, 0.8, (0.8, 0.8), 23.0, True, "rough",
                 (0.09, 0.085, 0.075)),
        Material("sand", "irregular", 39.0, 0.3, (0.3, 0.3), 20.0, True, "smooth",
                 (0.09, 0.07, 0.04)),
    )
}

MATERIAL_NAMES = tuple(MATERIALS)

_ALIASES = {"glass": "glass-spherical", "glass-beads": "glass-spherical",
            "glass-non-spherical": "glass-nonspherical"}


def get_material(name: str) -> Material:
    """The preset called ``name`` (case-insensitive; ``_`` and spaces read as ``-``).

    Raises
    ------
    ValueError
        For an unknown name; the message lists the known ones.
    """
    key = str(name).strip().lower().replace("_", "-").replace(" ", "-")
    key = _ALIASES.get(key, key)
    if key not in MATERIALS:
        raise ValueError(f"material must be one of {', '.join(MATERIAL_NAMES)}; got {name!r}")
    return MATERIALS[key]
