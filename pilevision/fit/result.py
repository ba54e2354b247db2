"""The outcome of a flank fit: its flags, its parameters and the :class:`FitResult`.

:class:`FitResult` is what :func:`pilevision.fit.flank.fit_flank` and
:func:`pilevision.fit.flank.fit_profile` return, for a success and a failure alike (a
failed fit has ``success=False``, a ``message`` and ``flags``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from .models import h_of_x

__all__ = ["FitFlag", "Param", "FitResult"]

_NAN = float("nan")
_Z95 = 1.959963984540054    # the two-sided 95 % quantile of the normal distribution


class FitFlag(enum.IntFlag):
    """Bit flags of fit outcomes (photutils style); ``FitResult.flags`` holds their names."""

    NO_CONVERGENCE = 1
    NO_COVARIANCE = 2
    AT_BOUND = 4
    FEW_POINTS = 8
    BAD_INPUT = 16
    NO_GAMMA = 32
    NO_TAIL = 64
    NOISE_ESTIMATED = 128
    DROPPED_POINTS = 256
    BOOTSTRAP = 512
    BOOTSTRAP_FAILURES = 1024
    TOWARD_FLANK_DROPPED = 2048
    TOWARD_FLANK_STRAIGHT = 4096
    TOWARD_SHAPE_UNDECIDED = 8192
    TOWARD_FLANK_AT_WALL = 16384
    MODEL_MISFIT = 32768


@dataclass(frozen=True)
class Param:
    """One parameter: value, standard error, 95 % interval, free or fixed, at a bound.

    A fixed (given or measured) parameter has ``free=False``, ``stderr=0`` and a
    zero-width interval: its value is an assumption. A free parameter whose error is
    unknown has ``stderr=NaN`` (and a flag on the result).
    """

    value: float
    stderr: float
    ci95: tuple
    free: bool
    at_bound: bool
    unit: str

    def to_dict(self) -> dict:
        return {"value": self.value, "stderr": self.stderr, "ci95": list(self.ci95),
                "free": self.free, "at_bound": self.at_bound, "unit": self.unit}


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_flank` / :func:`fit_profile`.

    Lengths in cm, angles in degrees, velocities in cm/s, gamma in 1/s. ``a_cm = v/gamma``
    (BCRE) is the shape length, ``tail_length_cm = a/t_r`` the log coefficient ``l_e``.
    ``v_cm_s`` is ``gamma * a (+ u)``: it scales with the gamma assumed and its error
    excludes gamma's. Failed fits have ``success=False``, a ``message`` and ``flags``.
    ``wedge_angle_deg`` (and its error) is the straight wedge's angle on the same flank(s),
    reported beside a tail model's (:func:`pilevision.fit.flank.fit_profile`; the angle
    itself for the wedge; NaN where not fitted). ``tail_model_angle_deg`` is the tail
    model's angle where the result fell back to the wedge (flag ``model_misfit``).
    """

    model: str
    params: dict
    angle_deg: float = _NAN
    angle_err_deg: float = _NAN
    t_r: float = _NAN
    a_cm: float = _NAN
    a_err_cm: float = _NAN
    tail_length_cm: float = _NAN
    tail_length_err_cm: float = _NAN
    v_cm_s: float = _NAN
    v_err_cm_s: float = _NAN
    gamma_per_s: float = _NAN
    u_cm_s: float = _NAN
    R_m_cm: float = _NAN
    R_m_err_cm: float = _NAN
    x_p_cm: float = _NAN
    x_p_err_cm: float = _NAN
    h_m_cm: float = _NAN
    noise_cm: float = _NAN
    rms_residual_cm: float = _NAN
    redchi: float = _NAN
    aic: float = _NAN
    bic: float = _NAN
    n_points: int = 0
    n_used: int = 0
    success: bool = False
    message: str = ""
    flags: tuple = ()
    has_tail: bool | None = None
    delta_aic_tail: float = _NAN
    direction: int = 1
    flank: str = "away"
    uncertainty: str = "covariance"
    stderr_covariance: dict = field(default_factory=dict)
    n_iterations: int = 0
    curves: tuple = ()      # ((direction, x_p_cm, tailed), ...) one per fitted flank
    edge_systematic_cm: float = 0.0  # height systematic included in the errors (cm)
    wedge_angle_deg: float = _NAN
    wedge_angle_err_deg: float = _NAN
    tail_model_angle_deg: float = _NAN

    def __bool__(self) -> bool:
        return bool(self.success)

    @property
    def flag_bits(self) -> FitFlag:
        """The flags as a :class:`FitFlag` bit set."""
        out = FitFlag(0)
        for name in self.flags:
            out |= FitFlag[name.upper()]
        return out

    def h_fit(self, x_cm) -> np.ndarray:
        """The fitted curve h (cm) at cell coordinates ``x_cm`` (NaN for a failed fit).

        With both flanks fitted, the lower of the two curves (the peaked surface).
        """
        x = np.asarray(x_cm, dtype=float)
        if not self.curves or not np.isfinite(self.t_r):
            return np.full(x.shape, np.nan)
        a = self.a_cm if np.isfinite(self.a_cm) else 0.0
        hs = [h_of_x(x, x_p=xp, h_m=self.h_m_cm, t_r=self.t_r, a=a if tailed else 0.0,
                     direction=d)
              for d, xp, tailed in self.curves]
        return np.minimum.reduce(hs) if len(hs) > 1 else hs[0]

    def summary(self) -> dict:
        """A JSON-ready dict of the result (NaN kept as NaN)."""
        out = {}
        for k in ("model", "angle_deg", "angle_err_deg", "t_r", "a_cm", "a_err_cm",
                  "tail_length_cm", "tail_length_err_cm", "v_cm_s", "v_err_cm_s",
                  "gamma_per_s", "u_cm_s", "R_m_cm", "R_m_err_cm", "x_p_cm", "x_p_err_cm",
                  "h_m_cm", "noise_cm", "rms_residual_cm", "redchi", "aic", "bic",
                  "n_points", "n_used", "success", "message", "has_tail", "delta_aic_tail",
                  "direction", "flank", "uncertainty", "n_iterations",
                  "edge_systematic_cm", "wedge_angle_deg", "wedge_angle_err_deg",
                  "tail_model_angle_deg"):
            v = getattr(self, k)
            out[k] = v.item() if isinstance(v, np.generic) else v
        out["flags"] = list(self.flags)
        out["params"] = {k: p.to_dict() for k, p in self.params.items()}
        out["stderr_covariance"] = dict(self.stderr_covariance)
        out["h_m_source"] = "measured (peak of the profile); x_p fitted"
        out["v_note"] = (f"v = gamma*a + u scales with the gamma assumed "
                         f"(gamma_per_s = {self.gamma_per_s}); v_err excludes gamma's error")
        return out


def _replace(result, **changes):
    """``dataclasses.replace`` for a :class:`FitResult` (every field set by ``__init__``, no
    ``__post_init__``): its attributes copied and the changes set, without the 37-field
    ``__init__`` of a frozen dataclass (a twentieth of the time; a fit makes two)."""
    unknown = changes.keys() - result.__dataclass_fields__.keys()
    if unknown:
        raise TypeError(f"FitResult has no field(s) {sorted(unknown)}")
    new = object.__new__(type(result))
    attrs = new.__dict__
    attrs.update(result.__dict__)
    attrs.update(changes)
    return new


def _failed(model, message, flags, *, n_points=0, h_m=_NAN, gamma=_NAN, u=_NAN,
            direction=1, flank="away"):
    return FitResult(model=model.name, params={}, n_points=int(n_points), h_m_cm=float(h_m),
                     gamma_per_s=float(gamma), u_cm_s=float(u), success=False,
                     message=message, flags=tuple(sorted(set(flags))), direction=direction,
                     flank=flank)
