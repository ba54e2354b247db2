"""The report of a batch run: from ``frames.csv`` (+ ``profiles.csv``, ``run.json``) to
``v_vs_H.csv``, ``summary.json``, ``figures/*.png`` and one self-contained ``report.html``.

:func:`build_report` needs only the output folder of a run (no video): it fills the
across-frame columns ``u_cm_s`` / ``u_over_v`` of ``frames.csv`` (and, for a run with the
``bcre-growth`` model, ``v_cm_s`` = gamma a + u), rewriting it atomically when they change
(every other cell is kept byte for byte), fits v^2/2 against H and draws
the figures. Every file is written atomically (temporary file in the folder, then
``os.replace``), so a reader never sees half a file.
"""

from __future__ import annotations

import base64
import html
import io
import json
import logging
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .._atomic import atomic_write_bytes, atomic_write_text
from .._json import json_clean
from .._version import __version__
from ..errors import PilevisionError
from ..flags import FLAGS, codes
from ..growth import analysis as growth
from ..tables import FLAG_SEPARATOR, FRAME_COLUMNS, PROFILE_COLUMNS, STATUS_OK, V_VS_H_COLUMNS
from . import avalanches as _aval
from . import plots

__all__ = [
    "FIGURE_NAMES",
    "REQUIRED_FRAME_COLUMNS",
    "atomic_write_bytes",
    "atomic_write_text",
    "build_report",
    "choose_stages",
    "read_frames",
    "render_html",
]

log = logging.getLogger("pilevision.report.build")

#: columns ``frames.csv`` must have for a report; the others are filled with NaN (warning)
REQUIRED_FRAME_COLUMNS = ("frame", "time_s", "status", "h_m_cm", "v_cm_s", "H_cm")

#: figure files written to ``figures/`` (key -> file name)
FIGURE_NAMES = {
    "energy_vs_H": "fig3b_energy_vs_H.png",
    "profiles": "fig3a_profiles.png",
    "time_series": "time_series.png",
    "contours": "contours_overlay.png",
}


# --------------------------------------------------------------------------- writing
# atomic_write_bytes / atomic_write_text come from pilevision._atomic (re-exported here)

def _csv_bytes(df: pd.DataFrame) -> bytes:
    return df.to_csv(index=False, lineterminator="\n").encode("utf-8", "backslashreplace")


# --------------------------------------------------------------------------- reading

#: the columns of ``frames.csv`` the report uses (the others are not read)
REPORT_FRAME_COLUMNS = tuple(c for c in FRAME_COLUMNS if c not in (
    "tail_length_cm", "tail_length_err_cm", "rms_residual_cm", "n_points",
    "has_tail", "px_per_cm"))


def read_frames(path, columns=None) -> pd.DataFrame:
    """Read and check a ``frames.csv``; ``columns``: only these of
    :data:`~pilevision.tables.FRAME_COLUMNS` (default all).

    Raises
    ------
    PilevisionError
        One line naming the file, when it is missing, empty, not CSV or lacks one of
        :data:`REQUIRED_FRAME_COLUMNS`.
    """
    path = Path(path)
    if not path.is_file():
        raise PilevisionError(f"{path.parent}: no frames.csv in this folder "
                              f"(run 'pilevision batch --out {path.parent}' first)")
    wanted = FRAME_COLUMNS if columns is None else tuple(columns)
    try:
        df = pd.read_csv(path, usecols=None if columns is None else
                         (lambda c: c in wanted or c not in FRAME_COLUMNS))
    except pd.errors.EmptyDataError:
        raise PilevisionError(f"{path}: empty file, not a frames table") from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PilevisionError(f"{path}: not a readable CSV table ({msg})") from None
    missing = [c for c in REQUIRED_FRAME_COLUMNS if c not in df.columns]
    if missing:
        raise PilevisionError(f"{path}: not a frames table, missing column(s) "
                              f"{', '.join(missing)}")
    extra_missing = [c for c in wanted if c not in df.columns]
    if extra_missing:
        log.warning("%s: column(s) %s missing, taken as empty", path, ", ".join(extra_missing))
        for c in extra_missing:
            df[c] = "" if c in ("source", "error", "flags") else np.nan
    bad = pd.to_numeric(df["frame"], errors="coerce").isna() & df["frame"].notna()
    if bad.any():
        raise PilevisionError(f"{path}: column frame is not numeric (row "
                              f"{int(np.flatnonzero(bad.to_numpy())[0]) + 2})")
    df["source"] = df["source"].fillna("").astype(str)
    df["status"] = df["status"].fillna("").astype(str)
    for c in ("error", "flags"):
        df[c] = df[c].astype(object).where(df[c].notna(), "").astype(str)
    return df


def flag_counts(frames: pd.DataFrame) -> dict[str, int]:
    """Frames carrying each flag, by its code (:mod:`pilevision.flags`; from the
    ``flag_codes`` column, or from the texts of ``flags`` for a frames.csv without it),
    most frequent first."""
    counts: dict[str, int] = {}
    texts = frames["flags"].tolist()
    cells = (frames["flag_codes"].tolist() if "flag_codes" in frames.columns
             else [""] * len(texts))
    for text, cell in zip(texts, cells):
        got = str(cell).split()
        if not got or got == ["nan"]:
            text = str(text)
            if not text.strip():
                continue
            got = codes(f for f in text.split(FLAG_SEPARATOR) if f.strip())
        for code in set(got):
            counts[code] = counts.get(code, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def _profile_index(out_dir: Path):
    """``(source, frame)`` of the frames with profile points (a DataFrame, one row a
    frame; :func:`pilevision.batch.profile_store.profile_keys`), or None when the run has
    no profiles or they do not read (warning)."""
    from ..batch import profile_store

    try:
        return profile_store.profile_keys(out_dir)
    except Exception as exc:  # an unreadable table: the report without its profile figures
        log.warning("%s: profiles unreadable, profile figures skipped (%s)", out_dir,
                    str(exc).strip().splitlines()[0] if str(exc).strip() else
                    type(exc).__name__)
        return None


def _read_profiles(out_dir: Path, keys):
    """The profiles of the frames ``keys`` ((source, frame) pairs) alone, as the figures
    take them (columns :data:`PROFILE_COLUMNS`), or None when they do not read."""
    from ..batch import profile_store

    if not keys:
        return pd.DataFrame({c: pd.Series(dtype=str if c == "source" else float)
                             for c in PROFILE_COLUMNS})
    try:
        prof = profile_store.read_profiles(out_dir, frames=keys)
    except Exception as exc:
        log.warning("%s: profiles unreadable, profile figures skipped (%s)", out_dir,
                    str(exc).strip().splitlines()[0] if str(exc).strip() else
                    type(exc).__name__)
        return None
    if prof is None:
        return None
    prof["source"] = prof["source"].fillna("").astype(str)
    return prof.loc[:, list(PROFILE_COLUMNS)]


def _read_run(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable, run options left out of the summary (%s)", path, exc)
        return {}
    if not isinstance(run, dict):
        log.warning("%s: not a JSON object, left out of the summary", path)
        return {}
    return run


def _run_options(run: dict) -> dict:
    """The per-frame options a run recorded (``{}`` when run.json has none)."""
    opts = run.get("options")
    return opts if isinstance(opts, dict) else {}


def _fill_u_columns(frames: pd.DataFrame, *, growth_model: bool = False,
                    **kw) -> tuple[pd.DataFrame, dict]:
    """Fill u_cm_s/u_over_v: the frames with them, and the columns of ``frames.csv`` to
    write (name -> values; empty when none changed).

    ``growth_model`` (a run with ``--model bcre-growth``): v_cm_s too, as gamma a + u
    (:func:`pilevision.growth.analysis.add_growth_columns`). v_err stays the fit's (u's own error,
    from the regression over the window, is left out).
    """
    new = growth.add_growth_columns(frames, growth_model=growth_model, **kw)
    cols = ("u_cm_s", "u_over_v", "v_cm_s") if growth_model else ("u_cm_s", "u_over_v")
    changed = False
    for c in cols:
        old = pd.to_numeric(frames[c], errors="coerce").to_numpy(float)
        nv = new[c].to_numpy(float)
        same = np.array_equal(np.isnan(old), np.isnan(nv)) and np.allclose(
            np.nan_to_num(old), np.nan_to_num(nv), rtol=1e-9, atol=1e-12)
        changed |= not same
    return new, ({c: new[c].to_numpy(float) for c in cols} if changed else {})


def _rewrite_columns(path: Path, values: dict) -> None:
    """Rewrite the CSV ``path`` with the columns ``values`` (one float a row, NaN empty;
    or, for an object array, one text a row) replaced, or inserted at their place in
    :data:`FRAME_COLUMNS`, every other cell as it was; streamed row by row (memory: the
    new columns, not the table), atomically."""
    import csv

    from .._atomic import atomic_open

    with open(path, newline="", encoding="utf-8", errors="surrogateescape") as src:
        reader = csv.reader(src)
        header = next(reader)
        cols = list(header)
        for c in values:
            if c not in cols:  # insert at its place in FRAME_COLUMNS
                pos = FRAME_COLUMNS.index(c)
                before = [k for k in FRAME_COLUMNS[:pos] if k in cols]
                cols.insert(cols.index(before[-1]) + 1 if before else len(cols), c)
        src_of = [header.index(c) if c in header else None for c in cols]
        new_of = {cols.index(c): _column_cells(v) for c, v in values.items()}
        with atomic_open(path, "w", newline="", encoding="utf-8",
                         errors="surrogateescape") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(cols)
            for i, row in enumerate(reader):
                out = [row[j] if j is not None and j < len(row) else "" for j in src_of]
                for k, v in new_of.items():
                    out[k] = v[i]
                w.writerow(out)


class _column_cells:
    """The CSV cells of one column, made a row at a time: floats as ``repr`` (NaN
    empty), texts (an object array) as they are."""

    def __init__(self, v):
        v = np.asarray(v)
        self.text = v.dtype == object
        self.v = v if self.text else v.astype(float)

    def __getitem__(self, i: int) -> str:
        x = self.v[i]
        if self.text:
            return "" if x is None or (isinstance(x, float) and math.isnan(x)) else str(x)
        x = float(x)
        return repr(x) if math.isfinite(x) else ""


# --------------------------------------------------------------------------- choosing

def choose_stages(frames_df: pd.DataFrame, profiles_df, n: int = 5,
                  exclude=()) -> list[tuple[str, int]]:
    """Up to ``n`` (source, frame) keys evenly spaced in time among the ok frames that
    have a profile, from the source with most such frames; earliest and latest included.
    ``exclude``: (source, frame) keys not to draw (e.g. outliers of the energy fit).
    """
    if profiles_df is None or len(profiles_df) == 0 or n < 1:
        return []
    ok = frames_df.loc[growth.ok_mask(frames_df), ["source", "frame", "time_s"]]
    has = _has_profile(ok, profiles_df, exclude)
    if not has.any():
        return []
    ok_src = ok["source"].astype(str).to_numpy()
    src_counts = pd.Series(ok_src[has]).value_counts()
    best = src_counts.index[0]
    sub = ok.loc[has & (ok_src == best)]
    t = pd.to_numeric(sub["time_s"], errors="coerce").to_numpy(float)
    fr = sub["frame"].astype(int).to_numpy()
    tt = np.where(np.isfinite(t), t, fr.astype(float))
    order = np.argsort(tt, kind="stable")
    fr, tt = fr[order], tt[order]
    if len(fr) <= n:
        return [(best, int(f)) for f in fr]
    targets = np.linspace(tt[0], tt[-1], n)
    picks = []
    for target in targets:
        i = int(np.argmin(np.abs(tt - target)))
        if fr[i] not in picks:
            picks.append(int(fr[i]))
    return [(best, f) for f in picks]


def _has_profile(ok: pd.DataFrame, profiles_df: pd.DataFrame, exclude=()) -> np.ndarray:
    """Which rows of ``ok`` have a profile in ``profiles_df`` (its ``source`` and
    ``frame`` columns) and are not in ``exclude``; vectorised (no set of 100,000 keys)."""
    if not len(ok):
        return np.zeros(0, bool)
    frame = pd.to_numeric(profiles_df["frame"], errors="coerce")
    real = frame.notna().to_numpy()
    have = pd.MultiIndex.from_arrays([profiles_df["source"].astype(str).to_numpy()[real],
                                      frame.to_numpy()[real].astype(np.int64)])
    keys = pd.MultiIndex.from_arrays([ok["source"].astype(str).to_numpy(),
                                      ok["frame"].astype(np.int64).to_numpy()])
    has = keys.isin(have)
    ex = {(str(s), int(f)) for s, f in exclude}
    if ex:
        has &= ~keys.isin(list(ex))
    return np.asarray(has, bool)


def _rejected_keys(frames, table, fit) -> set:
    """(source, frame) of the ok frames the energy fit left out as outliers."""
    keys = set()
    ok = frames.loc[growth.ok_mask(frames), ["source", "frame", "time_s"]]
    t_ok = pd.to_numeric(ok["time_s"], errors="coerce").to_numpy(float)
    f_ok = pd.to_numeric(ok["frame"], errors="coerce").to_numpy(float)
    for i in fit.rejected_index:
        f, t = float(table["frame"].iloc[i]), float(table["time_s"].iloc[i])
        m = (f_ok == f) & ((t_ok == t) | (np.isnan(t_ok) & np.isnan(t)))
        keys |= {(str(s), int(f)) for s in ok["source"].to_numpy()[m]}
    return keys


# --------------------------------------------------------------------------- figures

def _png(ax_or_fig) -> bytes:
    fig = getattr(ax_or_fig, "figure", ax_or_fig)
    buf = io.BytesIO()
    # zlib level 1: the same pixels, a fifth of the encoding time, files ~20 % larger
    fig.savefig(buf, format="png", dpi=110, pil_kwargs={"compress_level": 1})
    return buf.getvalue()


def _figures(frames, table, fit, profiles, stages, overlay) -> dict[str, bytes]:
    out = {}
    out["energy_vs_H"] = _png(plots.plot_energy_vs_H(table, fit))
    out["profiles"] = _png(plots.plot_profiles(profiles, stages, frames))
    axes = plots.new_axes((8.0, 9.0), nrows=4, ncols=1, sharex=True, hgap=0.15)
    plots.plot_vs_time(frames, "h_m_cm", ylabel="h_m: peak height (cm)", ax=axes[0])
    plots.plot_vs_time(frames, "H_cm", ylabel="H: drop height (cm)", ax=axes[1],
                       legend=False)
    plots.plot_vs_time(frames, "v_cm_s", err_column="v_err_cm_s",
                       ylabel="v: rolling velocity (cm/s)", ax=axes[2], legend=False)
    plots.plot_vs_time(frames, "u_cm_s", ylabel="u: front velocity (cm/s)", ax=axes[3],
                       legend=False)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    n_bad = int((frames["status"] != STATUS_OK).sum()) if "status" in frames.columns else 0
    axes[0].set_title("Growth against time" + (f" (red ticks: the {n_bad} failed frames)"
                                               if n_bad else ""))
    out["time_series"] = _png(axes[0])
    if overlay:
        out["contours"] = _png(plots.plot_contours(profiles, overlay, frames))
    return out


# --------------------------------------------------------------------------- summary

def _front_summary(frames: pd.DataFrame, window: int, h_ref_cm=None) -> dict:
    u = pd.to_numeric(frames["u_cm_s"], errors="coerce").to_numpy(float)
    r = pd.to_numeric(frames["u_over_v"], errors="coerce").to_numpy(float)
    fu, fr = u[np.isfinite(u)], r[np.isfinite(r)]
    max_r = float(np.max(np.abs(fr))) if fr.size else math.nan
    return {
        "window_frames": int(window),
        "h_ref_cm": h_ref_cm,
        "h_ref": ("given" if h_ref_cm is not None
                  else "half the lowest peak height of each window"),
        "n_frames_with_u": int(fu.size),
        "median_u_cm_s": float(np.median(fu)) if fu.size else math.nan,
        "median_u_over_v": float(np.median(fr)) if fr.size else math.nan,
        "max_abs_u_over_v": max_r,
        "quasi_static": bool(max_r < 0.1) if fr.size else None,
        "note": "quasi_static: max |u/v| < 0.1 (the paper assumes u << v)",
    }


def _gamma_note(table) -> str:
    """`` (gamma = 20 /s)``: the gamma the v were computed with (v scales with it)."""
    vals = growth.gammas_used(table)
    if not vals:
        return ""
    return " (gamma = " + ", ".join(f"{v:g}" for v in vals) + " /s; v scales with it)"


def _outlet_summary(given_cm, by_flag: dict) -> dict:
    """``funnel_outlet_assumed`` and the words for the outlet H was measured from: given,
    else as the frames' flags say (found in the image, ``outlet_measured``, or assumed at
    the top edge, ``outlet_assumed``)."""
    if given_cm is not None:
        return {"funnel_outlet_assumed": False, "funnel_outlet": "given"}
    n_meas, n_ass = by_flag.get("outlet_measured", 0), by_flag.get("outlet_assumed", 0)
    if n_meas and not n_ass:
        return {"funnel_outlet_assumed": False, "funnel_outlet": "measured in the image"}
    words = "assumed at the cell's top edge: give --funnel-outlet-cm"
    if n_meas:
        words = f"measured in the image on {n_meas} frames, on {n_ass} {words}"
    return {"funnel_outlet_assumed": True, "funnel_outlet": words}


def _build_summary(frames, table, fit, run, front, files) -> dict:
    counts = frames["status"].replace("", "unknown").value_counts()
    summary = dict(run)  # run options, inputs, calibration, version, counts, timings
    batch_version = run.get("pilevision_version", run.get("version"))
    if batch_version is not None:
        summary["batch_version"] = batch_version
    energy = fit.summary()
    energy["rejected_frames"] = [
        {"source": str(table["source"].iloc[i]) if "source" in table.columns else "",
         "frame": int(table["frame"].iloc[i]),
         "time_s": float(table["time_s"].iloc[i])} for i in fit.rejected_index]
    gammas = growth.gammas_used(table)
    opts = _run_options(run)
    if "funnel_outlet_cm" in opts or run.get("frame_fn") == "pilevision.pipeline." \
            "analyze_frame_row":        # (the pipeline's options: H = outlet - h_m)
        summary.update(_outlet_summary(opts.get("funnel_outlet_cm"), flag_counts(frames)))
    summary.update({
        "pilevision_version": __version__,
        "version": __version__,
        # v = a gamma: the v^2/2 slope scales with gamma^2
        "gamma_per_s": gammas[0] if len(gammas) == 1 else (gammas or None),
        "energy_fit": energy,
        "front_velocity": front,
        "frame_counts": {"total": int(len(frames)),
                         "by_status": {str(k): int(v) for k, v in counts.items()},
                         "by_flag": flag_counts(frames),
                         "sources": sorted(set(frames["source"].astype(str)))},
        "files": files,
    })
    return json_clean(summary)


# --------------------------------------------------------------------------- HTML

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1100px;padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em} .meta{color:#555;font-size:.9em}
table{border-collapse:collapse;margin:.6em 0;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f2f2f2} td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0} figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:.88em;color:#444;margin-top:.3em}
.ok{color:#176317;font-weight:600} .warn{color:#a04000;font-weight:600}
pre{background:#f7f7f7;padding:.6em;overflow:auto;font-size:.8em}
details{margin:.6em 0} summary{cursor:pointer;font-weight:600}
"""


def _fmt(x, digits=4) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        return f"{x:.{digits}g}" if math.isfinite(x) else "–"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(v, digits) for v in x) + "]"
    return str(x)


def _table_html(df: pd.DataFrame, max_rows: int | None = None) -> str:
    shown = df if max_rows is None else df.head(max_rows)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in shown.columns)
    rows = []
    for rec in shown.itertuples(index=False):
        cells = []
        for v in rec:
            num = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
                v, bool)
            cls = ' class="num"' if num else ""
            cells.append(f"<td{cls}>{html.escape(_fmt(v, 5))}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    more = ""
    if max_rows is not None and len(df) > max_rows:
        more = f"<p class='meta'>first {max_rows} of {len(df)} rows shown</p>"
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>{more}"


def _kv_html(pairs) -> str:
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_fmt(v))}</td></tr>"
                   for k, v in pairs)
    return f"<table><tbody>{rows}</tbody></table>"


def _img(png: bytes, alt: str, caption: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return (f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


#: rows of the v-against-H table written into report.html (all of them in v_vs_H.csv)
HTML_TABLE_ROWS = 1000


def render_html(summary: dict, figures: dict[str, bytes], table: pd.DataFrame,
                frames: pd.DataFrame, title: str, extra_html: str = "") -> str:
    """The self-contained report page: inline CSS, figures as base64 PNG, no external
    resources (no scripts, links or remote images)."""
    ef = summary.get("energy_fit", {})
    fv = summary.get("front_velocity", {})
    fc = summary.get("frame_counts", {})
    flags = ef.get("flags") or []
    verdict = ("<span class='ok'>v²/2 levels off below H*</span>" if ef.get("levels_off")
               else "<span class='warn'>levelling off not established (too few frames "
                    "below H*)</span>" if "few_points_below_H_star" in flags
               else "<span class='warn'>levelling off favoured by AIC but not significant "
                    "(the line's slope may be biased)</span>" if "levelling_off_weak" in flags
               else "<span class='warn'>no significant levelling off</span>")
    if not ef.get("success"):
        verdict = f"<span class='warn'>fit failed: {html.escape(str(ef.get('message')))}</span>"
    key = _kv_html([
        ("preferred model", ef.get("model")),
        ("slope of v²/2 against H (cm/s²)",
         f"{_fmt(ef.get('slope_cm_s2'))} ± {_fmt(ef.get('slope_err_cm_s2'), 2)}"),
        ("intercept at H = 0 (cm²/s²)",
         f"{_fmt(ef.get('intercept_cm2_s2'))} ± {_fmt(ef.get('intercept_err_cm2_s2'), 2)}"),
        *([("plateau c0 (cm²/s²)", f"{_fmt(ef.get('c0_cm2_s2'))} ± "
                                   f"{_fmt(ef.get('c0_err_cm2_s2'), 2)}"),
           ("H* (cm)", f"{_fmt(ef.get('H_star_cm'))} ± {_fmt(ef.get('H_star_err_cm'), 2)}; "
                       f"95 % interval {_fmt(ef.get('H_star_ci95_cm'))}")]
          if ef.get("levels_off") or not ef.get("success") else
          [("H* (cm)", "not established (see the verdict above)"
            + (f"; one may still hide below H = {_fmt(ef['H_star_upper_cm'])} cm (95 %)"
               if ef.get("H_star_upper_cm") is not None else ""))]),
        ("line: slope (cm/s²), intercept (cm²/s²)",
         f"{_fmt(ef.get('line_slope_cm_s2'))} ± {_fmt(ef.get('line_slope_err_cm_s2'), 2)}, "
         f"{_fmt(ef.get('line_intercept_cm2_s2'))}"),
        ("ΔAIC (line − two-segment)", ef.get("delta_aic")),
        ("F-test p (nominal)", ef.get("f_pvalue")),
        ("reduced χ² line / two-segment",
         f"{_fmt(ef.get('redchi_line'), 3)} / {_fmt(ef.get('redchi_hinge'), 3)}"),
        ("frame-to-frame correlation of the residuals",
         f"lag 1: {_fmt(ef.get('serial_rho1'), 2)}; errors widened ×"
         f"{_fmt(math.sqrt(ef['serial_tau']) if ef.get('serial_tau') else None, 3)}"),
        ("frames in fit", ef.get("n_points")),
        ("flags", ", ".join(ef.get("flags") or []) or "none"),
        ("frames left out as outliers",
         ", ".join(str(r["frame"]) for r in ef.get("rejected_frames") or []) or "none"),
        ("median front velocity u (cm/s)", fv.get("median_u_cm_s")),
        *([("funnel outlet (for H = outlet − h_m)", summary["funnel_outlet"])]
          if "funnel_outlet" in summary else []),
        ("max |u/v| (quasi-static if ≪ 1)", fv.get("max_abs_u_over_v")),
    ])
    counts = _kv_html([("total frames", fc.get("total"))]
                      + [(f"status {k}", v) for k, v in (fc.get("by_status") or {}).items()]
                      + [(f"flagged: {k}" + (f" ({FLAGS[k].description})" if k in FLAGS else ""), v)
                         for k, v in (fc.get("by_flag") or {}).items()])
    failed = frames.loc[frames["status"] != STATUS_OK, ["source", "frame", "time_s", "status",
                                                        "error"]]
    failed_html = (_table_html(failed, max_rows=100) if len(failed)
                   else "<p>No failed frames.</p>")
    caps = {
        "energy_vs_H": f"Fig. 3b{_gamma_note(table)}: v²/2 of each ok frame against the drop "
                       "height H, error bars "
                       "v·δv; dashed: straight line, solid: two-segment fit, shaded: 68 % "
                       "profile interval of H*.",
        "profiles": "Fig. 3a: surface profiles at growth stages (circles: measured, lines: "
                    "fitted curves).",
        "time_series": "Peak height h_m, drop height H, rolling velocity v and front "
                       "velocity u against time"
                       + ("; red ticks: failed frames." if len(failed) else "."),
        "contours": "Measured surface contours of several frames, coloured by time.",
    }
    figs = "".join(_img(figures[k], FIGURE_NAMES[k], caps[k])
                   for k in ("energy_vs_H", "profiles", "time_series", "contours")
                   if k in figures)
    run_keys = {k: summary[k] for k in ("options", "inputs", "calibration", "timings",
                                        "counts") if k in summary}
    inputs = summary.get("inputs")
    inputs_txt = html.escape(json.dumps(inputs) if inputs is not None else "(no run.json)")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(title)}</title><style>{_CSS}</style></head>
<body>
<h1>{html.escape(title)}</h1>
<p class="meta">pilevision {html.escape(__version__)} · inputs: {inputs_txt}</p>
<h2>Result</h2>
<p>{verdict}. {html.escape(str(ef.get('message', '')))}</p>
{key}
<p class="meta">Law fitted: v²/2 = c0 + g_eff · max(H − H*, 0) against the straight line,
weighted by δ(v²/2) = v·δv; errors scaled by the reduced χ². The F-test p-value is nominal
(H* is undefined under the straight line).</p>
<h2>Figures</h2>
{figs}
{extra_html}
<h2>Frames</h2>
{counts}
<h3>Failed frames</h3>
{failed_html}
<details><summary>v against H table ({len(table)} rows, also in v_vs_H.csv)</summary>
{_table_html(table, max_rows=HTML_TABLE_ROWS)}
</details>
<details><summary>Run options, calibration and timings (run.json)</summary>
<pre>{html.escape(json.dumps(run_keys, indent=2) if run_keys else "(no run.json)")}</pre>
</details>
</body></html>
"""


# --------------------------------------------------------------------------- entry

def build_report(out_dir, *, stages: int = 5, overlay: int = 10, window: int = 5,
                 min_frames: int = 3, h_ref_cm: float | None = None,
                 direction="auto", gap_cm: float | None = None,
                 bulk_density_g_cm3: float | None = None) -> dict:
    """Rebuild every report file of a run folder from its ``frames.csv``.

    Parameters
    ----------
    out_dir : path
        Folder with ``frames.csv`` and optionally ``profiles.csv`` and ``run.json``.
    stages : int
        Growth stages drawn in the profile figure (Fig. 3a).
    overlay : int
        Frames whose measured contours are overlaid (needs ``profiles.csv``).
    window, min_frames, h_ref_cm, direction
        Front-velocity options, see :func:`pilevision.growth.analysis.front_velocity`.
    gap_cm, bulk_density_g_cm3
        The cell's gap and the bulk density, for the mass flow (default: those of the
        folder's last report, else none); see :mod:`pilevision.report.avalanches`.

    Returns
    -------
    dict
        The summary written to ``summary.json``.

    Writes ``frames.csv`` (only when u_cm_s/u_over_v, a bcre-growth run's v_cm_s or the
    rate columns of :mod:`pilevision.report.avalanches` change),
    ``v_vs_H.csv``, ``avalanches.csv``, ``summary.json``, ``figures/*.png`` and
    ``report.html``, each atomically.

    Raises
    ------
    PilevisionError
        When ``frames.csv`` is missing or malformed (one line naming it).
    """
    if stages < 0 or overlay < 0:
        raise ValueError(f"stages and overlay must be >= 0, got {stages}, {overlay}")
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise PilevisionError(f"{out_dir}: not a folder")
    frames_path = out_dir / "frames.csv"
    frames = read_frames(frames_path, REPORT_FRAME_COLUMNS)
    _aval._release_arrow_memory()        # (the CSV reader's buffers, given back)
    run = _read_run(out_dir / "run.json")
    growth_model = _run_options(run).get("model") == "bcre-growth"
    frames, u_cols = _fill_u_columns(frames, window=window, min_frames=min_frames,
                                     h_ref_cm=h_ref_cm, direction=direction,
                                     growth_model=growth_model)
    if u_cols:
        log.info("%s: u_cm_s and u_over_v filled%s", frames_path,
                 "; v = gamma a + u (bcre-growth)" if growth_model else "")
    have = _profile_index(out_dir)       # (source, frame) pairs: what the choice needs

    aval = _aval.analyse(out_dir, frames, run, window=window, min_frames=min_frames,
                         h_ref_cm=h_ref_cm, direction=direction, gap_cm=gap_cm,
                         bulk_density_g_cm3=bulk_density_g_cm3, pending=u_cols)
    frames = aval.frames     # (v^2/2 against H: between avalanches when intermittent)
    table = growth.v_vs_H_table(frames.loc[aval.between, [
        c for c in growth.V_VS_H_INPUTS if c in frames.columns]])
    fit = growth.fit_energy_vs_H(table["H_cm"], table["v_cm_s"], table["v_err_cm_s"],
                                 groups=table["source"])
    if not fit.success:
        log.warning("%s: v^2/2 against H not fitted: %s", out_dir, fit.message)
    _aval._release_arrow_memory()
    stage_keys = choose_stages(frames, have, stages, exclude=_rejected_keys(frames, table,
                                                                          fit))
    overlay_keys = choose_stages(frames, have, overlay)
    # only the profiles the figures draw are read
    profiles = None if have is None else _read_profiles(
        out_dir, list(dict.fromkeys(stage_keys + overlay_keys)))
    del have
    from ..batch import profile_store

    profile_store.forget_index()        # (the figures need no more profiles)
    _aval._release_arrow_memory()
    figures = _figures(frames, table, fit, profiles, stage_keys, overlay_keys)

    fig_dir = out_dir / "figures"
    files = ["frames.csv", "v_vs_H.csv", "summary.json", "report.html"]
    for k, png in figures.items():
        atomic_write_bytes(fig_dir / FIGURE_NAMES[k], png)
        files.append(f"figures/{FIGURE_NAMES[k]}")
    for k, name in FIGURE_NAMES.items():     # a figure not made this time: no stale copy
        if k not in figures:
            (fig_dir / name).unlink(missing_ok=True)
    aval_pngs = _aval.figures(aval)
    files += ["avalanches.csv", *_aval.write_figures(fig_dir, aval_pngs)]
    atomic_write_bytes(out_dir / "v_vs_H.csv", _csv_bytes(table.loc[:, list(V_VS_H_COLUMNS)]))
    front = _front_summary(frames, window, h_ref_cm)
    summary = _build_summary(frames, table, fit, run, front, files)
    summary["figure_stages"] = [{"source": s, "frame": f} for s, f in stage_keys]
    summary["avalanches"], summary["pour_rate"] = aval.summary, aval.pour
    atomic_write_text(out_dir / "summary.json",
                      json.dumps(summary, indent=2, allow_nan=False) + "\n")
    title = f"pilevision report: {out_dir.resolve().name}"
    atomic_write_text(out_dir / "report.html", render_html(
        summary, figures, table, frames, title, _aval.html_section(aval, aval_pngs)))
    return summary
