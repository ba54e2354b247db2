"""Regions of the image to ignore: burned-in timestamps, letterbox bands, labels, rulers.

A region is given as a rectangle ``(x0, y0, x1, y1)`` in image px (``--exclude``) or as a
mask image whose non-zero pixels are ignored (``--mask``). Rectangles cover the pixels as
a NumPy slice does for whole numbers: ``(0, 0, 1920, 140)`` is ``image[0:140, 0:1920]``
(a fractional edge is rounded to the nearest pixel boundary, and a rectangle covers at
least one pixel each way). A mask is kept as the rectangles of its rows' runs
(:func:`mask_to_rects`), so that a calibration saves it as numbers beside the rectangles
(``Calibration.exclusions``) and a video reuses it.

The profile stage never traces a column whose search band meets an ignored pixel: such
columns are dropped and flagged (``excluded``). The segmentation does not see ignored
pixels as pile or as background either: each is replaced by the nearest pixel below it in
its column that is not ignored (above it, where nothing below is), so that a region inside
the pile reads as pile, one in the air above it as background, and one across the surface
puts the coarse surface inside the region, whose columns are then dropped
(:func:`fill_columns`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["check_rects", "rect_slices", "ignore_mask", "mask_to_rects", "read_mask",
           "check_fits", "fill_columns", "EDGE_TOLERANCE_PX"]

#: how far (px) a rectangle may reach past the image's edges before it is refused
EDGE_TOLERANCE_PX = 1.0


def check_rects(rects, option: str = "--exclude") -> tuple[tuple[float, float, float, float], ...]:
    """Rectangles as a tuple of ``(x0, y0, x1, y1)`` floats with ``x0 < x1`` and ``y0 < y1``
    (the corners may be given in either order); ``ValueError`` naming ``option`` for one
    that is not four finite numbers or has no area."""
    if rects is None:
        return ()
    out = []
    for r in rects:
        try:
            vals = tuple(float(v) for v in r)
        except (TypeError, ValueError):
            raise ValueError(f"{option} must be x0,y0,x1,y1 in px (got {r!r})") from None
        if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"{option} must be four finite numbers x0,y0,x1,y1 in px "
                             f"(got {r!r})")
        x0, y0, x1, y1 = vals
        x0, x1 = min(x0, x1), max(x0, x1)
        y0, y1 = min(y0, y1), max(y0, y1)
        if x1 - x0 <= 0 or y1 - y0 <= 0:
            raise ValueError(f"{option} {x0:g},{y0:g},{x1:g},{y1:g}: the rectangle has no "
                             "area (give two opposite corners)")
        out.append((x0, y0, x1, y1))
    return tuple(out)


def rect_slices(rect, shape) -> tuple[slice, slice]:
    """The ``(rows, cols)`` slices of ``image`` a rectangle covers (clipped to ``shape``)."""
    x0, y0, x1, y1 = rect
    rows, cols = int(shape[0]), int(shape[1])

    def span(a, b, n):
        i0 = int(math.floor(a + 0.5))
        i1 = max(i0 + 1, int(math.floor(b + 0.5)))
        return slice(min(max(i0, 0), n), min(max(i1, 0), n))

    return span(y0, y1, rows), span(x0, x1, cols)


def check_fits(shape, rects=(), mask=None, *, rect_option: str = "--exclude",
               mask_option: str = "--mask") -> None:
    """``ValueError`` naming the option when a rectangle lies outside an image of
    ``shape`` (reaches more than :data:`EDGE_TOLERANCE_PX` past an edge) or the mask is
    not the image's size."""
    rows, cols = int(shape[0]), int(shape[1])
    t = EDGE_TOLERANCE_PX
    for x0, y0, x1, y1 in rects:
        if x0 < -t or y0 < -t or x1 > cols + t or y1 > rows + t:
            raise ValueError(f"{rect_option} {x0:g},{y0:g},{x1:g},{y1:g} lies outside the "
                             f"{cols}x{rows} px image (x from 0 to {cols}, y from 0 to "
                             f"{rows})")
    if mask is not None:
        m = np.asarray(mask)
        if m.shape[:2] != (rows, cols):
            raise ValueError(f"{mask_option}: the mask is {m.shape[1]}x{m.shape[0]} px, the "
                             f"image {cols}x{rows} px: give a mask of the image's size")


def ignore_mask(shape, rects=(), mask=None) -> np.ndarray | None:
    """The ignored pixels of an image of ``shape`` as a boolean ``(rows, cols)`` array
    (None when nothing is ignored)."""
    rows, cols = int(shape[0]), int(shape[1])
    if not rects and mask is None:
        return None
    out = np.zeros((rows, cols), bool)
    for r in rects:
        out[rect_slices(r, (rows, cols))] = True
    if mask is not None:
        m = np.asarray(mask)
        if m.ndim == 3:
            m = m.any(axis=2)
        out |= m.astype(bool)[:rows, :cols]
    return out if out.any() else None


def mask_to_rects(mask) -> tuple[tuple[float, float, float, float], ...]:
    """The non-zero pixels of a mask as whole-pixel rectangles (the runs of each row, a
    run repeated on the rows below merged into one rectangle): exactly the same pixels."""
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m.any(axis=2)
    m = m.astype(bool)
    open_: dict[tuple[int, int], int] = {}     # (c0, c1) -> first row
    out = []
    for r in range(m.shape[0] + 1):
        runs = set()
        if r < m.shape[0] and m[r].any():
            d = np.diff(np.r_[0, m[r].view(np.int8), 0])
            runs = set(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
        for key in list(open_):
            if key not in runs:
                out.append((float(key[0]), float(open_.pop(key)), float(key[1]), float(r)))
        for key in runs:
            open_.setdefault(key, r)
    return tuple(sorted(out, key=lambda t: (t[1], t[0])))


def read_mask(path, option: str = "--mask") -> np.ndarray:
    """A mask image (PNG or another format OpenCV reads) as a read-only boolean array,
    non-zero = ignored; ``ValueError`` naming ``option`` when it cannot be read. (The
    last few masks read are kept, by path and modification time: every frame of a video
    asks for the same one.)"""
    import os

    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"{option} {path}: cannot read the mask image ({exc.strerror})") \
            from None
    got = _read_mask(str(path), st.st_mtime_ns, st.st_size)
    if got is None:
        raise ValueError(f"{option} {path}: cannot read the mask image (give a PNG whose "
                         "non-zero pixels mark the regions to ignore)")
    return got


@functools.lru_cache(maxsize=4)
def _read_mask(path, mtime_ns, size):
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        return None
    if img.ndim == 3:
        img = img.any(axis=2)
    out = np.asarray(img).astype(bool)
    out.setflags(write=False)
    return out


def fill_columns(img: np.ndarray, ignored: np.ndarray) -> np.ndarray:
    """``img`` with each ignored pixel replaced by the nearest pixel below it in its column
    that is not ignored (above it where none is below; a column ignored throughout is
    left as it is). ``img`` is ``(rows, cols)`` or ``(rows, cols, k)``."""
    ex = np.asarray(ignored, bool)
    touched = ex.any(axis=0)
    if not touched.any():
        return img
    if not touched.all() and ex[:, touched].all(axis=0).sum() == 0:
        # only the columns with ignored pixels change
        out = img.copy()
        j = np.flatnonzero(touched)
        out[:, j] = fill_columns(img[:, j], ex[:, j])
        return out
    rows = ex.shape[0]
    r = np.arange(rows)[:, None]
    below = np.minimum.accumulate(np.where(ex, rows, r)[::-1], axis=0)[::-1]
    above = np.maximum.accumulate(np.where(ex, -1, r), axis=0)
    src = np.where(below < rows, below, above)
    src = np.where(src < 0, r, src)
    cols = np.broadcast_to(np.arange(ex.shape[1])[None, :], ex.shape)
    whole = ex.all(axis=0)
    if whole.any() and not whole.all():
        # a column ignored from top to bottom (a ruler across the cell): the nearest
        # column that is not
        keep = np.flatnonzero(~whole)
        j = np.arange(ex.shape[1])
        k = np.clip(np.searchsorted(keep, j), 1, keep.size - 1) if keep.size > 1 else \
            np.zeros(j.size, int)
        near = keep[k] if keep.size == 1 else np.where(
            np.abs(keep[k - 1] - j) <= np.abs(keep[k] - j), keep[k - 1], keep[k])
        src = np.where(whole[None, :], src[:, near], src)
        cols = np.where(whole[None, :], near[None, :], cols)
    return img[src, cols]
