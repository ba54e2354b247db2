"""Across frames: the pile's area, the pour rate Q = dA/dt and the rolling layer's
thickness R_m.

Everything here is pure: the frames table (``tables.FRAME_COLUMNS``) and the profiles
table (``tables.PROFILE_COLUMNS``) in, columns out.

Area
    ``area_cm2`` is the integral of the measured profile above the floor (trapezoids over
    the profile's points and the frame's peak ``(x_peak_cm, h_m_cm)``, the end heights
    carried flat to the cell's walls when the cell's width is known). Its error is the
    larger of the points' scatter, ``sigma_h`` (1.4826 MAD of the second differences over
    sqrt(6), which a smooth surface does not feed) times the root sum of squares of the
    trapezoid weights, and the areas' own scatter
    about a smooth course in time (the same estimate on the series; errors correlated
    along the profile, which the first misses).
Pour rate
    ``Q_cm2_s`` is the slope of a local weighted straight line of the area against time
    over the same window of ok frames as the front velocity u; its error the slope's,
    scaled up by sqrt(reduced chi-square) when the scatter exceeds the areas' errors.
    Times the cell's gap and the bulk density it is the mass flow ``mass_rate_g_s``.
Rolling layer
    The paper's h_m = (v - u) R_m / u gives ``R_m_cm`` = h_m u / (v - u). Its error
    propagates those of u (the front-velocity regression's standard error, ``u_err_cm_s``),
    v (``v_err_cm_s``) and h_m (the fit's ``rms_residual_cm``). NaN with a reason in
    ``R_m_reason`` where u or v is unknown, u <= 0 or v <= u.
"""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from .analysis import _groups, _num, front_windows, ok_mask, time_window_positions

__all__ = ["with_peak", "profile_area", "profile_areas", "local_slope",
           "front_velocity_error", "add_rate_columns"]


def _median(a: np.ndarray) -> float:
    """:func:`numpy.median` of a non-empty array of finite values, by partition (the
    same value, without numpy.median's dispatch: these run once a frame)."""
    k = a.size // 2
    if a.size % 2:
        return float(np.partition(a, k)[k])
    part = np.partition(a, (k - 1, k))
    return 0.5 * (float(part[k - 1]) + float(part[k]))


def _noise(h: np.ndarray) -> float:
    d2 = np.diff(h, 2)
    if d2.size < 5:
        return np.nan
    if not np.isfinite(d2).all():
        return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))
    return float(1.4826 * _median(np.abs(d2 - _median(d2))) / np.sqrt(6.0))


def _sorted(x: np.ndarray) -> bool:
    return bool(np.all(x[1:] >= x[:-1]))


def with_peak(x, h, x_peak=np.nan, h_m=np.nan) -> tuple[np.ndarray, np.ndarray]:
    """The profile's finite points sorted by x, with the peak ``(x_peak, h_m)`` added
    when finite and inside them (the stream hides the columns around the peak; the
    profile stage takes the peak from the flanks there), and points within 2 columns of it
    replaced."""
    x = np.asarray(x, float)
    h = np.asarray(h, float)
    ok = np.isfinite(x) & np.isfinite(h)
    x, h = x[ok], h[ok]
    if not _sorted(x):
        o = np.argsort(x, kind="stable")
        x, h = x[o], h[o]
    if x.size >= 2 and np.isfinite(x_peak) and np.isfinite(h_m) and x[0] < x_peak < x[-1]:
        near = np.abs(x - x_peak) < 2.0 * _median(np.diff(x))
        x, h = x[~near], h[~near]
        k = int(np.searchsorted(x, x_peak))
        x = np.concatenate((x[:k], [x_peak], x[k:]))
        h = np.concatenate((h[:k], [h_m], h[k:]))
    return x, h


def profile_area(x, h, cell_w_cm: float | None = None) -> tuple[float, float]:
    """(area, error) in cm^2 of one profile (points in any order, NaN dropped)."""
    x = np.asarray(x, float)
    h = np.asarray(h, float)
    ok = np.isfinite(x) & np.isfinite(h)
    x, h = x[ok], h[ok]
    if x.size < 2:
        return np.nan, np.nan
    if not _sorted(x):
        o = np.argsort(x, kind="stable")
        x, h = x[o], h[o]
    h = np.clip(h, 0.0, None)
    if cell_w_cm is not None and np.isfinite(cell_w_cm):
        keep = (x >= 0) & (x <= cell_w_cm)
        x, h = x[keep], h[keep]
        if x.size < 2:
            return np.nan, np.nan
        x = np.concatenate([[0.0], x, [cell_w_cm]])
        h = np.concatenate([[h[0]], h, [h[-1]]])
    dx = np.diff(x)
    w = np.zeros(x.size)
    w[:-1] += dx / 2
    w[1:] += dx / 2
    area = float(np.sum(w * h))
    return area, float(_noise(h) * np.sqrt(np.sum(w * w)))


def _rows_by_key(src, fr: np.ndarray) -> dict:
    """``(source, frame)`` -> positions of its rows (in table order); NaN frames left
    out. ``src``: the sources, coded once (no text object a row)."""
    real = np.flatnonzero(np.isfinite(fr))
    if not real.size:
        return {}
    codes, names = pd.factorize(pd.Series(src).iloc[real])
    codes = np.asarray(codes)
    names = [str(x) for x in names]
    order = np.lexsort((fr[real], codes))              # (stable: table order kept)
    kc, kf = codes[order], fr[real][order]
    cut = np.flatnonzero((kc[1:] != kc[:-1]) | (kf[1:] != kf[:-1])) + 1
    starts, ends = np.concatenate(([0], cut)), np.concatenate((cut, [order.size]))
    rows = real[order]
    return {(names[kc[a]], int(kf[a])): rows[a:b] for a, b in zip(starts, ends)}


def profile_areas(frames_df: pd.DataFrame, profiles_df: pd.DataFrame | None,
                  cell_w_cm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(area_cm2, area_err_cm2)`` aligned with ``frames_df`` rows, from the measured
    heights ``h_cm`` of ``profiles_df``; NaN for frames that are not ok or have no
    profile."""
    n = len(frames_df)
    area, err = np.full(n, np.nan), np.full(n, np.nan)
    if profiles_df is None or len(profiles_df) == 0:
        return area, err
    src = (profiles_df["source"].astype(str) if "source" in profiles_df.columns
           else pd.Series("", index=profiles_df.index))
    fr = pd.to_numeric(profiles_df["frame"], errors="coerce")
    x = pd.to_numeric(profiles_df["x_cm"], errors="coerce").to_numpy(float)
    h = pd.to_numeric(profiles_df["h_cm"], errors="coerce").to_numpy(float)
    pos = _rows_by_key(src, fr.to_numpy(float))
    ok = ok_mask(frames_df)
    fsrc = (frames_df["source"].astype(str).to_numpy() if "source" in frames_df.columns
            else np.full(n, ""))
    ffr = _num(frames_df, "frame")
    xp, hm = _num(frames_df, "x_peak_cm"), _num(frames_df, "h_m_cm")
    rows, segs = [], []
    for i in range(n):
        if not ok[i] or not np.isfinite(ffr[i]):
            continue
        p = pos.get((fsrc[i], int(ffr[i])))
        if p is not None:
            rows.append(i)
            segs.append(p)
    if rows:
        rows = np.asarray(rows, dtype=np.intp)
        flat = np.concatenate(segs)
        seg = np.repeat(np.arange(rows.size), [p.size for p in segs])
        xs, hs = x[flat], h[flat]
        fin = np.isfinite(xs) & np.isfinite(hs)
        xs, hs, seg = xs[fin], hs[fin], seg[fin]
        if ((seg[1:] == seg[:-1]) & (xs[1:] < xs[:-1])).any():
            o = np.lexsort((xs, seg))          # (stable: each profile's argsort by x)
            xs, hs, seg = xs[o], hs[o], seg[o]
        xs, hs, seg = _with_peaks(xs, hs, seg, rows.size, xp[rows], hm[rows])
        area[rows], err[rows] = _areas_flat(xs, hs, seg, rows.size, cell_w_cm)
    return area, err


def _offsets(counts: np.ndarray) -> np.ndarray:
    return np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.intp)


def _with_peaks(x, h, seg, m, x_peak, h_m):
    """:func:`with_peak` of ``m`` profiles at once, in flat arrays: ``x``, ``h`` their
    finite points, sorted by x within each profile, ``seg`` the profile of each point
    (ascending); the same three with the peaks."""
    n = np.bincount(seg, minlength=m)
    start = _offsets(n)
    has = (n >= 2) & np.isfinite(x_peak) & np.isfinite(h_m)
    on = np.flatnonzero(has)
    has[on] = (x[start[on]] < x_peak[on]) & (x_peak[on] < x[start[on] + n[on] - 1])
    on = np.flatnonzero(has)
    if not on.size:
        return x, h, seg
    within = seg[1:] == seg[:-1]              # the spacings, each profile's sorted
    d, dseg = np.diff(x)[within], seg[1:][within]
    pick = has[dseg]
    d, dseg = d[pick], dseg[pick]
    d = d[np.lexsort((d, dseg))]
    nd = np.bincount(dseg, minlength=m)
    mid = _offsets(nd)[on] + nd[on] // 2
    med = np.full(m, np.nan)
    med[on] = np.where(nd[on] % 2 == 1, d[mid], 0.5 * (d[mid - 1] + d[mid]))
    with np.errstate(invalid="ignore"):
        near = has[seg] & (np.abs(x - x_peak[seg]) < 2.0 * med[seg])
        x, h, seg = x[~near], h[~near], seg[~near]
        below = x < x_peak[seg]
    n2 = np.bincount(seg, minlength=m)
    rank = np.arange(x.size) - _offsets(n2)[seg]
    k = np.bincount(seg[below], minlength=m)   # (searchsorted: the points below the peak)
    start3 = _offsets(n2 + has)
    at = start3[seg] + rank + (has[seg] & (rank >= k[seg]))
    peak_at = start3[on] + k[on]
    size = x.size + on.size
    x3, h3, seg3 = np.empty(size), np.empty(size), np.empty(size, dtype=seg.dtype)
    x3[at], h3[at], seg3[at] = x, h, seg
    x3[peak_at], h3[peak_at], seg3[peak_at] = x_peak[on], h_m[on], on
    return x3, h3, seg3


def _areas_flat(x, h, seg, m, cell_w_cm) -> tuple[np.ndarray, np.ndarray]:
    """:func:`profile_area` of ``m`` profiles in flat arrays (as :func:`_with_peaks`
    gives them), the profiles of one length at a time as the rows of an array (row sums
    and medians are those of each row alone, to the bit)."""
    area, err = np.full(m, np.nan), np.full(m, np.nan)
    h = np.clip(h, 0.0, None)
    wall = cell_w_cm is not None and np.isfinite(cell_w_cm)
    if wall:
        keep = (x >= 0) & (x <= cell_w_cm)
        x, h, seg = x[keep], h[keep], seg[keep]
    n = np.bincount(seg, minlength=m)
    start = _offsets(n)
    for size in np.unique(n[n >= 2]):
        idx = np.flatnonzero(n == size)
        at = start[idx][:, None] + np.arange(size)
        xs, hs = x[at], h[at]
        if wall:
            xs = np.concatenate([np.zeros((idx.size, 1)), xs,
                                 np.full((idx.size, 1), float(cell_w_cm))], axis=1)
            hs = np.concatenate([hs[:, :1], hs, hs[:, -1:]], axis=1)
        dx = np.diff(xs, axis=1)
        w = np.zeros(xs.shape)
        w[:, :-1] += dx / 2
        w[:, 1:] += dx / 2
        area[idx] = np.sum(w * hs, axis=1)
        err[idx] = _noise_rows(hs) * np.sqrt(np.sum(w * w, axis=1))
    return area, err


def _noise_rows(hs: np.ndarray) -> np.ndarray:
    """:func:`_noise` of each row of ``hs``."""
    d2 = np.diff(hs, 2, axis=1)
    if d2.shape[1] < 5:
        return np.full(hs.shape[0], np.nan)
    med = np.median(d2, axis=1, keepdims=True)
    return 1.4826 * np.median(np.abs(d2 - med), axis=1) / np.sqrt(6.0)


def local_slope(frames_df: pd.DataFrame, y, y_err=None, *, window: int = 5,
                min_frames: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Slope of ``y`` against ``time_s`` and its error, per row: a weighted straight line
    over ``window`` usable frames centred on each (shifted inwards at the ends; per
    source), as :func:`pilevision.growth.analysis.front_velocity` takes u.

    Weights 1/``y_err``^2 where given (else equal); the error is the slope's, scaled by
    sqrt(reduced chi-square) when above 1 (always, without ``y_err``), NaN with fewer than
    3 frames in the window.
    """
    y = np.asarray(y, float)
    ye = np.full(y.shape, np.nan) if y_err is None else np.asarray(y_err, float)
    t = _num(frames_df, "time_s")
    usable = ok_mask(frames_df) & np.isfinite(t) & np.isfinite(y)
    slope, err = np.full(y.size, np.nan), np.full(y.size, np.nan)
    for idx, pos in time_window_positions(frames_df, usable, window, min_frames):
        good_e = ye[idx][np.isfinite(ye[idx]) & (ye[idx] > 0)]
        floor = float(np.median(good_e)) if good_e.size else np.nan
        for a in range(0, idx.size, WLS_BLOCK_ROWS):     # (memory: a block's windows)
            p, rows = pos[a:a + WLS_BLOCK_ROWS], idx[a:a + WLS_BLOCK_ROWS]
            slope[rows], err[rows] = _wls_rows(t[p], y[p], ye[p], floor)
    return slope, err


#: windows fitted at once by :func:`local_slope` (each row alone: any block, same bits)
WLS_BLOCK_ROWS = 16384


def _wls_windows(rows, ts, ys, yes, floor, slope, err) -> None:
    """:func:`_wls_rows` of each window (``ts[i]``, ``ys[i]``, ``yes[i]``) into
    ``slope[rows[i]]``, ``err[rows[i]]``; the windows of one length at a time, as the rows
    of an array (row sums are those of each window alone, to the bit)."""
    by_len: dict[int, list] = {}
    for i, tw in enumerate(ts):
        by_len.setdefault(tw.size, []).append(i)
    rows = np.asarray(rows, dtype=np.intp)
    for idx in by_len.values():
        b, e = _wls_rows(np.stack([ts[i] for i in idx]), np.stack([ys[i] for i in idx]),
                         np.stack([yes[i] for i in idx]), floor)
        slope[rows[idx]], err[rows[idx]] = b, e


def _wls_rows(t, y, ye, floor):
    """(slopes, errors) of the weighted straight lines of each row of ``y`` on that of
    ``t`` (``(m, k)`` arrays): weights 1/``ye``^2, ``floor`` where ``ye`` is missing or
    not positive, equal weights when ``floor`` is NaN; the error is the slope's, scaled by
    sqrt(reduced chi-square) (at least 1 when weighted). NaN slope where ``t`` has no
    spread, NaN error with fewer than 3 points."""
    m, k = t.shape
    b, e = np.full(m, np.nan), np.full(m, np.nan)
    spread = (t.max(axis=1) - t.min(axis=1)) > 0
    if not spread.any():
        return b, e
    t, y, ye = t[spread], y[spread], ye[spread]
    weighted = np.isfinite(floor)
    sig = np.where(np.isfinite(ye) & (ye > 0), ye, floor) if weighted else np.ones(t.shape)
    wt = 1.0 / sig ** 2
    sw = wt.sum(axis=1)
    tm = ((wt * t).sum(axis=1) / sw)[:, None]
    ym = ((wt * y).sum(axis=1) / sw)[:, None]
    stt = (wt * (t - tm) ** 2).sum(axis=1)
    bb = (wt * (t - tm) * (y - ym)).sum(axis=1) / stt
    b[spread] = bb
    dof = k - 2
    if dof < 1:
        return b, e
    chi2 = (wt * (y - ym - bb[:, None] * (t - tm)) ** 2).sum(axis=1)
    red = chi2 / dof
    scale = np.maximum(red, 1.0) if weighted else red
    e[spread] = np.sqrt(scale / stt)
    return b, e


def front_velocity_error(frames_df: pd.DataFrame, *, window: int = 5, min_frames: int = 3,
                         h_ref_cm: float | None = None, h_ref_fraction: float = 0.5,
                         direction="auto") -> np.ndarray:
    """Standard error (cm/s) of the front velocity u of
    :func:`pilevision.growth.analysis.front_velocity` (same window and reference height),
    from the scatter of the front positions about the window's straight line (NaN with
    fewer than 3 frames)."""
    err = np.full(len(frames_df), np.nan)
    wins = front_windows(frames_df, window=window, min_frames=min_frames,
                         h_ref_cm=h_ref_cm, h_ref_fraction=h_ref_fraction,
                         direction=direction)
    while block := list(itertools.islice(wins, WLS_BLOCK_ROWS)):  # (memory: a block)
        rows, ts, xs = zip(*block)
        _wls_windows(rows, ts, xs, [np.full(tw.size, np.nan) for tw in ts], np.nan,
                     np.full(len(frames_df), np.nan), err)
    return err


def _series_noise(frames_df, y) -> np.ndarray:
    """Per row, the scatter of ``y`` about a smooth course in time (1.4826 MAD of its
    second differences over sqrt(6), per source): what the points' scatter misses of
    errors correlated along the profile."""
    out = np.full(len(frames_df), np.nan)
    t = _num(frames_df, "time_s")
    usable = ok_mask(frames_df) & np.isfinite(t) & np.isfinite(y)
    for idx in _groups(frames_df):
        idx = idx[usable[idx]]
        idx = idx[np.argsort(t[idx], kind="stable")]
        out[idx] = _noise(y[idx])
    return out


def _r_m(h_m, u, v, h_err, u_err, v_err):
    """R_m = h_m u / (v - u), its error and the reason where it is NaN."""
    n = h_m.size
    r, re = np.full(n, np.nan), np.full(n, np.nan)
    reason = np.full(n, "", dtype=object)
    reason[~np.isfinite(u)] = "u unknown (too few frames in its window)"
    reason[np.isfinite(u) & ~np.isfinite(v)] = "v unknown (no gamma or fit failed)"
    known = np.isfinite(u) & np.isfinite(v) & np.isfinite(h_m)
    reason[known & (u <= 0)] = "u <= 0: the front does not advance"
    reason[known & (u > 0) & (v <= u)] = "v <= u: outside the relation's range"
    good = known & (u > 0) & (v > u)
    dvu = v[good] - u[good]
    r[good] = h_m[good] * u[good] / dvu
    he = np.nan_to_num(h_err[good], nan=0.0)
    ue = np.nan_to_num(u_err[good], nan=0.0)
    ve = np.nan_to_num(v_err[good], nan=0.0)
    re[good] = np.sqrt((u[good] / dvu * he) ** 2 + (h_m[good] * v[good] / dvu ** 2 * ue) ** 2
                       + (h_m[good] * u[good] / dvu ** 2 * ve) ** 2)
    re[good & ~np.isfinite(u_err)] = np.nan
    return r, re, reason


def add_rate_columns(frames_df: pd.DataFrame, profiles_df: pd.DataFrame | None = None, *,
                     cell_w_cm: float | None = None, window: int = 5, min_frames: int = 3,
                     h_ref_cm: float | None = None, direction="auto",
                     gap_cm: float | None = None,
                     bulk_density_g_cm3: float | None = None) -> pd.DataFrame:
    """Copy of ``frames_df`` (with ``u_cm_s`` filled) with ``area_cm2``, ``area_err_cm2``,
    ``Q_cm2_s``, ``Q_err_cm2_s``, ``mass_rate_g_s``, ``mass_rate_err_g_s``,
    ``u_err_cm_s``, ``R_m_cm``, ``R_m_err_cm`` and ``R_m_reason`` filled.

    The areas come from ``profiles_df`` (kept from ``frames_df`` when it is None);
    ``mass_rate_g_s`` = Q * ``gap_cm`` * ``bulk_density_g_cm3`` (NaN unless both are
    given). ``window``, ``min_frames``, ``h_ref_cm``, ``direction``: those of u.
    """
    out = frames_df.copy(deep=False)     # (the columns set below replace, not write into)
    if profiles_df is not None:
        area, area_err = profile_areas(out, profiles_df, cell_w_cm)
        area_err = np.fmax(area_err, _series_noise(out, area))
    else:
        area, area_err = _num(out, "area_cm2"), _num(out, "area_err_cm2")
    q, q_err = local_slope(out, area, area_err, window=window, min_frames=min_frames)
    out["area_cm2"], out["area_err_cm2"] = area, area_err
    out["Q_cm2_s"], out["Q_err_cm2_s"] = q, q_err
    if gap_cm is not None and bulk_density_g_cm3 is not None:
        k = float(gap_cm) * float(bulk_density_g_cm3)
        out["mass_rate_g_s"], out["mass_rate_err_g_s"] = q * k, q_err * k
    else:
        out["mass_rate_g_s"], out["mass_rate_err_g_s"] = np.nan, np.nan
    u_err = front_velocity_error(out, window=window, min_frames=min_frames,
                                 h_ref_cm=h_ref_cm, direction=direction)
    u = _num(out, "u_cm_s")
    u_err[~np.isfinite(u)] = np.nan
    out["u_err_cm_s"] = u_err
    r, re, reason = _r_m(_num(out, "h_m_cm"), u, _num(out, "v_cm_s"),
                         _num(out, "rms_residual_cm"), u_err, _num(out, "v_err_cm_s"))
    reason[~ok_mask(out)] = "frame failed"
    out["R_m_cm"], out["R_m_err_cm"], out["R_m_reason"] = r, re, reason
    return out

