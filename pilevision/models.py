"""Surface-shape models of the flank of a 2D granular pile.

All four models share one explicit form (see ``docs/physics.md``)::

    x - x_p = (h_m - h)/t_r + (a/t_r) ln(h_m/h)
    h(x)    = a * omega( ln(h_m/a) + (h_m - (x - x_p) t_r)/a )

with t_r = tan(theta_c) and a length ``a`` (cm) that depends on the model:

=================  ==========================  ======================
model              a                           free shape parameters
=================  ==========================  ======================
wedge              0                           t_r
alonso-herrmann    l_e * t_r                   t_r, l_e
bcre               v / gamma                   t_r, v (gamma given)
bcre-growth        (v - u) / gamma             t_r, v (u, gamma given)
=================  ==========================  ======================

``x`` here is the distance from the peak along the flank (``s >= 0``); the
caller maps it to cell coordinates with the flank's direction.
"""

from __future__ import annotations

import numpy as np
from scipy.special import wrightomega

MODEL_NAMES = ("wedge", "alonso-herrmann", "bcre", "bcre-growth")


def shape_length(model: str, *, t_r: float, l_e: float = 0.0, v: float = 0.0,
                 u: float = 0.0, gamma: float = np.nan) -> float:
    """The length ``a`` (cm) of the explicit form for ``model``."""
    if model == "wedge":
        return 0.0
    if model == "alonso-herrmann":
        return float(l_e * t_r)
    if model == "bcre":
        return float(v / gamma)
    if model == "bcre-growth":
        return float((v - u) / gamma)
    raise ValueError(f"model must be one of {MODEL_NAMES}, got {model!r}")


def h_of_s(s, *, h_m: float, t_r: float, a: float) -> np.ndarray:
    """Height (cm) at distance ``s`` (cm, >= 0 downhill) from the peak.

    ``a = 0`` is the straight wedge, clipped at the floor (h = 0).
    """
    s = np.asarray(s, dtype=float)
    if a <= 0:
        return np.clip(h_m - s * t_r, 0.0, None)
    z = np.log(h_m / a) + (h_m - s * t_r) / a
    return a * np.real(wrightomega(z))


def s_of_h(h, *, h_m: float, t_r: float, a: float) -> np.ndarray:
    """Distance from the peak (cm) at which the flank has height ``h`` (cm)."""
    h = np.asarray(h, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (h_m - h) / t_r
        if a > 0:
            s = s + (a / t_r) * np.log(h_m / h)
    return s
