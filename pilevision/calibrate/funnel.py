"""The funnel's outlet found in the image: :func:`find_outlet`.

H = outlet - h_m needs the height of the funnel's outlet above the floor. Where the funnel
(or its tube) reaches into the lit part of the image, its outlet is where the opaque spout
ends and the thinner, partly transparent stream of grains begins. On a copy of the image
resampled in the cell plane (through the calibration, about one sample per pixel) above
the pile, the darkness ``1 - I / background`` summed across a window around the funnel is
the dark width of each row: the spout's above the outlet, the stream's below it; the
outlet is where it crosses midway between the two, interpolated between rows.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from ..io.images import to_linear

__all__ = ["Outlet", "find_outlet", "outlet_flag", "outlet_tuple", "height_errors"]

#: half-width (cm) of the window around the funnel's column the dark width is summed over
WINDOW_CM = 1.5
#: the spout must be at least this much wider (cm of dark width) than the stream below
MIN_SPOUT_EXCESS_CM = 0.15
#: rows (cm) at the top of the lit area taken for the spout's width, and below the outlet
#: for the stream's
SPOUT_ROWS_CM = 0.6
STREAM_ROWS_CM = 1.5


@dataclass(frozen=True)
class Outlet:
    """The funnel's outlet found: ``x_cm``, ``h_cm`` (above the floor) and the 1-sigma of
    ``h_cm`` (cm)."""

    x_cm: float
    h_cm: float
    h_err_cm: float


def find_outlet(image, calibration, h_m_cm, *, response="auto") -> Outlet | None:
    """The funnel's outlet above the pile, or None when no funnel reaches into the lit
    part of the image (then H takes the outlet at the cell's top edge, as assumed).

    Parameters
    ----------
    image : ndarray
        The frame (grey or RGB).
    calibration : Calibration
    h_m_cm : float
        The pile's height: the outlet is looked for above it.
    response : str or float
        The camera's tone curve.
    """
    if not math.isfinite(h_m_cm):
        return None
    with warnings.catch_warnings():      # (rows outside the image are all NaN)
        warnings.simplefilter("ignore", RuntimeWarning)
        return _find_outlet(image, calibration, h_m_cm, response)


def _row_nanmedian(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=1)`` of a 2-D array, by one sort (numpy's goes row by row in
    Python: 20 ms of a 1080p frame's outlet search); NaN for a row of NaN alone."""
    s = np.sort(a, axis=1)                               # (NaN sorts last)
    n = (~np.isnan(a)).sum(axis=1)
    out = np.full(a.shape[0], np.nan, dtype=np.result_type(a.dtype, np.float32))
    r = np.flatnonzero(n > 0)
    lo, hi = (n[r] - 1) // 2, n[r] // 2
    out[r] = (s[r, lo] + s[r, hi]) / 2
    return out


def _find_outlet(image, calibration, h_m_cm, response):
    lin = to_linear(np.asarray(image), response)
    rows, cols = lin.shape
    cal = calibration
    step = 1.0 / cal.px_per_cm
    W, C = cal.cell_w_cm, cal.cell_h_cm
    xs = np.arange(0.3, W - 0.3, step)
    top = C + 3.0
    hs = np.arange(top, h_m_cm + 0.5, -step)        # from the top down
    if hs.size < 20 or xs.size < 20:
        return None
    X, Hh = np.meshgrid(xs, hs)
    u, v = cal.cm_to_px(X.ravel(), Hh.ravel())
    inside = (u >= 0) & (u <= cols - 1) & (v >= 0) & (v <= rows - 1)
    mu = np.where(inside, u, -1).reshape(X.shape).astype(np.float32)
    mv = np.where(inside, v, -1).reshape(X.shape).astype(np.float32)
    R = cv2.remap(lin.astype(np.float32), mu, mv, cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    B = _row_nanmedian(R)                             # each row's background
    lit = np.isfinite(B) & (B > 0.5 * np.nanmedian(B[np.isfinite(B)]))
    lit &= np.isfinite(R).mean(axis=1) > 0.9
    if lit.sum() < 10:
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        D = np.clip(1.0 - R / B[:, None], 0.0, 1.0)
    D[~lit] = 0.0
    D = np.nan_to_num(D)
    # the funnel's column: the darkest vertical structure in the upper lit rows
    first = int(np.argmax(lit))
    upper = D[first:first + max(int(3.0 / step), 5)]
    col = cv2.GaussianBlur(upper.sum(axis=0).astype(np.float32).reshape(1, -1), (0, 0),
                           max(0.2 / step, 1.0)).ravel()
    j = int(np.argmax(col))
    half = int(round(WINDOW_CM / step))
    win_r = R[:, max(j - half, 0):j + half + 1]
    # the background across the window: a straight line between its two ends (the
    # backlight's gradient and the vignetting are not darkness)
    e = max(int(round(0.3 / step)), 2)
    bl = _row_nanmedian(win_r[:, :e])
    br = _row_nanmedian(win_r[:, -e:])
    xw = np.arange(win_r.shape[1], dtype=float)
    bg = bl[:, None] + (br - bl)[:, None] * (xw[None, :] - (e - 1) / 2) \
        / max(win_r.shape[1] - 1 - (e - 1), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        win = np.clip(1.0 - win_r / bg, 0.0, 1.0)
    win[~lit] = 0.0
    width = np.nan_to_num(win).sum(axis=1) * step     # dark width of each row (cm)
    # from the pile up: the stream's dark width, then the first sustained rise (the spout)
    n_sp = max(int(SPOUT_ROWS_CM / step), 3)
    n_st = max(int(STREAM_ROWS_CM / step), 3)
    low = np.flatnonzero(lit)[::-1]                    # lit rows, bottom first
    if low.size < n_st + 2 * n_sp:
        return None
    stream = width[low[:n_st]]
    w_stream = float(np.median(stream))
    spread = 1.4826 * float(np.median(np.abs(stream - w_stream)))
    rise = w_stream + max(MIN_SPOUT_EXCESS_CM, 3.0 * spread)
    high = width[low] > rise
    # sustained: n_sp rows in a row above the threshold (an airborne grain is not)
    run = np.convolve(high.astype(int), np.ones(n_sp, int), mode="valid") == n_sp
    start = np.flatnonzero(run)
    if start.size == 0:
        return None
    k_lo = int(start[0])                               # index into low
    if k_lo < 1 or low[k_lo - 1] != low[k_lo] + 1:
        return None                                    # no stream row just below it
    w_spout = float(np.median(width[low[k_lo:k_lo + n_sp]]))
    thr_guess = 0.5 * (w_spout + w_stream)
    # the crossing: width >= thr at row k (above), < thr at row k + 1 (below)
    k = int(low[k_lo])
    while k + 1 < width.size and width[k + 1] >= thr_guess and lit[k + 1]:
        k += 1
    while k > 0 and width[k] < thr_guess:
        k -= 1
    if not (k + 1 < width.size and width[k] >= thr_guess > width[k + 1]):
        return None
    frac = (width[k] - thr_guess) / (width[k] - width[k + 1])
    h_out = float(hs[k] - frac * step)
    x_out = float(xs[j])
    # the spout's end is an edge like the cell's: to about a third of a pixel, and the
    # sampling of the rows
    err = math.hypot(0.35, 0.29) * step
    return Outlet(x_cm=x_out, h_cm=h_out, h_err_cm=err)


def outlet_flag(image, calibration, h_m_cm, response="auto"):
    """``(outlet_cm, found, flag, outlet)``: the outlet's height found (the calibration's
    ``funnel_outlet`` when it was looked for once, else :func:`find_outlet` on ``image``;
    the :class:`Outlet` last) and the flag ``outlet_measured``, else the cell's top edge,
    ``outlet_assumed`` and None."""
    from ..flags import flag

    stored = getattr(calibration, "funnel_outlet", None)
    if stored is not None:
        o = Outlet(*stored) if math.isfinite(stored[1]) else None
    else:
        try:
            o = find_outlet(image, calibration, h_m_cm, response=response)
        except (ValueError, cv2.error):
            o = None
    if o is None:
        top = float(calibration.cell_h_cm)
        return top, False, flag("outlet_assumed", h=top), None
    return o.h_cm, True, flag("outlet_measured", h=o.h_cm, err=o.h_err_cm), o


def outlet_tuple(outlet: Outlet | None) -> tuple:
    """``Calibration.funnel_outlet`` for a search's result: ``(x_cm, h_cm, h_err_cm)``,
    all NaN for None (looked for, not seen)."""
    if outlet is None:
        return (math.nan,) * 3
    return (float(outlet.x_cm), float(outlet.h_cm), float(outlet.h_err_cm))


def height_errors(calibration, x_peak_cm, h_m_cm, outlet=None, edge_px=0.05):
    """1-sigma (cm) of h_m and of H = outlet - h_m from the calibration: the corners'
    errors (:meth:`Calibration.corner_height_deltas_cm`; for H the difference of the
    outlet's and the peak's moves, which share the floor line) and an edge tracer's
    systematic of ``edge_px``; for a measured ``outlet`` (:class:`Outlet`) its own error
    too. An outlet given or assumed counts as exact (then H's error is h_m's)."""
    if not (math.isfinite(x_peak_cm) and math.isfinite(h_m_cm)):
        return math.nan, math.nan
    edge = edge_px / float(calibration.px_per_cm_h)
    if outlet is None:
        d = calibration.corner_height_deltas_cm([x_peak_cm], [h_m_cm])[:, 0]
        err = math.hypot(float(np.sqrt(np.sum(d ** 2))), edge)
        return err, err
    d = calibration.corner_height_deltas_cm([x_peak_cm, outlet.x_cm], [h_m_cm, outlet.h_cm])
    h_err = math.hypot(float(np.sqrt(np.sum(d[:, 0] ** 2))), edge)
    H_err = math.sqrt(float(np.sum((d[:, 1] - d[:, 0]) ** 2)) + 2 * edge ** 2
                      + outlet.h_err_cm ** 2)
    return h_err, H_err
