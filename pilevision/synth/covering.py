"""Scenes of piles that cover most or all of the floor (:func:`floor_covering_scene`): the
bottom corners hidden, for the calibration's inferred corners
(:mod:`pilevision.calibrate.hidden`)."""

from __future__ import annotations

from .scenes import Scene

__all__ = ["floor_covering_scene"]

#: floor-covering piles (:func:`floor_covering_scene`): share of the floor -> peak
#: position, height and angle (sand, v 15 cm/s, gamma 20/s): the straight flank's foot at
#: 56 %, 72 % and beyond the far wall, the tail beyond it
_COVERING = {0.6: (8.0, 12.0, 35.0), 0.8: (10.0, 14.0, 32.0), 1.0: (15.0, 15.0, 30.0)}


def floor_covering_scene(fraction: float, **kw) -> Scene:
    """A pile covering ``fraction`` (0.6, 0.8 or 1.0) of the floor edge with its visible
    part: at 1.0 it reaches the far wall and no floor is seen. ``kw`` changes the
    :class:`Scene` (the defaults: sand, v 15 cm/s, gamma 20/s)."""
    if fraction not in _COVERING:
        raise ValueError(f"fraction must be one of {sorted(_COVERING)}, got {fraction!r}")
    x_p, h_m, ang = _COVERING[fraction]
    base = dict(material="sand", gamma_per_s=20.0, v_cm_s=15.0, x_p_cm=x_p, h_m_cm=h_m,
                angle_deg=ang)
    return Scene(**{**base, **kw})
