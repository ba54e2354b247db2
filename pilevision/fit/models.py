"""Surface-shape models of the flank of a 2D granular pile.

All four models share one explicit form (the integrated surface equation of Jin, Xu &
Makse, *Surface Shape of Two-Dimensional Granular Piles*)::

    x - x_p = (h_m - h)/t_r + (a/t_r) ln(h_m/h)
    h(x)    = a * omega( ln(h_m/a) + (h_m - (x - x_p) t_r)/a )

with t_r = tan(theta_c), ``omega`` the Wright omega function and a length ``a`` (cm)
that depends on the model:

=================  ==========================  ======================
model              a                           free shape parameters
=================  ==========================  ======================
wedge              0                           t_r
alonso-herrmann    l_e * t_r                   t_r, l_e
bcre               v / gamma                   t_r, v (gamma given)
bcre-growth        (v - u) / gamma             t_r, v (u, gamma given)
=================  ==========================  ======================

``s`` is the distance from the peak along the flank (``s >= 0`` downhill); in cell
coordinates ``s = direction * (x - x_p)`` with ``direction = +1`` for a flank running to
increasing x. The functions here are pure and vectorised; :mod:`pilevision.fit.flank` builds
the fit on :func:`h_derivatives` (analytic Jacobian) and :func:`guess_shape`.

Notes
-----
On one flank the curve depends on ``h_m`` and ``x_p`` only through
``C = h_m + a ln(h_m) + x_p t_r``: the two cannot both be fitted. The fit takes ``h_m``
from the data and fits ``x_p``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._kernels import omega_array, omega_derivatives, omega_refine, shape_guess

__all__ = [
    "MODEL_NAMES", "ParamSpec", "Model", "MODELS", "get_model",
    "shape_length", "h_of_s", "s_of_h", "slope_of_s", "h_derivatives",
    "h_of_x", "x_of_h", "slope_of_x", "guess_shape",
]

from .names import MODEL_NAMES  # noqa: E402  (one list, light to import)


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
    # Wright omega, compiled (:func:`pilevision.fit._kernels.omega1`: scipy's wrightomega to a
    # few ulp, without its complex arithmetic; a fitted curve is drawn on every frame)
    return a * omega_array(np.ascontiguousarray(z, dtype=float).ravel()).reshape(z.shape)


def s_of_h(h, *, h_m: float, t_r: float, a: float) -> np.ndarray:
    """Distance from the peak (cm) at which the flank has height ``h`` (cm)."""
    h = np.asarray(h, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (h_m - h) / t_r
        if a > 0:
            s = s + (a / t_r) * np.log(h_m / h)
    return s


def slope_of_s(s, *, h_m: float, t_r: float, a: float) -> np.ndarray:
    """dh/ds = -t_r h/(h + a): -t_r near the peak (h >> a), flat in the tail."""
    h = h_of_s(s, h_m=h_m, t_r=t_r, a=a)
    if a <= 0:
        return np.where(h > 0, -t_r, 0.0)
    return -t_r * h / (h + a)


def h_derivatives(s, *, h_m: float, t_r: float, a: float):
    """Height and its analytic derivatives at distance ``s`` from the peak.

    Parameters
    ----------
    s : array_like
        Distance from the peak along the flank (cm); not clipped (``s < 0`` continues
        the curve above ``h_m``).
    h_m, t_r, a : float
        Peak height (cm), tan(angle of repose), shape length (cm, ``>= 0``).

    Returns
    -------
    h, dh_ds, dh_dtr, dh_da : ndarray
        Height (cm) and its partial derivatives. With ``g = h/(h + a)`` (implicit
        differentiation of ``t_r s = h_m - h + a ln(h_m/h)``): ``dh/ds = -t_r g``,
        ``dh/dt_r = -s g``, ``dh/da = ln(h_m/h) g``; ``dh/dx_p = -direction dh/ds``.
        For ``a = 0`` the straight line, *not* clipped at the floor, and ``dh_da`` is
        the one-sided limit ``ln(h_m/h)`` where ``h > 0`` (else 0).
    """
    s = np.asarray(s, dtype=float)
    if a <= 0:
        h = h_m - s * t_r
        one = np.ones_like(h)
        with np.errstate(divide="ignore", invalid="ignore"):
            dh_da = np.where(h > 0, np.log(h_m / np.where(h > 0, h, 1.0)), 0.0)
        return h, -t_r * one, -s, dh_da
    return _h_derivatives_omega(s, h_m, t_r, a)[:4]


def _h_derivatives_omega(s, h_m, t_r, a, w0=None):
    """:func:`h_derivatives` for ``a > 0``, also returning omega (``h/a``) for a warm start.

    ``w0``: omega at nearby parameters (same points), refined by Fritsch's iteration when it
    is close enough (:func:`pilevision.fit._kernels.omega_refine`, a few times cheaper, as the
    fit's iterations move it little); else :func:`pilevision.fit._kernels.omega_array` (the
    compiled fit's omega, to the bit; scipy's ``wrightomega`` to a few ulp).
    """
    s = np.asarray(s, dtype=float)
    shape = s.shape
    s = np.ascontiguousarray(s.ravel())
    lnq = math.log(h_m / a)
    z = lnq + (h_m - s * t_r) / a
    ok = False
    if w0 is not None and w0.shape == z.shape:
        ok, w = omega_refine(z, w0)
    if not ok:
        w = omega_array(z)
    out = omega_derivatives(s, z, w, lnq, a, t_r)
    return (*(v.reshape(shape) for v in out), w)


def h_of_x(x_cm, *, x_p: float, h_m: float, t_r: float, a: float,
           direction: int = 1) -> np.ndarray:
    """Height (cm) at cell coordinate ``x_cm`` of a flank with peak offset ``x_p``."""
    return h_of_s(direction * (np.asarray(x_cm, dtype=float) - x_p), h_m=h_m, t_r=t_r, a=a)


def x_of_h(h_cm, *, x_p: float, h_m: float, t_r: float, a: float,
           direction: int = 1) -> np.ndarray:
    """Cell coordinate (cm) where the flank has height ``h_cm``."""
    return x_p + direction * s_of_h(h_cm, h_m=h_m, t_r=t_r, a=a)


def slope_of_x(x_cm, *, x_p: float, h_m: float, t_r: float, a: float,
               direction: int = 1) -> np.ndarray:
    """dh/dx (dimensionless) at cell coordinate ``x_cm``."""
    s = direction * (np.asarray(x_cm, dtype=float) - x_p)
    return direction * slope_of_s(s, h_m=h_m, t_r=t_r, a=a)


def guess_shape(x_cm, h_cm, *, h_m: float, direction: int = 1, t_r: float | None = None,
                tail: bool = True, h_min: float = 0.0) -> tuple[float, float, float]:
    """Starting values ``(x_p, t_r, a)`` from a flank's points, by linear least squares.

    The local slope angle alpha obeys ``cot(alpha) = 1/t_r + (a/t_r)/h``; integrated
    over h this is ``direction*x = direction*x_p + (h_m - h)/t_r + (a/t_r) ln(h_m/h)``,
    linear in ``(direction*x_p, 1/t_r, a/t_r)``. Fitting the integrated form avoids
    differentiating noisy data. Points with ``h <= h_min`` (the far tail, lost in the
    noise) are left out; one pass of reweighting (Tukey biweight on the x residuals)
    makes the guess robust to outliers.

    Parameters
    ----------
    x_cm, h_cm : array_like, shape (n,)
        Flank points in cell coordinates (cm).
    h_m : float
        Peak height (cm), from the data.
    direction : {+1, -1}
        +1 when the flank runs to increasing x.
    t_r : float, optional
        Known tan(angle of repose): only ``x_p`` (and ``a``) are estimated.
    tail : bool
        False for the wedge (``a = 0``).
    h_min : float
        Points at or below this height (cm) are ignored.

    Returns
    -------
    x_p, t_r, a : float
        NaN where the data cannot determine them (fewer than 3 usable points);
        ``a`` is clipped at 0.
    """
    x = np.ascontiguousarray(x_cm, dtype=float).ravel()
    h = np.ascontiguousarray(h_cm, dtype=float).ravel()
    if x.shape != h.shape:
        raise ValueError(f"x_cm and h_cm must have one size, got {x.size} and {h.size}")
    # (a starting value needs no more than ~800 points: every (n // 400)-th of more)
    x_p, t, a = shape_guess(x, h, float(h_m), float(direction),
                            math.nan if t_r is None else float(t_r), t_r is not None,
                            bool(tail), float(h_min))
    return float(x_p), float(t), float(a)


@dataclass(frozen=True)
class ParamSpec:
    """Name, unit, bounds and meaning of one model parameter."""

    name: str
    unit: str
    lower: float
    upper: float
    description: str


_X_P = ParamSpec("x_p_cm", "cm", -np.inf, np.inf, "offset of the curve (x where h = h_m)")
_ANGLE = ParamSpec("angle_deg", "deg", 1.0, 85.0, "angle of repose theta_c")
_L_E = ParamSpec("l_e_cm", "cm", 0.0, np.inf, "Alonso-Herrmann fitting length l_e")
_V = ParamSpec("v_cm_s", "cm/s", 0.0, np.inf, "BCRE rolling-grain velocity v")


@dataclass(frozen=True)
class Model:
    """One surface-shape model: its parameters and the map to the shape length ``a``.

    Attributes
    ----------
    name : str
        One of :data:`MODEL_NAMES`.
    params : tuple of ParamSpec
        Fitted parameters (``x_p_cm``, ``angle_deg`` and the shape parameter, if any).
        ``h_m`` is measured, ``gamma`` and ``u`` are given.
    has_tail : bool
        False for the wedge (``a = 0``).
    needs_gamma : bool
        True when the shape parameter is ``v`` (then ``a = (v - u)/gamma``).
    """

    name: str
    params: tuple
    has_tail: bool
    needs_gamma: bool
    description: str

    @property
    def param_names(self) -> tuple:
        return tuple(p.name for p in self.params)

    @property
    def shape_param(self) -> str | None:
        """Name of the tail parameter (``l_e_cm``, ``v_cm_s``) or None."""
        return self.params[2].name if len(self.params) > 2 else None

    def a_from(self, *, t_r: float, value: float = 0.0, gamma: float = np.nan,
               u: float = 0.0) -> float:
        """Shape length ``a`` (cm) from the shape parameter ``value``."""
        if self.name == "wedge":
            return 0.0
        if self.name == "alonso-herrmann":
            return value * t_r
        return (value - u) / gamma

    def value_from(self, *, t_r: float, a: float, gamma: float = np.nan,
                   u: float = 0.0) -> tuple[float, np.ndarray]:
        """Shape parameter from ``a`` and its gradient with respect to ``(t_r, a)``."""
        if self.name == "wedge":
            return np.nan, np.zeros(2)
        if self.name == "alonso-herrmann":
            return a / t_r, np.array([-a / t_r**2, 1.0 / t_r])
        return a * gamma + u, np.array([0.0, gamma])

    def h(self, x_cm, *, x_p: float, h_m: float, t_r: float, a: float = 0.0,
          direction: int = 1) -> np.ndarray:
        """Height (cm) at cell x; see :func:`h_of_x`."""
        return h_of_x(x_cm, x_p=x_p, h_m=h_m, t_r=t_r, a=a if self.has_tail else 0.0,
                      direction=direction)

    def x(self, h_cm, *, x_p: float, h_m: float, t_r: float, a: float = 0.0,
          direction: int = 1) -> np.ndarray:
        """Cell x (cm) at height h; see :func:`x_of_h`."""
        return x_of_h(h_cm, x_p=x_p, h_m=h_m, t_r=t_r, a=a if self.has_tail else 0.0,
                      direction=direction)

    def slope(self, x_cm, *, x_p: float, h_m: float, t_r: float, a: float = 0.0,
              direction: int = 1) -> np.ndarray:
        """dh/dx at cell x; see :func:`slope_of_x`."""
        return slope_of_x(x_cm, x_p=x_p, h_m=h_m, t_r=t_r, a=a if self.has_tail else 0.0,
                          direction=direction)

    def jacobian(self, x_cm, *, x_p: float, h_m: float, t_r: float, a: float = 0.0,
                 direction: int = 1) -> np.ndarray:
        """dh/d(x_p, t_r, a) at cell x, shape (n, 3) (analytic)."""
        s = direction * (np.asarray(x_cm, dtype=float) - x_p)
        _, dh_ds, dh_dt, dh_da = h_derivatives(s, h_m=h_m, t_r=t_r,
                                               a=a if self.has_tail else 0.0)
        return np.stack([-direction * dh_ds, dh_dt, dh_da], axis=1)

    def guess(self, x_cm, h_cm, *, h_m: float, direction: int = 1,
              t_r: float | None = None, h_min: float = 0.0) -> tuple[float, float, float]:
        """Starting ``(x_p, t_r, a)``; see :func:`guess_shape`."""
        return guess_shape(x_cm, h_cm, h_m=h_m, direction=direction, t_r=t_r,
                           tail=self.has_tail, h_min=h_min)


MODELS = {
    "wedge": Model("wedge", (_X_P, _ANGLE), False, False,
                   "straight flank at the angle of repose"),
    "alonso-herrmann": Model("alonso-herrmann", (_X_P, _ANGLE, _L_E), True, False,
                             "Alonso & Herrmann 1996: log tail of length l_e"),
    "bcre": Model("bcre", (_X_P, _ANGLE, _V), True, True,
                  "BCRE quasi-static (paper Eq. Hs2): a = v/gamma"),
    "bcre-growth": Model("bcre-growth", (_X_P, _ANGLE, _V), True, True,
                         "BCRE steady growth (paper Eq. H): a = (v - u)/gamma"),
}


def get_model(name: str) -> Model:
    """The :class:`Model` called ``name`` (case-insensitive)."""
    key = str(name).lower().replace("_", "-")
    if key not in MODELS:
        raise ValueError(f"model must be one of {MODEL_NAMES}, got {name!r}")
    return MODELS[key]
