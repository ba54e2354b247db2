"""The report's part on avalanches, the pour rate and the rolling layer.

:func:`analyse` fills the rate columns of ``frames.csv`` (``tables.RATE_COLUMNS``, from
:mod:`pilevision.growth.rates`), finds the avalanches (:mod:`pilevision.growth.avalanches`),
writes ``avalanches.csv`` (always; header only when there are none) and returns the
summary's sections; :func:`figures` draws the angle against time with the events shaded,
the profile before and after a typical event, the distributions of drop and waiting time,
and Q against time; :func:`html_section` is their part of ``report.html``.
"""

from __future__ import annotations

import base64
import functools
import html
import io
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .._atomic import atomic_write_bytes
from ..growth import avalanches as aval
from ..growth import rates
from ..growth.analysis import _serial_factor, ok_mask
from ..tables import AVALANCHE_COLUMNS, RATE_COLUMNS

__all__ = ["AvalancheReport", "FIGURES", "analyse", "figures", "html_section",
           "load_profiles"]

log = logging.getLogger("pilevision.report.avalanches")

#: figure key -> file name under ``figures/``
FIGURES = {
    "angle": "avalanches_angle_vs_time.png",
    "event": "avalanche_profiles.png",
    "distributions": "avalanche_distributions.png",
    "pour_rate": "pour_rate_vs_time.png",
}


@dataclass
class AvalancheReport:
    """What :func:`analyse` found: the filled frames, the events, the rows outside every
    avalanche (``between``), the profiles and the summary sections."""

    frames: pd.DataFrame
    events: pd.DataFrame
    between: np.ndarray
    profiles: pd.DataFrame | None
    summary: dict
    pour: dict


def load_profiles(path) -> pd.DataFrame | None:
    """``profiles.csv`` (source, frame, x_cm, h_cm) or None when missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        prof = pd.read_csv(path, usecols=lambda c: c in ("source", "frame", "x_cm", "h_cm"))
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError,
            ValueError) as exc:
        log.warning("%s: unreadable, areas and avalanche profiles left out (%s)", path, exc)
        return None
    if not {"frame", "x_cm", "h_cm"} <= set(prof.columns):
        return None
    if "source" not in prof.columns:
        prof["source"] = ""
    prof["source"] = prof["source"].fillna("").astype(str)
    return prof


#: frames whose profiles are read from the store at a time, for their areas
AREA_BLOCK_FRAMES = 512


def _release_arrow_memory() -> None:
    """Hand the memory pyarrow's pool and the C library's allocator keep from freed
    blocks back to the system (they hold it otherwise: some 30 MB over a long run's
    blocks, as much after reading ``frames.csv``); glibc's ``malloc_trim`` where the C
    library has it."""
    import sys

    pa = sys.modules.get("pyarrow")
    if pa is not None:
        pa.default_memory_pool().release_unused()
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim`` (ctypes), or None (another C library, another system)."""
    import ctypes
    import ctypes.util

    try:
        fn = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError, TypeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


def _with_areas(out_dir: Path, frames: pd.DataFrame, cell_w) -> pd.DataFrame:
    """``frames`` with ``area_cm2`` and ``area_err_cm2`` from the run's profiles: from
    the Parquet store a block of frames at a time (memory: one block), from a
    profiles.csv at once; the columns as they are when the run has neither."""
    from ..batch.profile_store import read_profiles, store_path

    out = frames.copy(deep=False)        # (the columns set below replace, not write into)
    if store_path(out_dir).is_dir():
        n = len(out)
        area, err = np.full(n, np.nan), np.full(n, np.nan)
        ok = np.flatnonzero(ok_mask(out))
        src = out["source"].astype(str).to_numpy()
        fr = pd.to_numeric(out["frame"], errors="coerce").to_numpy()
        for i in range(0, ok.size, AREA_BLOCK_FRAMES):
            rows = ok[i:i + AREA_BLOCK_FRAMES]
            prof = read_profiles(out_dir, frames=[(src[r], int(fr[r])) for r in rows],
                                 columns=["x_cm", "h_cm"])
            a, e = rates.profile_areas(out.iloc[rows], prof, cell_w)
            area[rows], err[rows] = a, e
            del prof
            _release_arrow_memory()
    else:
        prof = load_profiles(out_dir / "profiles.csv")
        if prof is None:
            return out
        area, err = rates.profile_areas(out, prof, cell_w)
    out["area_cm2"] = area
    out["area_err_cm2"] = np.fmax(err, rates._series_noise(out, area))
    return out


def _rewrite(path: Path, old: pd.DataFrame, new: pd.DataFrame, cols,
             pending: dict | None = None) -> bool:
    """Write ``cols`` of ``new`` into ``path`` (other cells byte for byte) if they
    changed, with the columns ``pending`` (name -> values) in the same pass; True when
    ``cols`` were written."""
    changed = False
    for c in cols:
        a = old[c] if c in old.columns else pd.Series(np.nan, index=old.index)
        if c == "R_m_reason":
            txt = [a.astype(object).where(a.notna(), "").astype(str),
                   new[c].astype(object).where(new[c].notna(), "").astype(str)]
            changed |= not txt[0].reset_index(drop=True).equals(txt[1].reset_index(drop=True))
            continue
        x = pd.to_numeric(a, errors="coerce").to_numpy(float)
        y = new[c].to_numpy(float)
        changed |= not (np.array_equal(np.isnan(x), np.isnan(y)) and np.allclose(
            np.nan_to_num(x), np.nan_to_num(y), rtol=1e-9, atol=1e-12))
    values = dict(pending or {})
    if changed:
        values.update({c: (new[c].astype(object).where(new[c].notna(), "").astype(str)
                           .to_numpy(object) if c == "R_m_reason"
                           else new[c].to_numpy(float)) for c in cols})
    if values:
        from .build import _rewrite_columns

        _rewrite_columns(path, values)
    return changed


def _pour_options(out_dir: Path, gap_cm, bulk) -> dict:
    """The gap and bulk density: given, else those the last report of the folder used."""
    if gap_cm is None and bulk is None:
        try:
            old = json.loads((out_dir / "summary.json").read_text(encoding="utf-8"))
            p = old.get("pour_rate") or {}
            gap_cm, bulk = p.get("gap_cm"), p.get("bulk_density_g_cm3")
        except (OSError, ValueError, AttributeError):
            pass
    return {"gap_cm": gap_cm, "bulk_density_g_cm3": bulk}


def _pour_summary(frames: pd.DataFrame, opts: dict) -> dict:
    """Q over the whole run: a straight line of the area against time per source."""
    out = dict(opts)
    per = {}
    ok = ok_mask(frames)
    cols = frames.loc[ok, ["source", "time_s", "area_cm2"]]   # (not every column)
    for src, sub in cols.groupby(cols["source"].astype(str)):
        t = pd.to_numeric(sub["time_s"], errors="coerce").to_numpy(float)
        a = pd.to_numeric(sub["area_cm2"], errors="coerce").to_numpy(float)
        m = np.isfinite(t) & np.isfinite(a)
        if m.sum() < 3 or np.ptp(t[m]) <= 0:
            continue
        o = np.argsort(t[m], kind="stable")
        tt, aa = t[m][o], a[m][o]
        (b, c), cov = np.polyfit(tt, aa, 1, cov=True)
        # errors correlated from frame to frame (the segmentation's, which change slowly)
        # widen it by the AR(1) variance factor of the residuals
        tau, _ = _serial_factor(aa - (b * tt + c), np.zeros(tt.size, dtype=np.int64), 2,
                                float(np.sqrt(np.mean(aa ** 2))))
        per[src] = {"Q_cm2_s": float(b), "Q_err_cm2_s": float(math.sqrt(cov[0, 0] * tau)),
                    "n_frames": int(m.sum()), "serial_tau": float(tau)}
        if opts.get("gap_cm") and opts.get("bulk_density_g_cm3"):
            k = opts["gap_cm"] * opts["bulk_density_g_cm3"]
            per[src].update(mass_rate_g_s=float(b) * k,
                            mass_rate_err_g_s=per[src]["Q_err_cm2_s"] * k)
    out["per_source"] = per
    out["note"] = ("Q: straight line of the area against time over the run's ok frames, its "
                   "error statistical (the residuals' scatter, widened by serial_tau for "
                   "their correlation in time): a height bias of the segmentation that grows "
                   "with the surface's length is not in it (0.01-0.05 % of Q on renders); "
                   "Q_cm2_s per frame: over the front velocity's window")
    r = pd.to_numeric(frames["R_m_cm"], errors="coerce")
    out["median_R_m_cm"] = float(r.median()) if r.notna().any() else None
    return out


def analyse(out_dir, frames: pd.DataFrame, run: dict, *, window: int = 5,
            min_frames: int = 3, h_ref_cm=None, direction="auto", gap_cm=None,
            bulk_density_g_cm3=None, pending: dict | None = None) -> AvalancheReport:
    """Fill the rate columns (rewriting ``frames.csv`` when they change, with the
    columns ``pending``, name -> values, in the same pass), find the avalanches and write
    ``avalanches.csv``."""
    out_dir = Path(out_dir)
    cell = (run.get("options") or {}).get("cell_size_cm") if isinstance(run, dict) else None
    cell_w = float(cell[0]) if isinstance(cell, (list, tuple)) and cell else None
    opts = _pour_options(out_dir, gap_cm, bulk_density_g_cm3)
    with_area = _with_areas(out_dir, frames, cell_w)
    new = rates.add_rate_columns(with_area, None, cell_w_cm=cell_w, window=window,
                                 min_frames=min_frames, h_ref_cm=h_ref_cm,
                                 direction=direction, gap_cm=opts["gap_cm"],
                                 bulk_density_g_cm3=opts["bulk_density_g_cm3"])
    if _rewrite(out_dir / "frames.csv", frames, new, RATE_COLUMNS, pending):
        log.info("%s: area, Q and R_m filled", out_dir / "frames.csv")
    from ..batch.profile_store import read_profiles
    res = aval.find_avalanches(new, load_profiles=lambda keys: read_profiles(
        out_dir, frames=keys, columns=["x_cm", "h_cm"]))
    profiles = res.profiles
    for note in res.notes:
        log.warning("%s", note)
    events = res.table
    atomic_write_bytes(out_dir / "avalanches.csv",
                       events.loc[:, list(AVALANCHE_COLUMNS)].to_csv(
                           index=False, lineterminator="\n").encode("utf-8"))
    summary = aval.regime_summary(res, new)
    between = aval.between_events_mask(new, events)
    summary["v_vs_H_frames"] = ("all ok frames" if len(events) == 0 else
                                f"the {int(between.sum())} frames between avalanches")
    pour = _pour_summary(new, opts)
    _release_arrow_memory()
    return AvalancheReport(new, events, between, profiles, summary, pour)


# --------------------------------------------------------------------------- figures

def _png(fig) -> bytes:
    buf = io.BytesIO()
    # zlib level 1: the same pixels, a fifth of the encoding time, files ~20 % larger
    fig.savefig(buf, format="png", dpi=100, pil_kwargs={"compress_level": 1})
    return buf.getvalue()


def _fig(w=8.0, h=4.0, n=1):
    from .plots import new_axes

    axes = new_axes((w, h), 1, n, margins=(0.6 if n > 1 else 0.8, 0.5, 0.1, 0.3))
    return (axes[0] if n > 1 else axes).figure, axes


def _main_source(frames, events) -> str:
    if len(events):
        return str(events["source"].value_counts().index[0])
    return str(frames["source"].astype(str).value_counts().index[0]) if len(frames) else ""


def _angle_figure(frames, events, summary):
    from .plots import thin

    fig, ax = _fig(8.0, 3.6)
    src = _main_source(frames, events)
    sub = frames.loc[ok_mask(frames) & (frames["source"].astype(str) == src).to_numpy(),
                     ["time_s", "angle_deg", "angle_err_deg"]]
    t = pd.to_numeric(sub["time_s"], errors="coerce").to_numpy(float)
    y = pd.to_numeric(sub["angle_deg"], errors="coerce").to_numpy(float)
    e = pd.to_numeric(sub["angle_err_deg"], errors="coerce").to_numpy(float)
    k = thin(ax, t, y, e)
    ax.errorbar(t[k], y[k], yerr=e[k], fmt=".-", ms=3, lw=0.6, color="k", label="angle (fit)")
    ev = events.loc[events["source"].astype(str) == src]
    for i, e in enumerate(ev.itertuples(index=False)):
        ax.axvspan(e.start_time_s, e.end_time_s, color="tab:red", alpha=0.25,
                   label="avalanche" if i == 0 else None)
    for key, col in (("theta_max", "tab:red"), ("theta_r", "tab:blue")):
        m = (summary.get(key) or {}).get("mean_deg")
        if m is not None:
            ax.axhline(m, color=col, ls="--", lw=1,
                       label=f"{'θ_max' if key == 'theta_max' else 'θ_r'} = {m:.2f}°")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (deg)")
    ax.set_title(f"Angle against time: {summary.get('regime')}, {len(ev)} avalanche(s)"
                 + (f" ({src})" if src else ""))
    ax.legend(fontsize=8, loc="best")
    return fig


def _event_figure(events, profiles, frames):
    fig, ax = _fig(8.0, 3.6)
    med = events["area_moved_cm2"].median()
    k = int((events["area_moved_cm2"] - med).abs().fillna(np.inf).to_numpy().argmin())
    e = events.iloc[k]
    get = aval._profile_lookup(profiles, frames)
    pa, pb = get((str(e.source), int(e.start_frame))), get((str(e.source), int(e.end_frame)))
    if pa is None or pb is None:
        ax.text(0.5, 0.5, "no profiles for this event", ha="center", transform=ax.transAxes)
        return fig
    ax.plot(*pa, color="tab:red", lw=1.2, label=f"before (frame {int(e.start_frame)})")
    ax.plot(*pb, color="tab:blue", lw=1.2, label=f"after (frame {int(e.end_frame)})")
    x = np.union1d(pa[0], pb[0])
    x = x[(x >= max(pa[0][0], pb[0][0])) & (x <= min(pa[0][-1], pb[0][-1]))]
    ha, hb = np.interp(x, *pa), np.interp(x, *pb)
    ax.fill_between(x, hb, ha, where=ha > hb, color="tab:red", alpha=0.3,
                    label=f"left the upper flank ({e.area_moved_cm2:.3g} cm²)")
    ax.fill_between(x, ha, hb, where=hb > ha, color="tab:blue", alpha=0.3,
                    label="arrived lower down")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("h (cm)")
    ax.set_title(f"A typical avalanche (event {int(e.event_id)}): drop "
                 f"{e.drop_deg:.2f}°")
    ax.legend(fontsize=8)
    return fig


def _dist_figure(events):
    fig, axes = _fig(9.0, 3.2, 3)
    for ax, col, label in zip(axes, ("drop_deg", "area_moved_cm2", "waiting_time_s"),
                              ("drop (deg)", "area moved (cm²)", "waiting time (s)")):
        v = pd.to_numeric(events[col], errors="coerce").dropna()
        if len(v):
            ax.hist(v, bins=max(3, min(20, int(math.sqrt(len(v))) + 2)), color="0.5",
                    edgecolor="k")
        ax.set_xlabel(label)
        ax.set_ylabel("events")
    axes[0].set_title("Sizes and waiting times", loc="left")
    return fig


def _q_figure(frames):
    from .plots import thin

    fig, ax = _fig(8.0, 3.2)
    ok = ok_mask(frames)
    cols = frames.loc[ok, ["source", "time_s", "Q_cm2_s", "Q_err_cm2_s"]]
    for src, sub in cols.groupby(cols["source"].astype(str)):
        t = pd.to_numeric(sub["time_s"], errors="coerce").to_numpy(float)
        q = pd.to_numeric(sub["Q_cm2_s"], errors="coerce").to_numpy(float)
        e = pd.to_numeric(sub["Q_err_cm2_s"], errors="coerce").to_numpy(float)
        k = thin(ax, t, q, e)
        ax.errorbar(t[k], q[k], yerr=e[k], fmt=".", ms=3, lw=0.6, label=src or None)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("Q = dA/dt (cm²/s)")
    ax.set_title("Pour rate against time")
    return fig


def figures(rep: AvalancheReport) -> dict[str, bytes]:
    """The PNGs of :data:`FIGURES` (event figures only when there are events)."""
    makers = {"angle": lambda: _angle_figure(rep.frames, rep.events, rep.summary),
              "pour_rate": lambda: _q_figure(rep.frames)}
    if len(rep.events):
        makers["event"] = lambda: _event_figure(rep.events, rep.profiles, rep.frames)
        makers["distributions"] = lambda: _dist_figure(rep.events)
    out = {}
    for k, make in makers.items():      # (one figure's memory at a time, given back)
        out[k] = _png(make())
        _release_arrow_memory()
    return out


def write_figures(fig_dir: Path, pngs: dict[str, bytes]) -> list[str]:
    """Write the figures (removing stale ones); their paths relative to the run folder."""
    files = []
    for k, name in FIGURES.items():
        if k in pngs:
            atomic_write_bytes(Path(fig_dir) / name, pngs[k])
            files.append(f"figures/{name}")
        else:
            (Path(fig_dir) / name).unlink(missing_ok=True)
    return files


def html_section(rep: AvalancheReport, pngs: dict[str, bytes]) -> str:
    """The report page's section: regime, angles, rates, figures."""
    s = rep.summary

    def fmt(d, k="mean_deg", e="err_deg"):
        d = d or {}
        if d.get(k) is None:
            return "–"
        err = d.get(e)
        return f"{d[k]:.4g}" + (f" ± {err:.2g}" if err is not None else "") + \
            (f" (spread {d['spread_deg']:.2g})" if d.get("spread_deg") is not None else "")

    rows = [("regime", s.get("regime")), ("evidence", s.get("evidence")),
            ("θ_max (deg)", fmt(s.get("theta_max"))), ("θ_r (deg)", fmt(s.get("theta_r"))),
            ("event rate (1/s)", "–" if s.get("event_rate_per_s") is None
             else f"{s['event_rate_per_s']:.3g}"),
            ("v²/2 against H on", s.get("v_vs_H_frames"))]
    for src, q in (rep.pour.get("per_source") or {}).items():
        rows.append((f"pour rate Q (cm²/s){' ' + src if src else ''}",
                     f"{q['Q_cm2_s']:.4g} ± {q['Q_err_cm2_s']:.2g}"
                     + (f"; mass flow {q['mass_rate_g_s']:.4g} g/s"
                        if "mass_rate_g_s" in q else "")))
    rows += [("notes", "; ".join(s.get("notes") or []) or "none")]
    table = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>"
                    for k, v in rows)
    caps = {"angle": "Angle against time; shaded: avalanches; dashed: θ_max and θ_r.",
            "event": "Profile just before and after a typical avalanche (median area "
                     "moved); red: the area that left the upper flank.",
            "distributions": "Distributions of the drop, the area moved and the waiting "
                             "time (avalanches.csv).",
            "pour_rate": "Pour rate Q = dA/dt per frame (over the front velocity's "
                         "window)."}
    figs = "".join(
        f'<figure><img alt="{FIGURES[k]}" src="data:image/png;base64,'
        f'{base64.b64encode(pngs[k]).decode("ascii")}"><figcaption>{html.escape(caps[k])}'
        f"</figcaption></figure>" for k in FIGURES if k in pngs)
    return (f"<h2>Avalanches and pour rate</h2><table><tbody>{table}</tbody></table>"
            f"<p class='meta'>{len(rep.events)} event(s) in avalanches.csv</p>{figs}")
