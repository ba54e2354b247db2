"""Plotting functions for the growth report (matplotlib, object API, no pyplot).

Every function takes ``ax=None`` and returns the axes it drew on; with ``ax=None`` a new
:class:`matplotlib.figure.Figure` (Agg canvas, no global pyplot state) is made, reachable
as ``ax.figure``. Nothing here computes results: the inputs are the frames table, the
profiles table (``tables.PROFILE_COLUMNS``), the v-against-H table and an ``EnergyFit``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ..tables import STATUS_OK

__all__ = [
    "new_axes",
    "thin",
    "plot_contours",
    "plot_energy_vs_H",
    "plot_profiles",
    "plot_vs_time",
]


#: the figures' margins in inches (left, bottom, right, top): room for the tick labels,
#: the axis labels and a title; fixed, so that saving a figure runs no layout pass
MARGINS_IN = (0.8, 0.5, 0.1, 0.3)


def new_axes(figsize=(7.0, 4.5), nrows: int = 1, ncols: int = 1, *, margins=MARGINS_IN,
             hgap: float = 0.6, wgap: float = 0.7, **kw):
    """A new Agg-backed Figure and its axes (``Figure.subplots`` arguments), laid out on
    fixed margins: ``margins`` (left, bottom, right, top) and the gaps between rows
    (``hgap``) and columns (``wgap``), in inches."""
    w, h = figsize
    left, bottom, right, top = margins
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    ax_h = (h - bottom - top - (nrows - 1) * hgap) / nrows
    ax_w = (w - left - right - (ncols - 1) * wgap) / ncols
    fig.subplots_adjust(left=left / w, bottom=bottom / h, right=1 - right / w, top=1 - top / h,
                        hspace=hgap / ax_h, wspace=wgap / ax_w)
    return fig.subplots(nrows, ncols, **kw)


#: series longer than this are thinned for drawing (:func:`thin`)
THIN_ABOVE = 5000


def thin(ax, x, y, err=None, *, cell_px: float = 2.0, above: int | None = None) -> np.ndarray:
    """Positions of the points of a long series worth drawing on ``ax``, in order.

    All of them up to ``above`` points (default :data:`THIN_ABOVE`); beyond, one point
    per cell of ``cell_px`` x ``cell_px`` pixels of the axes (the one with the largest
    ``err``, whose error bar covers the others'), and the points at the ends of x and of
    y -/+ err (the axes' limits stay those of every point). Markers (3 pt: 4-5 pixels)
    and lines through them cover the same pixels as those of every point; non-finite
    points are kept (a line's gaps).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = x.size
    if n <= (THIN_ABOVE if above is None else above):
        return np.arange(n)
    e = np.zeros(n) if err is None else np.where(np.isfinite(err), np.abs(err), 0.0)
    fin = np.isfinite(x) & np.isfinite(y)
    if not fin.any():
        return np.arange(n)
    box = ax.get_window_extent()
    nx, ny = max(int(box.width / cell_px), 1), max(int(box.height / cell_px), 1)
    xf, yf = x[fin], y[fin]
    x0, x1 = float(xf.min()), float(xf.max())
    y0, y1 = float(np.min(yf - e[fin])), float(np.max(yf + e[fin]))
    ix = np.clip(((xf - x0) / ((x1 - x0) or 1.0) * nx).astype(np.int64), 0, nx - 1)
    iy = np.clip(((yf - y0) / ((y1 - y0) or 1.0) * ny).astype(np.int64), 0, ny - 1)
    cell = ix * ny + iy
    order = np.lexsort((-e[fin], cell))            # per cell, the largest error first
    first = np.ones(order.size, bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    lo, hi = yf - e[fin], yf + e[fin]
    ends = [np.argmin(xf), np.argmax(xf), np.argmin(lo), np.argmax(hi)]   # (the same limits)
    keep = np.flatnonzero(fin)[np.concatenate((order[first], ends))]
    return np.unique(np.concatenate((keep, np.flatnonzero(~fin))))


def _no_data(ax, text="no data"):
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes,
            color="0.4", fontsize=12)
    return ax


def _frame_info(frames_df, keys=None) -> dict:
    """(source, frame) -> (time_s, v_cm_s) from the frames table (only the frames of
    ``keys`` when given)."""
    if frames_df is None or len(frames_df) == 0 or "frame" not in frames_df.columns:
        return {}
    fr = pd.to_numeric(frames_df["frame"], errors="coerce")
    if keys is not None:
        frames_df = frames_df.loc[fr.isin({int(f) for _, f in keys}).to_numpy()]
        fr = fr.loc[frames_df.index]
    src = (frames_df["source"].astype(str) if "source" in frames_df.columns
           else pd.Series([""] * len(frames_df), index=frames_df.index))
    nan = pd.Series(np.nan, index=frames_df.index)
    t = pd.to_numeric(frames_df.get("time_s", nan), errors="coerce")
    v = pd.to_numeric(frames_df.get("v_cm_s", nan), errors="coerce")
    return {(s, int(f)): (float(tt), float(vv))
            for s, f, tt, vv in zip(src, fr, t, v) if np.isfinite(f)}


def _stage_label(key, info) -> str:
    t, v = info.get(key, (np.nan, np.nan))
    label = f"t = {t:.1f} s" if np.isfinite(t) else f"frame {key[1]}"
    if np.isfinite(v):
        label += f", v = {v:.1f} cm/s"
    return label


def _profile_arrays(profiles_df, keys) -> dict:
    """(source, frame) -> (x, h, h_fit) of each of ``keys`` in ``profiles_df``, sorted by
    x (empty arrays for a key without rows)."""
    fr = pd.to_numeric(profiles_df["frame"], errors="coerce").to_numpy(float)
    src = (profiles_df["source"].astype(str).to_numpy() if "source" in profiles_df.columns
           else None)
    x_all = pd.to_numeric(profiles_df["x_cm"], errors="coerce").to_numpy(float)
    h_all = pd.to_numeric(profiles_df["h_cm"], errors="coerce").to_numpy(float)
    hf_all = (pd.to_numeric(profiles_df["h_fit_cm"], errors="coerce").to_numpy(float)
              if "h_fit_cm" in profiles_df.columns else np.full(len(profiles_df), np.nan))
    out = {}
    for key in keys:
        m = fr == key[1]
        if src is not None:
            m &= src == key[0]
        x = x_all[m]
        order = np.argsort(x, kind="stable")
        out[key] = (x[order], h_all[m][order], hf_all[m][order])
    return out


def _keys(stages, profiles_df):
    """Normalise stages to (source, frame) tuples (bare frame numbers: first source)."""
    src0 = (str(profiles_df["source"].astype(str).iloc[0])
            if "source" in profiles_df.columns and len(profiles_df) else "")
    out = []
    for s in stages:
        if isinstance(s, tuple):
            out.append((str(s[0]), int(s[1])))
        else:
            out.append((src0, int(s)))
    return out


def plot_profiles(profiles_df: pd.DataFrame, stages, frames_df=None, *, ax=None,
                  cmap: str = "viridis", max_points: int = 150):
    """Surface profiles at growth stages with their fitted curves (the paper's Fig. 3a).

    Parameters
    ----------
    profiles_df : DataFrame
        Long table with ``source, frame, x_cm, h_cm, h_fit_cm``.
    stages : sequence of (source, frame) tuples or frame numbers
        The frames to draw, in order (colour follows the order: early = dark).
    frames_df : DataFrame, optional
        Frames table, for the time labels (``t = ... s``); else ``frame N``.
    max_points : int
        Measured points drawn per profile (decimated evenly).
    """
    if ax is None:
        ax = new_axes((8.0, 3.7))
    keys = _keys(stages, profiles_df) if profiles_df is not None else []
    if not keys:
        why = ("profiles.csv missing" if profiles_df is None else
               "no frames chosen" if not len(stages) else
               "none of the chosen frames in profiles.csv, or no ok frames")
        return _no_data(ax, f"no profiles ({why})")
    info = _frame_info(frames_df, keys)
    arrays = _profile_arrays(profiles_df, keys)
    colours = colormaps[cmap](np.linspace(0.0, 0.85, max(len(keys), 2)))
    for key, col in zip(keys, colours):
        x, h, hf = arrays[key]
        meas = np.isfinite(x) & np.isfinite(h)
        step = max(1, int(np.ceil(meas.sum() / max_points)))
        xm, hm = x[meas][::step], h[meas][::step]
        ax.plot(xm, hm, "o", ms=3.0, mfc="none", mew=0.8, color=col)
        fit = np.isfinite(x) & np.isfinite(hf)
        ax.plot(x[fit], hf[fit], "-", lw=1.6, color=col, label=_stage_label(key, info))
    ax.set_xlabel("x from left wall (cm)")
    ax.set_ylabel("h above floor (cm)")
    ax.set_title("(a) Surface profiles at growth stages: measured (circles), fitted (lines)")
    ax.set_ylim(bottom=0)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right", framealpha=0.9)
    return ax


def _pm(value: float, err: float) -> str:
    """``value ± err`` with two significant digits of the error, the value to match."""
    if not (np.isfinite(err) and err > 0 and np.isfinite(value)):
        return f"{value:.4g} ± {err:.2g}"
    d = max(0, 1 - int(np.floor(np.log10(err))))
    return f"{value:.{d}f} ± {err:.{d}f}"


def plot_energy_vs_H(table: pd.DataFrame, fit=None, *, ax=None):
    """v^2/2 against the drop height H with error bars and the fits (the paper's Fig. 3b).

    Parameters
    ----------
    table : DataFrame
        ``tables.V_VS_H_COLUMNS`` (from :func:`pilevision.growth.analysis.v_vs_H_table`).
    fit : EnergyFit, optional
        Drawn when successful: the straight line (dashed), the two-segment fit (solid)
        and H* with its 68 % interval (shaded); points the fit left out
        (``fit.rejected_index``, positions in ``table``) as red squares.
    """
    if ax is None:
        ax = new_axes((7.0, 4.6))
    H = pd.to_numeric(table["H_cm"], errors="coerce").to_numpy(float)
    v = pd.to_numeric(table["v_cm_s"], errors="coerce").to_numpy(float)
    ve = pd.to_numeric(table["v_err_cm_s"], errors="coerce").to_numpy(float)
    y = 0.5 * v * v
    if not np.isfinite(y).any():
        _no_data(ax, "no ok frames with H and v")
    else:
        err = np.where(np.isfinite(ve), np.abs(v) * ve, 0.0)
        out = np.zeros(H.size, bool)
        if fit is not None:
            rej = [i for i in getattr(fit, "rejected_index", ()) if 0 <= i < H.size]
            out[rej] = True
        k = np.flatnonzero(~out)
        k = k[thin(ax, H[k], y[k], err[k])]
        ax.errorbar(H[k], y[k], yerr=err[k], fmt="o", ms=4, color="k", ecolor="0.5",
                    elinewidth=0.8, capsize=2, label="frames (error bar: v·δv)", zorder=3)
        if out.any():
            ax.plot(H[out], y[out], "s", ms=7, mfc="none", mec="tab:red", mew=1.2,
                    label=f"left out as outliers ({int(out.sum())})", zorder=4)
    if fit is not None and fit.success and np.isfinite(H).any():
        Hs = np.linspace(np.nanmin(H), np.nanmax(H), 300)
        lsl, lse = fit.line_slope_cm_s2, fit.line_slope_err_cm_s2
        ax.plot(Hs, fit.predict_line(Hs), "--", color="tab:blue", lw=1.4,
                label=f"line: slope {_pm(lsl, lse)} cm/s²")
        if np.isfinite(fit.H_star_cm) and fit.levels_off:
            ax.plot(Hs, fit.predict_hinge(Hs), "-", color="tab:red", lw=1.8,
                    label=(f"two-segment: slope {_pm(fit.g_eff_cm_s2, fit.g_eff_err_cm_s2)} "
                           f"cm/s², H* = {_pm(fit.H_star_cm, fit.H_star_err_cm)} cm"))
            lo, hi = fit.H_star_ci68_cm
            ax.axvspan(lo, hi, color="tab:red", alpha=0.12, lw=0)
            ax.axvline(fit.H_star_cm, color="tab:red", lw=0.8, ls=":")
        elif np.isfinite(fit.H_star_upper_cm):
            # no levelling off: only where one could still hide (no H* to state)
            ax.axvspan(float(np.nanmin(H)), fit.H_star_upper_cm, color="0.5", alpha=0.12,
                       lw=0, label=f"a levelling off may hide below "
                                   f"H = {fit.H_star_upper_cm:.3g} cm (95 %)")
        verdict = ("levels off below H* (two-segment preferred)" if fit.levels_off
                   else "no significant levelling off (line preferred)")
        ax.text(0.02, 0.97, f"{verdict}\nΔAIC = {fit.delta_aic:.1f}, F-test p = "
                f"{fit.f_pvalue:.2g}, n = {fit.n_points}", transform=ax.transAxes,
                va="top", fontsize=8, bbox=dict(fc="white", ec="0.7", alpha=0.9))
    ax.set_xlabel("H: funnel outlet above pile top (cm)")
    from ..growth.analysis import gammas_used

    gammas = gammas_used(table)
    gnote = (" at gamma = " + ", ".join(f"{x:g}" for x in gammas) + " /s") if gammas else ""
    ax.set_ylabel("v²/2 (cm²/s²)" + (f", v = a·gamma{gnote}" if gnote else ""))
    ax.set_title("(b) Rolling-layer kinetic energy against drop height")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower right", framealpha=0.9)
    return ax


def plot_vs_time(frames_df: pd.DataFrame, column: str, *, err_column: str | None = None,
                 ylabel: str | None = None, ax=None, show_failed: bool = True,
                 legend: bool = True):
    """One frames-table column against ``time_s``, one series per source.

    Ok frames are points (with error bars from ``err_column``); failed frames are marked
    as red ticks along the bottom of the axes when ``show_failed``; ``legend`` False
    leaves the legend out (e.g. on the lower panels of a stack).
    """
    if ax is None:
        ax = new_axes((7.0, 3.0))
    if column not in frames_df.columns or len(frames_df) == 0:
        return _no_data(ax, f"no {column}")
    t = pd.to_numeric(frames_df["time_s"], errors="coerce").to_numpy(float)
    if not np.isfinite(t).any() and "frame" in frames_df.columns:
        t = pd.to_numeric(frames_df["frame"], errors="coerce").to_numpy(float)
        ax.set_xlabel("frame index (no time stamps)")
    else:
        ax.set_xlabel("t (s)")
    y = pd.to_numeric(frames_df[column], errors="coerce").to_numpy(float)
    e = (pd.to_numeric(frames_df[err_column], errors="coerce").to_numpy(float)
         if err_column and err_column in frames_df.columns else None)
    ok = (frames_df["status"].astype(str) == STATUS_OK).to_numpy()
    src = (frames_df["source"].astype(str).to_numpy() if "source" in frames_df.columns
           else np.array([""] * len(frames_df)))
    names = sorted(set(src))
    for name in names:
        m = ok & (src == name) & np.isfinite(y) & np.isfinite(t)
        order = np.argsort(t[m], kind="stable")
        lbl = name if len(names) > 1 else None
        tt, yy = t[m][order], y[m][order]
        ee = None if e is None else np.where(np.isfinite(e[m]), e[m], 0.0)[order]
        k = thin(ax, tt, yy, ee)
        if ee is not None:
            ax.errorbar(tt[k], yy[k], yerr=ee[k], fmt="o-", ms=3, lw=0.8,
                        elinewidth=0.7, capsize=1.5, label=lbl)
        else:
            ax.plot(tt[k], yy[k], "o-", ms=3, lw=0.8, label=lbl)
    if show_failed:
        bad = ~ok & np.isfinite(t)
        if bad.any():
            ax.plot(t[bad], np.zeros(bad.sum()), "|", color="tab:red", ms=10, mew=1.5,
                    transform=ax.get_xaxis_transform(), clip_on=False,
                    label=f"failed frames ({int(bad.sum())})")
    if not (ok & np.isfinite(y)).any():
        _no_data(ax, f"no ok frames with {column}")
    ax.set_ylabel(ylabel or column)
    ax.grid(alpha=0.3)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    return ax


def plot_contours(profiles_df: pd.DataFrame, frames, frames_df=None, *, ax=None,
                  cmap: str = "viridis"):
    """Measured surface contours of several frames overlaid, coloured by time.

    Parameters
    ----------
    profiles_df : DataFrame
        Long table with ``source, frame, x_cm, h_cm`` (``h_fit_cm`` unused).
    frames : sequence of (source, frame) tuples or frame numbers
    frames_df : DataFrame, optional
        For the times of the colour scale; else the frame index.
    """
    if ax is None:
        ax = new_axes((8.0, 3.7), margins=(0.8, 0.5, 1.0, 0.3))   # (right: the colour bar)
    keys = _keys(frames, profiles_df) if profiles_df is not None else []
    if not keys:
        return _no_data(ax, "no profiles (profiles.csv missing or no ok frames)")
    info = _frame_info(frames_df, keys)
    arrays = _profile_arrays(profiles_df, keys)
    tv = np.array([info.get(k, (np.nan, np.nan))[0] for k in keys])
    use_t = np.isfinite(tv).all()
    c = tv if use_t else np.array([k[1] for k in keys], dtype=float)
    norm = Normalize(vmin=np.min(c), vmax=max(np.max(c), np.min(c) + 1e-9))
    cm = colormaps[cmap]
    for key, cc in zip(keys, c):
        x, h, _ = arrays[key]
        m = np.isfinite(x) & np.isfinite(h)
        x, h = _break_gaps(x[m], h[m])
        ax.plot(x, h, "-", lw=1.2, color=cm(norm(cc)))
    cax = ax.inset_axes([1.02, 0.0, 0.025, 1.0])    # exactly the axes' height
    sm = ax.figure.colorbar(_mappable(norm, cm), cax=cax)
    sm.set_label("t (s)" if use_t else "frame")
    ax.set_xlabel("x from left wall (cm)")
    ax.set_ylabel("h above floor (cm)")
    ax.set_title(f"Measured surface contours of {len(keys)} frames", pad=8)
    ax.set_ylim(bottom=0)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    return ax


def _break_gaps(x, h, factor: float = 3.0):
    """Insert NaN where the spacing of x jumps (> ``factor`` x median): unmeasured
    stretches (hidden by the grain stream, say) show as gaps, not as straight lines."""
    if x.size < 3:
        return x, h
    dx = np.diff(x)
    gaps = np.flatnonzero(dx > factor * np.median(dx))
    return np.insert(x, gaps + 1, np.nan), np.insert(h, gaps + 1, np.nan)


def _mappable(norm, cm):
    from matplotlib.cm import ScalarMappable

    sm = ScalarMappable(norm=norm, cmap=cm)
    sm.set_array([])
    return sm
