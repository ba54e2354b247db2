"""The surface of a granular packing: the transition in mean occupancy, whatever the grains.

A backlit pile of coarse or translucent grains is no clean silhouette: near the surface the
backlight shows through the gaps between grains, glass beads pass light through their
middles, and the top is a fuzzy layer of grains. Column by column, the lowest bright-to-dark
step of the band (:func:`pilevision.profile._kernels.band_edges`) then falls on the top of
whichever grain the column crosses, or at the bottom of a gap inside the packing: the edge
follows the grains' upper envelope on a thin tail (too high) and drops into gaps (too low),
by a texture-dependent amount.

Where is the surface of a packing? Averaged along it, the share of the cell plane covered by
grains falls from its bulk value to zero over about a grain; the surface is the middle of
that fall (the height where the mean occupancy is half the bulk's, the equal-area surface
for a transition symmetric about it). Light through a monolayer of grains is linear in the
occupancy, so the band averaged along the surface (each neighbouring column's samples
moved by the surface's own rise between the columns) is the mean-occupancy profile in
units of light, and its half-level crossing is that surface, for any size, shape, colour,
packing or translucency of the grains. Loose grains resting on the surface or bouncing at
the apex are sparse: averaged over several grains they stay below half the bulk's
occupancy and are passed over, as the flowing stream is.

The averaging runs over as many columns either side as the search band's half-height (a
few grains up to about 2 mm at 720p), and only where the column-by-column edge is rough
(:data:`ROUGH_PX`): a smooth silhouette (fine powder, a sharp render) is traced column by
column as it always was.
"""

from __future__ import annotations

import functools

import numpy as np

from .._stats import robust_sd

__all__ = ["surface_course", "surface_average", "edge_roughness_px", "ROUGH_PX"]

#: the column-by-column edge is averaged along the surface where it strays from its own
#: smooth course by more than this (px, robust rms): there the grains, not the light's
#: blur, shape it; a smoother edge is already where its columns put it (and the apex keeps
#: its corner, which a course through a few grains rounds)
ROUGH_PX = 0.12


def surface_course(v_edge, valid, half):
    """The surface's own course (image rows) through the first, column-by-column edges:
    the valid ones (interpolated across the others) as a running median over
    ``2 half + 1`` columns, then a local quadratic over as many (a curved tail is followed,
    the grains' bumps are not); None with fewer than two valid edges."""
    idx = np.arange(v_edge.size)
    vv = np.flatnonzero(valid & np.isfinite(v_edge))
    if vv.size < 2:
        return None
    v = np.interp(idx, vv, v_edge[vv])
    win = 2 * half + 1
    v = _running_median(v, half)
    if win >= 5 and v.size > win:
        v = _quadratic_smooth(v, win)
    return v


def _running_median(v, half):
    """The running median of ``v`` over ``2 half + 1`` samples, the ends repeated
    (``scipy.ndimage.median_filter(v, 2 half + 1, mode="nearest")``)."""
    p = np.pad(v, half, mode="edge")
    w = np.lib.stride_tricks.sliding_window_view(p, 2 * half + 1)
    return np.partition(w, half, axis=1)[:, half]     # an odd count: the middle one


@functools.lru_cache(maxsize=16)
def _quadratic_weights(win):
    """The Savitzky-Golay weights of a local quadratic over ``win`` samples, and the
    matrix that evaluates the quadratic fitted to the first ``win`` samples at the first
    ``win // 2`` (read-only)."""
    t = np.arange(win, dtype=float)
    V = np.vander(t, 3)
    P = np.linalg.pinv(V)
    edge = V[:win // 2] @ P
    coeffs = V[win // 2] @ P        # the quadratic's value at the window's middle
    for a in (coeffs, edge):
        a.setflags(write=False)
    return coeffs, edge


def _quadratic_smooth(v, win):
    """``scipy.signal.savgol_filter(v, win, 2, mode="interp")`` (to rounding), with its
    weights and edge fits made once per window."""
    coeffs, edge = _quadratic_weights(win)
    half = win // 2
    y = np.convolve(v, coeffs[::-1], mode="same")
    y[:half] = edge @ v[:win]
    y[-half:] = (edge @ v[-win:][::-1])[::-1]
    return y


def edge_roughness_px(v_edge, valid, ref):
    """Robust rms (``1.4826 MAD``, px) of the valid edges about the course ``ref``; NaN
    with fewer than 20."""
    ok = valid & np.isfinite(v_edge)
    if ok.sum() < 20:
        return float("nan")
    r = v_edge[ok] - ref[ok]
    return float(robust_sd(r))


def surface_average(band, base, obstructed, ref, half):
    """The band averaged along the surface over ``2 half + 1`` columns.

    Parameters
    ----------
    band : ndarray (n, m) float32
        Linear light, one image column per row, image rows ``base - w`` to ``base + w``.
    base : ndarray (n,) int
    obstructed : ndarray (n,) bool
        Columns left out of every average (the stream, excluded regions).
    ref : ndarray (n,)
        The surface's course (image rows, :func:`surface_course`) by which each
        neighbour's samples are moved (linear interpolation, the band's ends repeated).
    half : int

    Returns
    -------
    ndarray (n, m) float32
    """
    n, m = band.shape
    b = np.asarray(band, np.float64)
    t = np.arange(m, dtype=np.float64)[None, :]
    acc = np.zeros((n, m))
    cnt = np.zeros(n)
    use = ~np.asarray(obstructed, bool)
    rows = np.arange(n)
    for d in range(-half, half + 1):
        q = rows + d
        inside = (q >= 0) & (q < n)
        q = np.clip(q, 0, n - 1)
        ok = inside & use[q]
        # the sample of column q at the same depth below the surface as row t of column r
        shift = (base - base[q]) + (ref[q] - ref)
        tq = np.clip(t + shift[:, None], 0, m - 1)
        j0 = np.minimum(np.floor(tq).astype(np.int64), m - 2)
        f = tq - j0
        bq = b[q]
        val = np.take_along_axis(bq, j0, 1) * (1 - f) + np.take_along_axis(bq, j0 + 1, 1) * f
        acc += np.where(ok[:, None], val, 0.0)
        cnt += ok
    out = np.where(cnt[:, None] > 0, acc / np.maximum(cnt, 1)[:, None], b)
    return np.ascontiguousarray(out, dtype=np.float32)
