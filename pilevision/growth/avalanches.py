"""Across frames: avalanches of an intermittently growing pile, and the regime.

Pure: the frames table (``tables.FRAME_COLUMNS``, with ``angle_deg``/``angle_err_deg``)
and optionally the profiles table (``tables.PROFILE_COLUMNS``) in; the events table
(``tables.AVALANCHE_COLUMNS``) and a JSON-ready summary out.

Finding an event
    Per source, on the ok frames in time order. The angle's noise is the larger of the
    stated ``angle_err_deg`` (median) and the scatter of the series itself (1.4826 MAD of
    its second differences over sqrt(6)). A candidate is a fall from the running maximum
    by more than ``candidate_sigmas`` noise, ending at the lowest angle before the series
    rises again by as much. Each candidate is then fitted with a continuous piecewise
    straight line, weighted by the errors: the stick phase's rising line up to the start
    ``t_s``, the avalanche's fall to its end ``t_e``, the next stick line after; ``t_s``
    and ``t_e`` are searched between frames (a grid of an eighth of the frame interval).
    The angles before and after are the fit's at ``t_s`` and ``t_e`` (errors from its
    covariance). An event is kept when its drop is at least ``min_drop_sigmas`` per-frame
    errors and ``min_z`` times its own error: a drop that does not stand clear of the
    angle's errors is no event.
Edges
    ``start_frame`` is the last frame at or before ``t_s``, ``end_frame`` the first at or
    after ``t_e``. With no frame inside the fall (frames too far apart to see its course)
    its edges are uncertain (``edges`` "both"); an event running into the first or last
    frame has that edge flagged ("start", "end"). Nothing is interpolated into a gap.
Area moved, front advance
    From the measured profiles of the start and end frames (each with its peak, which the
    stream hides), carried along their stick phases to ``t_s`` and ``t_e`` (linearly,
    from the neighbouring frame outside the event): the area the surface lost (the
    integral of max(h_start - h_end, 0) over their common x), and the advance of the
    fitted flank near its foot (a tenth of the lower peak height).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from .._json import json_clean
from ..tables import AVALANCHE_COLUMNS
from .analysis import _groups, _num, front_position, ok_mask
from .rates import with_peak

__all__ = ["AvalancheResult", "find_avalanches", "between_events_mask", "regime_summary"]


@dataclass
class AvalancheResult:
    """Events (``table``, columns ``tables.AVALANCHE_COLUMNS``), the run-level notes
    (``notes``: each said once), per source the angle's noise (``noise``: stated and
    measured, deg), its span (``span``: first and last time, frames, largest gap) and the
    profiles the areas moved were measured on (``profiles``; None without)."""

    table: pd.DataFrame
    notes: list
    noise: dict
    span: dict
    profiles: pd.DataFrame | None = None


def _robust_noise(y: np.ndarray) -> float:
    d2 = np.diff(y, 2)
    if d2.size < 5:
        return math.nan
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def _candidates(y: np.ndarray, thr: float) -> list[tuple[int, int]]:
    """(i_max, i_min) of falls from the running maximum by more than ``thr``."""
    out = []
    n = y.size
    i = 0
    imax = 0
    while i < n:
        if y[i] >= y[imax]:
            imax = i
        if y[imax] - y[i] > thr:
            imin = i
            j = i + 1
            while j < n and y[j] - y[imin] <= thr:
                if y[j] < y[imin]:
                    imin = j
                j += 1
            out.append((imax, imin))
            imax = i = imin
            i += 1
            continue
        i += 1
    return out


#: smallest eigenvalue ratio of the normal equations solved by LU in :func:`_fit_event`
_COND_LU = 1e-8


def _fit_event(t, y, w, ts_grid, te_grid):
    """Best (chi2, ts, te, beta, cov) of the continuous two-knot line over the grid of
    knots (every pair at once: the weighted normal equations, solved by LU where they are
    well conditioned and by pseudo-inverse where nearly singular, as a least-squares
    solver would for a knot with no frame beyond it)."""
    ts, te = np.meshgrid(np.asarray(ts_grid, float), np.asarray(te_grid, float),
                         indexing="ij")
    keep = te > ts
    if not keep.any():
        return None
    ts, te = ts[keep], te[keep]
    X = np.empty((ts.size, t.size, 4))
    X[..., 0] = 1.0
    X[..., 1] = t[None, :] - ts[:, None]
    X[..., 2] = np.maximum(X[..., 1], 0.0)
    X[..., 3] = np.maximum(t[None, :] - te[:, None], 0.0)
    Xw = X * w[None, :, None]
    A = np.matmul(Xw.transpose(0, 2, 1), X)
    b = y @ Xw
    # well-conditioned systems by LU (what the pseudo-inverse gives them, to round-off),
    # the nearly singular ones (a knot with no frame beyond it) by pseudo-inverse
    ev = np.linalg.eigvalsh(A)
    good = ev[:, 0] > _COND_LU * ev[:, -1]
    beta = np.empty_like(b)
    if good.any():
        beta[good] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
    if not good.all():
        beta[~good] = (np.linalg.pinv(A[~good]) @ b[~good][..., None])[..., 0]
    r = y[None, :] - (X @ beta[..., None])[..., 0]
    chi2 = np.sum(w[None, :] * r * r, axis=1)
    k = int(np.argmin(chi2))
    cov = np.linalg.pinv(A[k])
    dof = max(t.size - 6, 1)
    cov = cov * max(float(chi2[k]) / dof, 1.0)
    return float(chi2[k]), float(ts[k]), float(te[k]), beta[k], cov


def _value(beta, cov, g):
    return float(g @ beta), float(math.sqrt(max(g @ cov @ g, 0.0)))


def _at(prof_of, key, key_next, frac, x):
    """Heights of profile ``key`` on ``x``, carried along the stick phase to the event's
    edge: ``frac`` times the change from ``key_next`` to ``key`` added (0 without it)."""
    p = prof_of(key)
    h = np.interp(x, *p)
    q = prof_of(key_next) if key_next is not None and frac > 0 else None
    if q is not None:
        h = h + frac * (h - np.interp(x, *q))
    return h


def _area_moved(prof_of, key_a, key_b, ext_a=(None, 0.0), ext_b=(None, 0.0)):
    """Area the surface lost from the start frame ``key_a`` to the end frame ``key_b``,
    each carried along its stick phase to the event's edge (``ext``: the neighbouring
    frame's key outside the event and the fraction of a frame interval to carry)."""
    pa, pb = prof_of(key_a), prof_of(key_b)
    if pa is None or pb is None:
        return math.nan, math.nan
    lo, hi = max(pa[0][0], pb[0][0]), min(pa[0][-1], pb[0][-1])
    if not hi > lo:
        return math.nan, math.nan
    x = np.union1d(pa[0], pb[0])
    x = x[(x >= lo) & (x <= hi)]
    d = _at(prof_of, key_a, *ext_a, x) - _at(prof_of, key_b, *ext_b, x)
    pos = np.clip(d, 0.0, None)
    area = float(np.trapezoid(pos, x))
    sig = math.hypot(_robust_noise(pa[1]), _robust_noise(pb[1]))
    dx = np.gradient(x)
    err = float(sig * math.sqrt(np.sum((dx * (d > 0)) ** 2))) if math.isfinite(sig) else \
        math.nan
    if ext_a[0] is not None or ext_b[0] is not None:   # the carry (linear, over at most a
        d0 = np.interp(x, *pa) - np.interp(x, *pb)      # frame): a tenth of its change
        err = math.hypot(err, 0.1 * abs(area - float(np.trapezoid(np.clip(d0, 0, None), x))))
    return area, err


def _profile_lookup(profiles_df, frames_df=None):
    """key (source, frame) -> (x, h) sorted, with the frame's peak (``with_peak``) when
    ``frames_df`` is given; None without a profile."""
    if profiles_df is None or len(profiles_df) == 0:
        return lambda key: None
    peaks = {}
    fr = pd.to_numeric(profiles_df["frame"], errors="coerce").to_numpy()
    if frames_df is not None:       # (the peaks of the frames with a profile alone)
        frames_df = frames_df.loc[np.isin(_num(frames_df, "frame"), fr)]
        fsrc = (frames_df["source"].astype(str).to_numpy() if "source" in frames_df.columns
                else np.full(len(frames_df), ""))
        for s_, f_, xp_, hm_ in zip(fsrc, _num(frames_df, "frame"),
                                    _num(frames_df, "x_peak_cm"), _num(frames_df, "h_m_cm")):
            if np.isfinite(f_):
                peaks[(s_, int(f_))] = (xp_, hm_)
    src = (profiles_df["source"].astype(str).to_numpy() if "source" in profiles_df.columns
           else np.full(len(profiles_df), ""))
    x = pd.to_numeric(profiles_df["x_cm"], errors="coerce").to_numpy(float)
    h = pd.to_numeric(profiles_df["h_cm"], errors="coerce").to_numpy(float)
    groups = pd.Series(np.arange(len(fr))).groupby([src, fr]).indices

    def get(key):
        idx = groups.get(key)
        if idx is None:
            return None
        xx, hh = with_peak(x[idx], h[idx], *peaks.get(key, (np.nan, np.nan)))
        return (xx, hh) if xx.size >= 2 else None
    return get


def _fit_candidates(t, y, w, sigma, candidate_sigmas, min_drop_sigmas, min_z,
                    context_frames):
    """The kept events of one source, in time order: tuples (t_s, t_e, i_start, i_end,
    before, after, drop, edges) (positions in ``t``; angles as (value, error)), and how
    many fell between two frames."""
    dt = np.diff(t)
    cands = _candidates(y, candidate_sigmas * sigma)
    prev_end = 0
    kept = []
    unresolved = 0
    for c, (i0, i1) in enumerate(cands):
        nxt = cands[c + 1][0] if c + 1 < len(cands) else y.size - 1
        lo = max(prev_end, i0 - context_frames)
        hi = min(nxt, i1 + context_frames)
        sl = slice(lo, hi + 1)
        step = float(np.median(dt))
        ts_grid = np.arange(t[max(i0 - 2, lo)], t[min(i0 + 1, i1)] + 1e-12, step / 8)
        te_grid = np.arange(t[max(i1 - 1, i0 + 1)], t[min(i1 + 2, hi)] + 1e-12, step / 8)
        fit = _fit_event(t[sl], y[sl], w[sl], ts_grid, te_grid)
        if fit is None:
            continue
        chi2, ts, te, beta, cov = fit
        before = _value(beta, cov, np.array([1.0, 0.0, 0.0, 0.0]))
        after = _value(beta, cov, np.array([1.0, te - ts, te - ts, 0.0]))
        g = np.array([0.0, -(te - ts), -(te - ts), 0.0])
        drop = _value(beta, cov, g)
        if not (drop[0] >= min_drop_sigmas * sigma and drop[0] >= min_z * drop[1]):
            continue
        js = int(np.searchsorted(t, ts + 1e-9, side="right") - 1)
        je = int(np.searchsorted(t, te - 1e-9, side="left"))
        js, je = max(js, 0), min(je, y.size - 1)
        inside = int(np.sum((t > ts + 1e-9) & (t < te - 1e-9)))
        edge = []
        if ts <= t[0] + 1e-9 or (js == 0 and i0 == 0):
            edge.append("start")
        if te >= t[-1] - 1e-9:
            edge.append("end")
        if inside == 0:
            edge = ["start", "end"]
            unresolved += 1
        edges = "both" if len(edge) == 2 else (edge[0] if edge else "ok")
        kept.append((ts, te, js, je, before, after, drop, edges))
        prev_end = je
    return kept, unresolved


def find_avalanches(frames_df: pd.DataFrame, profiles_df: pd.DataFrame | None = None, *,
                    load_profiles=None, candidate_sigmas: float = 2.5,
                    min_drop_sigmas: float = 2.0, min_z: float = 4.0,
                    context_frames: int = 20,
                    front_h_ref_cm: float | None = None) -> AvalancheResult:
    """The avalanches of every source of a frames table (see the module's notes).

    Parameters
    ----------
    frames_df : DataFrame
        ``source``, ``frame``, ``time_s``, ``status``, ``angle_deg``, ``angle_err_deg``
        (and ``x_p_fit_cm``, ``h_m_cm``, ``a_cm``, ``direction`` for the front advance).
    profiles_df : DataFrame, optional
        Measured profiles (``source``, ``frame``, ``x_cm``, ``h_cm``) for the area moved.
    load_profiles : callable, optional
        Instead of ``profiles_df``: called once, with the sorted ``(source, frame)`` keys
        the events' areas need (each event's first and last frames and the frame on
        either side), it returns their profiles as ``profiles_df`` would hold them.
    candidate_sigmas, min_drop_sigmas, min_z : float
        Thresholds (see the module's notes).
    context_frames : int
        Frames of the stick phases on either side used in an event's fit (at most; never
        past the neighbouring events).
    front_h_ref_cm : float, optional
        Height at which the front advance is taken (default a tenth of the lower peak
        height of the start and end frames: near the foot).

    Returns
    -------
    AvalancheResult
    """
    rows, notes, noise, span = [], [], {}, {}
    ok = ok_mask(frames_df)
    t_all, a_all = _num(frames_df, "time_s"), _num(frames_df, "angle_deg")
    e_all, f_all = _num(frames_df, "angle_err_deg"), _num(frames_df, "frame")
    src_all = (frames_df["source"].astype(str).to_numpy() if "source" in frames_df.columns
               else np.full(len(frames_df), ""))
    unresolved = 0
    moved = []                   # per row: the keys and carries of its area moved
    for idx in _groups(frames_df):
        idx = idx[ok[idx] & np.isfinite(t_all[idx]) & np.isfinite(a_all[idx])]
        idx = idx[np.argsort(t_all[idx], kind="stable")]
        if idx.size == 0:
            continue
        src = src_all[idx[0]]
        t, y = t_all[idx], a_all[idx]
        dt = np.diff(t)
        span[src] = (float(t[0]), float(t[-1]), int(idx.size),
                     float(dt.max()) if dt.size else math.nan)
        if idx.size < 7:
            notes.append(f"{src}: {idx.size} ok frame(s): too few to find avalanches")
            continue
        e = e_all[idx]
        good_e = e[np.isfinite(e) & (e > 0)]
        s_stated = float(np.median(good_e)) if good_e.size else math.nan
        s_meas = _robust_noise(y)
        sigma = np.nanmax([s_stated, s_meas])
        noise[src] = (s_stated, s_meas)
        sig_i = np.where(np.isfinite(e) & (e > 0), np.maximum(e, s_meas if
                                                           math.isfinite(s_meas) else 0),
                         sigma)
        w = 1.0 / np.maximum(sig_i, 1e-9) ** 2     # (a noise-free series: equal weights)
        kept, n_unres = _fit_candidates(t, y, w, sigma, candidate_sigmas, min_drop_sigmas,
                                        min_z, context_frames)
        unresolved += n_unres
        prev_t = math.nan
        for k, (ts, te, js, je, before, after, drop, edges) in enumerate(kept):
            fs, fe = int(f_all[idx[js]]), int(f_all[idx[je]])
            # the profiles carried to t_s and t_e along the stick phases (the pour keeps
            # steepening the flank between the frames and the event's edges)
            lo_ok = js > 0 and (k == 0 or js - 1 >= kept[k - 1][3])
            hi_ok = je < y.size - 1 and (k + 1 == len(kept) or je + 1 <= kept[k + 1][2])
            ext_a = ((src, int(f_all[idx[js - 1]])), (ts - t[js]) / (t[js] - t[js - 1])) \
                if lo_ok else (None, 0.0)
            ext_b = ((src, int(f_all[idx[je + 1]])), (t[je] - te) / (t[je + 1] - t[je])) \
                if hi_ok else (None, 0.0)
            moved.append(((src, fs), (src, fe), ext_a, ext_b))
            sub = frames_df.iloc[[idx[js], idx[je]]]
            hm = _num(sub, "h_m_cm")
            h_ref = (front_h_ref_cm if front_h_ref_cm is not None else
                     0.1 * float(np.nanmin(hm)) if np.isfinite(hm).any() else math.nan)
            xf = (front_position(sub, h_ref) if math.isfinite(h_ref)
                  else np.full(2, math.nan))
            d = np.sign(_num(sub, "direction"))
            d = d[0] if np.isfinite(d[0]) and d[0] != 0 else 1.0
            rows.append({"source": src, "event_id": k, "start_frame": fs, "end_frame": fe,
                         "start_time_s": ts, "end_time_s": te, "duration_s": te - ts,
                         "angle_before_deg": before[0], "angle_before_err_deg": before[1],
                         "angle_after_deg": after[0], "angle_after_err_deg": after[1],
                         "drop_deg": drop[0], "drop_err_deg": drop[1],
                         "area_moved_cm2": math.nan, "area_moved_err_cm2": math.nan,
                         "front_advance_cm": float(d * (xf[1] - xf[0])),
                         "waiting_time_s": ts - prev_t, "edges": edges})
            prev_t = te
    if unresolved:
        notes.append(f"{unresolved} avalanche(s) fell between two frames: their course is not "
                     "resolved (frames too far apart), start and end uncertain by a frame "
                     "interval; film faster to time them")
    if moved and (profiles_df is not None or load_profiles is not None):
        if profiles_df is None:
            keys = {k for a, b, ea, eb in moved for k in (a, b, ea[0], eb[0]) if k}
            profiles_df = load_profiles(sorted(keys))
        prof_of = _profile_lookup(profiles_df, frames_df)
        for row, (a, b, ea, eb) in zip(rows, moved):
            row["area_moved_cm2"], row["area_moved_err_cm2"] = _area_moved(prof_of, a, b,
                                                                           ea, eb)
    table = pd.DataFrame(rows, columns=list(AVALANCHE_COLUMNS))
    return AvalancheResult(table, notes, noise, span, profiles_df)


def between_events_mask(frames_df: pd.DataFrame, events: pd.DataFrame) -> np.ndarray:
    """True for the rows outside every avalanche's course (the start and end frames, at
    rest, count as outside)."""
    keep = np.ones(len(frames_df), bool)
    if events is None or len(events) == 0:
        return keep
    src = (frames_df["source"].astype(str).to_numpy() if "source" in frames_df.columns
           else np.full(len(frames_df), ""))
    fr = _num(frames_df, "frame")
    for ev in events.itertuples(index=False):
        keep &= ~((src == str(ev.source)) & (fr > ev.start_frame) & (fr < ev.end_frame))
    return keep


def _dist(values) -> dict:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "mean": float(v.mean()),
            "std": float(v.std(ddof=1)) if v.size > 1 else math.nan,
            "median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "q25": float(np.quantile(v, 0.25)), "q75": float(np.quantile(v, 0.75)),
            "values": [float(x) for x in v]}


def _angle_stats(values) -> dict:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "mean_deg": None}
    sd = float(v.std(ddof=1)) if v.size > 1 else math.nan
    return {"n": int(v.size), "mean_deg": float(v.mean()), "spread_deg": sd,
            "err_deg": sd / math.sqrt(v.size) if v.size > 1 else math.nan}


def regime_summary(result: AvalancheResult, frames_df: pd.DataFrame) -> dict:
    """JSON-ready: the regime and its evidence, theta_max and theta_r, the event rate and
    the distributions of drop, area moved and waiting time."""
    ev = result.table
    n = len(ev)
    duration = sum(max(s[1] - s[0], 0.0) for s in result.span.values())
    sig = {s: {"stated_deg": a, "measured_deg": b} for s, (a, b) in result.noise.items()}
    if n:
        z = ev["drop_deg"] / ev["drop_err_deg"]
        s_frame = np.nanmax([v for ab in result.noise.values() for v in ab] or [math.nan])
        slip = float((ev["duration_s"]).sum() / duration) if duration > 0 else math.nan
        moved = int(((ev["area_moved_cm2"] > 2 * ev["area_moved_err_cm2"])
                     & (ev["front_advance_cm"] > 0)).sum())
        evidence = (f"{n} avalanche(s): drops {ev['drop_deg'].min():.3g}-"
                    f"{ev['drop_deg'].max():.3g} deg, each at least {z.min():.3g} times its "
                    f"error and {ev['drop_deg'].min() / s_frame:.3g} times the per-frame "
                    f"angle error; {moved} of them with material leaving the upper flank "
                    f"(beyond 2 errors) and the front advancing in the profiles; "
                    f"{100 * slip:.2g} % of the time in avalanches")
    else:
        moved = 0
        a = _num(frames_df, "angle_deg")[ok_mask(frames_df)]
        a = a[np.isfinite(a)]
        evidence = ("no fall of the angle stands clear of its errors"
                    + (f" (angle {a.mean():.4g} ± {a.std():.2g} deg over {a.size} frames)"
                       if a.size else ""))
    out = {
        "regime": "intermittent" if n else "continuous",
        "evidence": evidence,
        "n_events": n,
        "angle_noise": sig,
        "theta_max": _angle_stats(ev["angle_before_deg"]),
        "theta_r": _angle_stats(ev["angle_after_deg"]),
        "event_rate_per_s": n / duration if duration > 0 else None,
        "observed_s": duration,
        "drop_deg": _dist(ev["drop_deg"]),
        "area_moved_cm2": _dist(ev["area_moved_cm2"]),
        "waiting_time_s": _dist(ev["waiting_time_s"]),
        "duration_s": _dist(ev["duration_s"]),
        "uncertain_edges": int((ev["edges"] != "ok").sum()) if n else 0,
        "events_seen_in_profiles": moved if n else 0,
        "notes": list(result.notes),
    }
    return json_clean(out)
