"""Across frames of a growing pile: front velocity u, and v^2/2 against the drop height H.

Everything here works on the frames table (``tables.FRAME_COLUMNS``), one row per frame,
failed rows included (they carry NaN and are ignored). Nothing here reads images or plots.

Front velocity
    The away flank of a growing pile advances. Its position is measured on the *fitted*
    curve (not the noisy foot): the x at which the curve crosses a fixed reference height
    ``h_ref``,

        x_ref = x_p + away * [ (h_m - h_ref)/t_r + (a/t_r) ln(h_m/h_ref) ],

    and ``u`` is the slope of a local straight-line regression of ``away * x_ref`` against
    ``time_s`` over a window of ok frames centred on each frame. ``u << v`` is the
    quasi-static assumption of the paper; ``u_over_v`` is the check.

Energy against drop height
    The paper finds v^2/2 linear in H for large H and levelling off to a constant as H -> 0.
    :func:`fit_energy_vs_H` fits a straight line and the two-segment (hinge) model

        v^2/2 = c0 + g_eff * max(H - H_star, 0)

    by weighted least squares (sigma of v^2/2 = v * v_err), profiling the chi-square over
    ``H_star``, and states the evidence for the levelling off (delta AIC, F-test).
    Errors correlated from frame to frame (frames in time order) are measured from the
    residuals' autocorrelation and widen every error, interval and test statistic by the
    variance factor ``serial_tau`` (1 for independent errors).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd
from scipy import optimize, special

from .._json import json_clean
from ..tables import STATUS_OK, V_VS_H_COLUMNS

__all__ = [
    "EnergyFit",
    "add_growth_columns",
    "fit_energy_vs_H",
    "front_position",
    "front_velocity",
    "ok_mask",
    "v_vs_H_table",
    "gammas_used",
]

# chi-square increments of the profile-likelihood intervals (one parameter)
_DCHI2_68 = 1.0
_DCHI2_95 = 3.841458820694124


def _num(df: pd.DataFrame, col: str) -> np.ndarray:
    """Column as float array (NaN when the column is absent or not numeric)."""
    if col not in df.columns:
        return np.full(len(df), np.nan)
    return pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=float)


def ok_mask(frames_df: pd.DataFrame) -> np.ndarray:
    """Boolean array: rows whose ``status`` is ``"ok"``."""
    if "status" not in frames_df.columns:
        raise ValueError("frames_df must have a 'status' column")
    return (frames_df["status"].astype(str).str.strip() == STATUS_OK).to_numpy()


def _groups(frames_df: pd.DataFrame) -> list[np.ndarray]:
    """Positional index arrays, one per source (one group when there is no source column)."""
    if "source" not in frames_df.columns or len(frames_df) == 0:
        return [np.arange(len(frames_df))]
    codes, _ = pd.factorize(frames_df["source"].astype(str), sort=True)
    return [np.flatnonzero(codes == c) for c in range(codes.max() + 1)]


def _directions(frames_df: pd.DataFrame, direction) -> np.ndarray:
    if direction == "auto":
        for col in ("direction", "away"):   # the fitted flank's side (frames.csv has it)
            if col in frames_df.columns:
                d = np.sign(_num(frames_df, col))
                return np.where(np.isfinite(d) & (d != 0), d, 1.0)
        return np.ones(len(frames_df))
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1, -1 or 'auto', got {direction!r}")
    return np.full(len(frames_df), float(direction))


def _flank_arrays(frames_df: pd.DataFrame, direction):
    """(ok-and-finite mask, direction, x_p, h_m, t_r, a) as float arrays."""
    d = _directions(frames_df, direction)
    x_p = _num(frames_df, "x_p_fit_cm")
    h_m = _num(frames_df, "h_m_cm")
    ang = _num(frames_df, "angle_deg")
    a = np.nan_to_num(_num(frames_df, "a_cm"), nan=0.0)
    good = (ok_mask(frames_df) & np.isfinite(x_p) & np.isfinite(h_m) & (h_m > 0)
            & np.isfinite(ang) & (ang > 0) & (ang < 90) & (a >= 0))
    t_r = np.where(good, np.tan(np.radians(np.where(good, ang, 45.0))), np.nan)
    return good, d, x_p, h_m, t_r, a


def _x_at(h_ref, x_p, h_m, t_r, a, d):
    """x of the fitted curve at height h_ref (arrays of equal shape, all valid)."""
    return x_p + d * ((h_m - h_ref) / t_r + (a / t_r) * np.log(h_m / h_ref))


def front_position(frames_df: pd.DataFrame, h_ref_cm, *, direction="auto") -> np.ndarray:
    """x (cm) where each frame's fitted away-flank curve has height ``h_ref_cm``.

    Parameters
    ----------
    frames_df : DataFrame
        Frames table with ``status``, ``x_p_fit_cm``, ``h_m_cm``, ``angle_deg``, ``a_cm``.
    h_ref_cm : float or array of shape (n_rows,)
        Reference height(s) in cm, > 0.
    direction : {+1, -1, "auto"}
        Side of the fitted flank (+1: towards increasing x). ``"auto"`` uses the
        ``direction`` column (frames.csv's; or an ``away`` column) when the table has one,
        else +1 (pour point at the left wall).

    Returns
    -------
    ndarray of shape (n_rows,)
        NaN for failed rows and where the fitted curve is undefined. ``a_cm`` NaN is taken
        as 0 (the wedge has no tail).
    """
    good, d, x_p, h_m, t_r, a = _flank_arrays(frames_df, direction)
    h_ref = np.broadcast_to(np.asarray(h_ref_cm, dtype=float), x_p.shape)
    good = good & np.isfinite(h_ref) & (h_ref > 0)
    out = np.full(len(frames_df), np.nan)
    out[good] = _x_at(h_ref[good], x_p[good], h_m[good], t_r[good], a[good], d[good])
    return out


def front_velocity(frames_df: pd.DataFrame, *, window: int = 5, min_frames: int = 3,
                   h_ref_cm: float | None = None, h_ref_fraction: float = 0.5,
                   direction="auto") -> pd.Series:
    """Front velocity u (cm/s) of the away flank, per frame.

    Parameters
    ----------
    frames_df : DataFrame
        Frames table (``source``, ``time_s``, ``status``, ``x_p_fit_cm``, ``h_m_cm``,
        ``angle_deg``, ``a_cm``). Rows may be in any order; several sources are handled
        separately.
    window : int
        Number of ok frames (>= 2) in the local linear regression of the front position
        against time, centred on each frame (shifted inwards at the ends of a run).
    min_frames : int
        Fewest ok frames needed in a window; fewer gives NaN.
    h_ref_cm : float, optional
        Fixed reference height (cm). Default: ``h_ref_fraction`` times the lowest peak
        height in each window, so the reference height lies on every curve of the window.
    h_ref_fraction : float
        See ``h_ref_cm``; in (0, 1].
    direction : {+1, -1, "auto"}
        See :func:`front_position`. u > 0 means the flank advances away from the peak.

    Returns
    -------
    Series ``u_cm_s`` aligned with ``frames_df.index``; NaN for failed rows, rows without
    time, and windows with too few ok frames.

    Notes
    -----
    Any fixed height gives the same u for a flank that translates without changing shape;
    for a growing pile u is the advance of the curve at the reference height. A frame's
    own fit noise (on x_p, h_m, angle, a) is averaged over the window.
    """
    window = int(window)
    if window < 2:
        raise ValueError(f"window must be >= 2 frames, got {window}")
    if not 2 <= int(min_frames) <= window:
        raise ValueError(f"min_frames must be in [2, window], got {min_frames}")
    if h_ref_cm is not None and not (np.isfinite(h_ref_cm) and h_ref_cm > 0):
        raise ValueError(f"h_ref_cm must be a positive number, got {h_ref_cm!r}")
    if not 0 < h_ref_fraction <= 1:
        raise ValueError(f"h_ref_fraction must be in (0, 1], got {h_ref_fraction!r}")
    u = np.full(len(frames_df), np.nan)
    for row, tw, x in front_windows(frames_df, window=window, min_frames=min_frames,
                                    h_ref_cm=h_ref_cm, h_ref_fraction=h_ref_fraction,
                                    direction=direction):
        if np.ptp(tw) > 0:
            u[row] = np.polyfit(tw, x, 1)[0]
    return pd.Series(u, index=frames_df.index, name="u_cm_s")


def front_windows(frames_df: pd.DataFrame, *, window: int, min_frames: int, h_ref_cm,
                  h_ref_fraction: float, direction):
    """``(row, times, front positions)`` of each usable frame's window, as
    :func:`front_velocity` fits them (positions ``x`` at the window's reference height,
    signed so that the flank's advance is positive)."""
    good, d, x_p, h_m, t_r, a = _flank_arrays(frames_df, direction)
    t = _num(frames_df, "time_s")
    for _, windows in time_windows(frames_df, good & np.isfinite(t), window, min_frames):
        for row, w in windows:
            h_ref = h_ref_cm if h_ref_cm is not None else h_ref_fraction * h_m[w].min()
            yield row, t[w], d[w] * _x_at(h_ref, x_p[w], h_m[w], t_r[w], a[w], d[w])


def time_windows(frames_df: pd.DataFrame, usable, window: int, min_frames: int):
    """Per source, ``(rows, windows)``: its ``usable`` rows in time order and, for each,
    ``(row, the positions of the window of window rows centred on it)`` (shifted inwards
    at the ends of the run); sources with fewer than ``min_frames`` usable rows are left
    out. What :func:`front_velocity` and the rates' slopes fit their lines over."""
    for idx, pos in time_window_positions(frames_df, usable, window, min_frames):
        yield idx, [(idx[k], pos[k]) for k in range(len(idx))]


def time_window_positions(frames_df: pd.DataFrame, usable, window: int, min_frames: int):
    """Per source, ``(rows, positions)``: the windows of :func:`time_windows` as one
    integer array, ``positions[k]`` the rows of the window centred on ``rows[k]`` (all of
    one source's windows have the same length, ``min(window, len(rows))``)."""
    t = _num(frames_df, "time_s")
    half = (window - 1) // 2
    for idx in _groups(frames_df):
        idx = idx[usable[idx]]
        idx = idx[np.argsort(t[idx], kind="stable")]
        n = len(idx)
        if n < min_frames:
            continue
        starts = np.clip(np.arange(n) - half, 0, max(n - window, 0))
        yield idx, idx[starts[:, None] + np.arange(min(window, n))]


def add_growth_columns(frames_df: pd.DataFrame, *, growth_model: bool = False,
                       **kw) -> pd.DataFrame:
    """Copy of ``frames_df`` with ``u_cm_s`` and ``u_over_v`` filled.

    ``growth_model`` (frames fitted with the bcre-growth model and u = 0, as the batch
    does): ``v_cm_s`` becomes the steady-growth v = gamma a + u, from ``a_cm`` and
    ``gamma_per_s`` (so that refilling adds u once); frames without a measured u keep
    gamma a. Other keyword arguments go to :func:`front_velocity`.
    """
    out = frames_df.copy(deep=False)     # (the columns set below replace, not write into)
    u = front_velocity(out, **kw).to_numpy()
    v = _num(out, "v_cm_s")
    if growth_model:
        ga = _num(out, "a_cm") * _num(out, "gamma_per_s")
        v = np.where(np.isfinite(ga), ga, v)
        v = np.where(np.isfinite(u), v + u, v)
        out["v_cm_s"] = v
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.isfinite(v) & (v != 0), u / v, np.nan)
    out["u_cm_s"] = u
    out["u_over_v"] = ratio
    return out


def gammas_used(table: pd.DataFrame) -> list[float]:
    """The distinct finite ``gamma_per_s`` of a frames or v-against-H table, sorted."""
    return sorted({float(g) for g in _num(table, "gamma_per_s") if np.isfinite(g)})


#: the frames-table columns :func:`v_vs_H_table` reads
V_VS_H_INPUTS = ("source", "frame", "time_s", "status", "H_cm", "v_cm_s", "v_err_cm_s",
                 "gamma_per_s")


def v_vs_H_table(frames_df: pd.DataFrame) -> pd.DataFrame:
    """The table behind the paper's Fig. 3b (columns ``tables.V_VS_H_COLUMNS``).

    Ok frames with finite ``H_cm`` and ``v_cm_s`` only, in frames-table order (sorted by
    source then time). ``half_v2_cm2_s2`` = v^2/2.
    """
    H = _num(frames_df, "H_cm")
    v = _num(frames_df, "v_cm_s")
    keep = ok_mask(frames_df) & np.isfinite(H) & np.isfinite(v)
    sub = frames_df.loc[keep, [c for c in V_VS_H_INPUTS if c in frames_df.columns]]
    if "source" in sub.columns:
        sub = sub.assign(_src=sub["source"].astype(str),
                         _t=_num(sub, "time_s")).sort_values(["_src", "_t"], kind="stable")
    out = pd.DataFrame({
        "source": (sub["source"].astype(str).to_numpy() if "source" in sub.columns
                   else np.full(len(sub), "", dtype=object)),
        "frame": sub["frame"].to_numpy() if "frame" in sub.columns else np.arange(len(sub)),
        "time_s": _num(sub, "time_s"),
        "H_cm": _num(sub, "H_cm"),
        "v_cm_s": _num(sub, "v_cm_s"),
        "v_err_cm_s": _num(sub, "v_err_cm_s"),
        "gamma_per_s": _num(sub, "gamma_per_s"),
    })
    out["half_v2_cm2_s2"] = 0.5 * out["v_cm_s"] ** 2
    return out.loc[:, list(V_VS_H_COLUMNS)].reset_index(drop=True)


# --------------------------------------------------------------------------- energy fit

@dataclass(frozen=True)
class EnergyFit:
    """Fit of v^2/2 against H: straight line and two-segment (hinge) model.

    ``slope_cm_s2`` / ``intercept_cm2_s2`` are those of the preferred model (``model``):
    the hinge's rising segment (extrapolated to H = 0) when ``levels_off``, else the line.
    Errors are 1-sigma: from the per-frame v errors, scaled up by sqrt(reduced chi-square)
    when the scatter exceeds them, never down (frames' errors are correlated in time: a run
    of frames off together moves the slope without adding scatter, so a reduced
    chi-square below 1 does not mean the errors are too large; scaled down, the slope's
    error was 1.4x too small over 25 rendered runs). Unweighted fits (no v errors) take
    the scale from the scatter. NaN where not computable, with a flag.

    Errors correlated from frame to frame carry less information than their number says.
    They are taken as AR(1): ``serial_rho1`` is the lag-1 autocorrelation of the weighted
    residuals in time order (pairs within one source only) plus ``k / n`` (what a fit of
    k parameters takes from it), clipped to [0, 0.95], and ``serial_tau`` =
    ``(1 + rho) / (1 - rho)`` the variance factor it implies. Every error and the H*
    intervals are widened by it (the variance times ``serial_tau``), the F statistic is
    divided by it and the AIC taken as the quasi-AIC (the log-likelihood over
    ``serial_tau``). With AR(1) errors of rho = 0.3-0.8 over 20-100 frames the slope's
    errors cover 62-78 % / 93-98 % (1 / 2 sigma; taken as independent, 28-37 % / 54-63 %
    at rho = 0.8) and a levelling off is found in 0.3 % of straight-line runs at most
    (3-6 % taken as independent). With independent errors ``serial_tau`` has a median of
    1.01-1.08 (95th percentile 1.4-2.5 from 100 to 20 frames) and the coverage is
    69-78 % / 97-98 %. (A sum over more lags, corrected for the fit as in the per-frame
    sandwich, ran away on 40 frames: tau 10 for independent errors.) Not estimated (tau 1,
    ``serial_rho1`` NaN) with fewer than 10 pairs of consecutive frames of one source, or
    residuals at round-off.
    """

    success: bool
    message: str
    n_points: int
    model: str = "none"                       # "line" or "hinge"
    slope_cm_s2: float = math.nan
    slope_err_cm_s2: float = math.nan
    intercept_cm2_s2: float = math.nan
    intercept_err_cm2_s2: float = math.nan
    # straight line v^2/2 = b0 + b1 H
    line_slope_cm_s2: float = math.nan
    line_slope_err_cm_s2: float = math.nan
    line_intercept_cm2_s2: float = math.nan
    line_intercept_err_cm2_s2: float = math.nan
    chi2_line: float = math.nan
    redchi_line: float = math.nan
    aic_line: float = math.nan
    # hinge v^2/2 = c0 + g_eff max(H - H_star, 0)
    g_eff_cm_s2: float = math.nan
    g_eff_err_cm_s2: float = math.nan
    c0_cm2_s2: float = math.nan
    c0_err_cm2_s2: float = math.nan
    H_star_cm: float = math.nan
    H_star_err_cm: float = math.nan
    H_star_ci68_cm: tuple = (math.nan, math.nan)
    H_star_ci95_cm: tuple = (math.nan, math.nan)
    n_below_H_star: int = 0
    chi2_hinge: float = math.nan
    redchi_hinge: float = math.nan
    aic_hinge: float = math.nan
    # evidence for the levelling off
    delta_aic: float = math.nan               # aic_line - aic_hinge (> 0 favours the hinge)
    f_stat: float = math.nan
    f_pvalue: float = math.nan                # nominal: H_star is not a regular parameter
    levels_off: bool = False
    weighted: bool = False
    H_range_cm: tuple = (math.nan, math.nan)
    rejected_index: tuple = ()                # outliers left out (positions in the input)
    serial_tau: float = 1.0                   # variance factor of frame-to-frame correlation
    serial_rho1: float = math.nan             # corrected lag-1 autocorrelation of residuals
    flags: tuple = field(default_factory=tuple)

    def __bool__(self) -> bool:
        return bool(self.success)

    def predict_line(self, H_cm) -> np.ndarray:
        """Straight-line v^2/2 (cm^2/s^2) at ``H_cm``."""
        H = np.asarray(H_cm, dtype=float)
        return self.line_intercept_cm2_s2 + self.line_slope_cm_s2 * H

    def predict_hinge(self, H_cm) -> np.ndarray:
        """Two-segment v^2/2 (cm^2/s^2) at ``H_cm``."""
        H = np.asarray(H_cm, dtype=float)
        return self.c0_cm2_s2 + self.g_eff_cm_s2 * np.maximum(H - self.H_star_cm, 0.0)

    @property
    def H_star_upper_cm(self) -> float:
        """Without a levelling off: the height below which one may still hide (the 95 %
        profile interval of H* reaching down to the lowest H, its upper end), else NaN."""
        lo, hi = self.H_star_ci95_cm
        if self.levels_off or not (math.isfinite(lo) and math.isfinite(hi)):
            return math.nan
        return float(hi) if lo <= self.H_range_cm[0] else math.nan

    def summary(self) -> dict:
        """JSON-ready dict (NaN -> None, tuples -> lists).

        Without a levelling off (``levels_off`` False) the two-segment values (H*, c0,
        g_eff and their errors) measure nothing: they are None here and kept under
        ``hinge_not_preferred`` for diagnosis; ``H_star_upper_cm`` says below which height
        a levelling off may still hide. (Stated as measured, H* read 8.05 +- 0.13 cm with
        a 95 % interval excluding the truth of 3 cm, on a run that never levels off.)
        """
        out = {}
        for name in self.__dataclass_fields__:
            out[name] = json_clean(getattr(self, name))
        if self.success and not self.levels_off:
            out["hinge_not_preferred"] = {k: out[k] for k in _HINGE_ONLY}
            for k in _HINGE_ONLY:
                out[k] = None
        out["H_star_upper_cm"] = json_clean(self.H_star_upper_cm)
        out["units"] = {"slope": "cm/s^2", "intercept": "cm^2/s^2", "H_star": "cm"}
        out["law"] = "v^2/2 = c0 + g_eff * max(H - H_star, 0)"
        return out


#: the two-segment values that mean something only when v^2/2 levels off
_HINGE_ONLY = ("g_eff_cm_s2", "g_eff_err_cm_s2", "c0_cm2_s2", "c0_err_cm2_s2", "H_star_cm",
               "H_star_err_cm", "H_star_ci68_cm", "H_star_ci95_cm", "n_below_H_star")


def _wls(X: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Weighted least squares; returns (beta, cov_unscaled, chi2)."""
    sw = np.sqrt(w)
    A = X * sw[:, None]
    b = y * sw
    beta, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = b - A @ beta
    cov = np.linalg.pinv(A.T @ A)
    return beta, cov, float(r @ r)


#: candidate H_star values whose profile chi-square is computed at once (bounds the
#: (candidates, frames) work arrays to about 260,000 values, 2 MB each)
_HINGE_BLOCK_VALUES = 1 << 18

#: above this many frames the hinge's H_star grid takes quantiles of H, not every H
_HINGE_GRID_MAX = 2000


def _hinge_chi2(Hs: np.ndarray, H: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Profile chi-square of the hinge over candidate H_star values (vectorised, in blocks
    of candidates: memory O(frames), each value as one whole evaluation gives it)."""
    Hs = np.asarray(Hs, float)
    block = max(1, _HINGE_BLOCK_VALUES // max(H.size, 1))
    if Hs.size > block:
        return np.concatenate([_hinge_chi2(Hs[i:i + block], H, y, w)
                               for i in range(0, Hs.size, block)])
    Z = np.maximum(H[None, :] - Hs[:, None], 0.0)          # (m, n)
    S0, Sy = w.sum(), (w * y).sum()
    Sz = (Z * w).sum(1)
    Szz = (Z * Z * w).sum(1)
    Szy = (Z * w * y).sum(1)
    det = S0 * Szz - Sz ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(det > 0, (S0 * Szy - Sz * Sy) / det, 0.0)
        c0 = np.where(det > 0, (Sy - g * Sz) / S0, Sy / S0)
    R = y[None, :] - c0[:, None] - g[:, None] * Z
    return (R * R * w[None, :]).sum(1)


def _aic(chi2: float, n: int, k: int, c: float = 1.0) -> float:
    """AIC of a least-squares fit of ``k`` parameters; with ``c`` > 1 the quasi-AIC
    (the log-likelihood over the variance inflation ``c``)."""
    return n * math.log(max(chi2, 1e-300) / n) / c + 2 * k


#: fewest pairs of consecutive frames (within one source) to estimate the correlation from
SERIAL_MIN_PAIRS = 10


def _serial_factor(psi: np.ndarray, labels: np.ndarray, k: int,
                   scale: float = 1.0) -> tuple[float, float]:
    """``(tau, rho_1)``: the variance factor ``(1 + rho) / (1 - rho)`` of AR(1) errors,
    with ``rho`` the lag-1 autocorrelation of the residual scores ``psi`` (in time order;
    pairs within runs of equal ``labels``) plus ``k / n``, what a fit of ``k`` parameters
    takes from it (see :class:`EnergyFit`), clipped to [0, 0.95]. ``(1, NaN)``, not
    estimated, with fewer than :data:`SERIAL_MIN_PAIRS` pairs (a run of 5 frames read
    tau 17 from the k / n term alone; one frame per source, no pair at all, 1.9) or
    residuals at round-off against ``scale`` (exact data read tau 5-39)."""
    n = int(psi.size)
    psi = np.asarray(psi, dtype=float)
    labels = np.asarray(labels)
    same = labels[1:] == labels[:-1]          # consecutive pairs within one run of labels
    pairs = int(same.sum())
    c0 = float(np.dot(psi, psi)) if n else 0.0
    rms = math.sqrt(c0 / n) if n else 0.0
    if n <= k + 2 or pairs < SERIAL_MIN_PAIRS or not rms > 1e-9 * scale:
        return 1.0, math.nan
    r1 = float(np.dot(psi[1:][same], psi[:-1][same])) / c0
    rho = min(max(r1 + k / n, 0.0), 0.95)
    return (1.0 + rho) / (1.0 - rho), rho


def fit_energy_vs_H(H_cm, v_cm_s, v_err_cm_s=None, *, alpha: float = 0.01,
                    min_below: int = 2, n_grid: int = 400,
                    clip: float | None = 5.0, serial: bool = True,
                    groups=None) -> EnergyFit:
    """Fit v^2/2 against H with a straight line and the two-segment (hinge) model.

    Parameters
    ----------
    H_cm, v_cm_s : array_like of shape (n,)
        Drop height (cm) and rolling-layer velocity (cm/s) per frame. Non-finite pairs
        are dropped.
    v_err_cm_s : array_like of shape (n,), optional
        1-sigma errors of v. The error of v^2/2 is ``|v| * v_err``. Missing or non-positive
        errors are replaced by the median of the others (flag ``some_v_err_missing``);
        with none at all the fit is unweighted (flag ``unweighted``).
    alpha : float
        Significance level of the F-test for the levelling off.
    min_below : int
        Fewest points on the plateau (H < H_star) to call it levelling off.
    n_grid : int
        Grid size of the H_star profile, with every H among the candidates (above 2000
        frames, 2000 quantiles of H instead); the best is refined by a bounded 1-D
        minimisation.
    clip : float or None
        Points whose weighted residual from the better model exceeds ``clip`` robust
        standard deviations (1.4826 MAD) are left out and the fit repeated (at most 20 %
        of the points; ``rejected_index`` lists them). None keeps every point.
    serial : bool
        The points are in time order: measure the residuals' correlation from one to the
        next and widen the errors by it (``serial_tau``, see :class:`EnergyFit`). False
        takes the errors as independent.
    groups : array_like of shape (n,), optional
        A label per point (the frame's source): residuals of different labels are not
        paired. Points of one label should be consecutive.

    Returns
    -------
    EnergyFit
        ``success`` False with a reason for fewer than 3 usable points; the hinge needs at
        least 6 (flag ``too_few_points_for_hinge`` otherwise).

    Notes
    -----
    ``H_star`` is searched in [min H, the third-largest H] (at least two points on the
    rising segment); ``H_star`` = min H is the straight line, so the models are nested.
    ``levels_off`` is True when the F-test p-value < ``alpha``, delta AIC > 2 and at least
    ``min_below`` points lie on the plateau. H_star is not a regular parameter under the
    straight-line null (it is undefined there), so the nominal p-value is optimistic; the
    threshold is chosen strict for that reason.
    """
    H = np.asarray(H_cm, dtype=float).ravel()
    v = np.asarray(v_cm_s, dtype=float).ravel()
    if H.shape != v.shape:
        raise ValueError(f"H_cm and v_cm_s must have the same length, got {H.size} and "
                         f"{v.size}")
    if v_err_cm_s is None:
        ve = np.full(H.shape, np.nan)
    else:
        ve = np.asarray(v_err_cm_s, dtype=float).ravel()
        if ve.shape != H.shape:
            raise ValueError(f"v_err_cm_s must have the length of H_cm ({H.size}), got "
                             f"{ve.size}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    labels = (np.zeros(H.size, dtype=np.int64) if groups is None
              else pd.factorize(np.asarray(groups, dtype=object).ravel())[0])
    if labels.shape != H.shape:
        raise ValueError(f"groups must have the length of H_cm ({H.size}), got "
                         f"{labels.size}")
    keep = np.isfinite(H) & np.isfinite(v)
    H, v, ve, labels = H[keep], v[keep], ve[keep], labels[keep]
    n = int(H.size)
    flags = []
    if n < 3 or np.ptp(H) <= 0:
        return EnergyFit(success=False, n_points=n,
                         message=f"need at least 3 frames with distinct finite H and v, "
                                 f"got {n}", flags=("too_few_points",))
    y = 0.5 * v * v
    sig = np.abs(v) * ve
    bad = ~(np.isfinite(sig) & (sig > 0))
    weighted = not bad.all()
    if not weighted:
        sig = np.ones(n)
        flags.append("unweighted")
    elif bad.any():
        sig[bad] = np.median(sig[~bad])
        flags.append("some_v_err_missing")
    w = 1.0 / sig ** 2
    idx0 = np.flatnonzero(keep)          # positions in the caller's arrays
    order = np.argsort(H, kind="stable")
    H, y, w, idx0, labels = H[order], y[order], w[order], idx0[order], labels[order]
    use = np.ones(n, bool)
    fit = None
    for _ in range(4):   # fit, reject > clip robust sigmas from the better model, refit
        fit = _fit_sorted(H[use], y[use], w[use], list(flags), weighted, alpha, min_below,
                          n_grid)
        if clip is None or not fit.success:
            break
        pred = fit.predict_hinge(H) if np.isfinite(fit.H_star_cm) else fit.predict_line(H)
        r = (y - pred) * np.sqrt(w)
        mad = 1.4826 * np.median(np.abs(r[use] - np.median(r[use])))
        new = use & ~(np.abs(r) > clip * max(mad, 1e-12))
        if new.sum() == use.sum() or new.sum() < max(0.8 * n, 3):
            break
        use = new
    if serial and fit.success:
        # the noise's correlation, from the residuals (in time order) of the hinge where
        # fitted (it nests the line; a levelling off the line leaves out would read as
        # correlation), counted as 3 parameters only when its H* is above the lowest H
        # (else it is the line); a factor above 1 refits with the errors widened by it
        t_order = np.flatnonzero(use)[np.argsort(idx0[use], kind="stable")]
        hinge = math.isfinite(fit.H_star_cm)
        pred = fit.predict_hinge(H) if hinge else fit.predict_line(H)
        psi = ((y - pred) * np.sqrt(w))[t_order]
        k = 3 if hinge and fit.n_below_H_star > 0 else 2
        # (round-off: residuals against the stated errors, or the data's size unweighted)
        ref = 1.0 if weighted else float(np.sqrt(np.mean(y[use] ** 2)))
        tau, rho1 = _serial_factor(psi, labels[t_order], k, ref)
        if tau > 1.0:
            fit = _fit_sorted(H[use], y[use], w[use], list(flags), weighted, alpha,
                              min_below, n_grid, tau=tau)
        fit = replace(fit, serial_tau=tau, serial_rho1=rho1)
    if not use.all():
        fit = replace(fit, rejected_index=tuple(int(k) for k in np.sort(idx0[~use])),
                      flags=fit.flags + ("outliers_rejected",),
                      message=fit.message + f"; {int((~use).sum())} outlier(s) left out")
    return fit


def _error_scale(redchi: float, weighted: bool) -> float:
    """Variance scale of the fit's errors: the reduced chi-square when it exceeds 1 (or when
    there are no per-frame errors), else 1 (see :class:`EnergyFit`)."""
    return redchi if not weighted else max(redchi, 1.0)


def _fit_sorted(H, y, w, flags, weighted, alpha, min_below, n_grid,
                tau: float = 1.0) -> EnergyFit:
    """The line and hinge fits on finite, H-sorted data with weights ``w``; ``tau``: the
    variance factor of the errors' correlation from frame to frame (see
    :class:`EnergyFit`)."""
    n = int(H.size)
    # --- straight line
    X = np.column_stack([np.ones(n), H])
    beta, cov, chi2_l = _wls(X, y, w)
    dof_l = n - 2
    redchi_l = chi2_l / dof_l if dof_l > 0 else math.nan
    scale_l = _error_scale(redchi_l, weighted) * tau if dof_l > 0 else math.nan
    err_l = np.sqrt(np.diag(cov) * scale_l)
    line = dict(line_intercept_cm2_s2=float(beta[0]), line_slope_cm_s2=float(beta[1]),
                line_intercept_err_cm2_s2=float(err_l[0]),
                line_slope_err_cm_s2=float(err_l[1]),
                chi2_line=chi2_l, redchi_line=redchi_l, aic_line=_aic(chi2_l, n, 2, tau))
    common = dict(success=True, n_points=n, weighted=weighted,
                  H_range_cm=(float(H[0]), float(H[-1])))
    if n < 6 or np.unique(H).size < 4:
        flags.append("too_few_points_for_hinge")
        return EnergyFit(message="straight line only: too few points for the two-segment fit",
                         model="line", slope_cm_s2=line["line_slope_cm_s2"],
                         slope_err_cm_s2=line["line_slope_err_cm_s2"],
                         intercept_cm2_s2=line["line_intercept_cm2_s2"],
                         intercept_err_cm2_s2=line["line_intercept_err_cm2_s2"],
                         flags=tuple(flags), **line, **common)

    # --- hinge: profile chi2 over H_star in [H_min, H_(n-3)] (>= 2 points above)
    lo, hi = float(H[0]), float(H[-3])
    inner = H[(H >= lo) & (H <= hi)]
    if inner.size > _HINGE_GRID_MAX:    # a long run: H's quantiles (the optimum refined below)
        inner = np.quantile(inner, np.linspace(0.0, 1.0, _HINGE_GRID_MAX))
    grid = np.unique(np.concatenate([np.linspace(lo, hi, n_grid), inner]))
    prof = _hinge_chi2(grid, H, y, w)
    k = int(np.argmin(prof))
    a_, b_ = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best_hs, best_chi2 = float(grid[k]), float(prof[k])
    if b_ > a_:
        res = optimize.minimize_scalar(lambda s: _hinge_chi2(np.array([s]), H, y, w)[0],
                                       bounds=(a_, b_), method="bounded",
                                       options={"xatol": 1e-6 * max(hi - lo, 1e-12)})
        if res.success and res.fun < best_chi2:
            best_hs, best_chi2 = float(res.x), float(res.fun)
    z = np.maximum(H - best_hs, 0.0)
    (c0, g), _, chi2_h = _wls(np.column_stack([np.ones(n), z]), y, w)
    dof_h = n - 3
    redchi_h = chi2_h / dof_h
    # 3-parameter covariance from the Jacobian at the optimum (includes H_star's spread)
    J = np.column_stack([np.ones(n), z, -g * (H > best_hs)]) * np.sqrt(w)[:, None]
    scale = _error_scale(redchi_h, weighted) * tau
    cov_h = np.linalg.pinv(J.T @ J) * scale
    err_h = np.sqrt(np.clip(np.diag(cov_h), 0, None))
    if np.linalg.cond(J.T @ J) > 1e12:
        flags.append("hinge_covariance_singular")
        err_h = np.array([err_h[0], err_h[1], math.nan])
    # profile-likelihood intervals of H_star (chi2 scaled as the errors are): the
    # contiguous region around the optimum, its ends located by root finding on the profile
    scale = max(scale, 1e-300)

    def _chi2_at(hs_):
        return float(_hinge_chi2(np.array([hs_]), H, y, w)[0])

    def _interval(dchi2):
        thr = best_chi2 + dchi2 * scale
        ends = []
        for side in (-1, 1):
            m = grid < best_hs if side < 0 else grid > best_hs
            pts, chi = (grid[m][::-1], prof[m][::-1]) if side < 0 else (grid[m], prof[m])
            inner, end = best_hs, lo if side < 0 else hi
            for p_, c_ in zip(pts, chi):
                if c_ > thr:
                    end = optimize.brentq(lambda s_: _chi2_at(s_) - thr, *sorted((inner, p_)),
                                          xtol=1e-9 * max(hi - lo, 1.0))
                    break
                inner = p_
            ends.append(float(end))
        return (ends[0], ends[1])

    ci68, ci95 = _interval(_DCHI2_68), _interval(_DCHI2_95)
    if ci95[0] <= lo or ci95[1] >= hi:
        flags.append("H_star_interval_reaches_search_bound")
    # 1-sigma error from the 3-parameter covariance (checked against seed-to-seed scatter in
    # the tests); the profile intervals are the robust statement, asymmetric when needed
    hs_err = float(err_h[2])
    n_below = int(np.sum(H < best_hs))
    # --- evidence
    aic_h = _aic(chi2_h, n, 3, tau)
    d_aic = line["aic_line"] - aic_h
    f_stat = (max(chi2_l - chi2_h, 0.0) / (chi2_h / dof_h) / tau if chi2_h > 0
              else math.inf)
    # the F(1, dof_h) distribution's survival function (scipy.stats.f.sf's own routine)
    f_p = float(special.fdtrc(1, dof_h, f_stat)) if math.isfinite(f_stat) else 0.0
    levels = bool(f_p < alpha and d_aic > 2 and n_below >= min_below)
    if best_hs <= lo:
        flags.append("H_star_at_lower_bound")
    hinge = dict(g_eff_cm_s2=float(g), g_eff_err_cm_s2=float(err_h[1]), c0_cm2_s2=float(c0),
                 c0_err_cm2_s2=float(err_h[0]), H_star_cm=best_hs, H_star_err_cm=hs_err,
                 H_star_ci68_cm=ci68, H_star_ci95_cm=ci95, n_below_H_star=n_below,
                 chi2_hinge=chi2_h, redchi_hinge=redchi_h, aic_hinge=aic_h,
                 delta_aic=d_aic, f_stat=f_stat, f_pvalue=f_p, levels_off=levels)
    if levels:
        # intercept of the rising segment at H = 0: c0 - g H_star
        grad = np.array([1.0, -best_hs, -g])
        icpt_err = float(np.sqrt(max(grad @ cov_h @ grad, 0.0)))
        pref = dict(model="hinge", slope_cm_s2=float(g), slope_err_cm_s2=float(err_h[1]),
                    intercept_cm2_s2=float(c0 - g * best_hs), intercept_err_cm2_s2=icpt_err)
        msg = (f"v^2/2 levels off below H* = {best_hs:.3g} cm (delta AIC {d_aic:.1f}, "
               f"F-test p = {f_p:.2g})")
    else:
        pref = dict(model="line", slope_cm_s2=line["line_slope_cm_s2"],
                    slope_err_cm_s2=line["line_slope_err_cm_s2"],
                    intercept_cm2_s2=line["line_intercept_cm2_s2"],
                    intercept_err_cm2_s2=line["line_intercept_err_cm2_s2"])
        if f_p < alpha and d_aic > 2:   # the evidence is there, the frames below are not
            flags.append("few_points_below_H_star")
            msg = (f"levelling off not established: {n_below} frame(s) below the best H* = "
                   f"{best_hs:.3g} cm (need {min_below}), though delta AIC {d_aic:.1f} and "
                   f"F-test p = {f_p:.2g} favour it; straight line kept (its slope is "
                   f"biased if the data do level off: extend the run to lower H)")
        elif d_aic > 2:     # AIC favours it, the (strict) F-test does not
            flags.append("levelling_off_weak")
            msg = (f"levelling off not significant: F-test p = {f_p:.2g} (needs < {alpha:g}), "
                   f"though delta AIC {d_aic:.1f} favours it; straight line kept (its slope "
                   f"is biased low if the data do level off: extend the run to lower H)")
        else:
            msg = (f"no significant levelling off: straight line preferred (delta AIC "
                   f"{d_aic:.1f}, F-test p = {f_p:.2g})")
    return EnergyFit(message=msg, flags=tuple(flags), **pref, **line, **hinge, **common)
