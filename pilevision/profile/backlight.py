"""The backlight model: a smooth tensor-product polynomial fitted to the lit pixels inside
the cell, which the segmentation divides the image by (so that gradients and vignetting do
not move its threshold), and how banded the lit cell is along its rows (a PWM-dimmed LED
panel filmed with a rolling shutter, which no smooth model follows).

Arrays are the working image (see :mod:`pilevision.profile.segment`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ._segment_kernels import backlight_model, line_profile_rms, line_sums

#: flagged above this rms (relative) of the lit cell's row means about a smooth trend:
#: bands of 5-10 % (a PWM-dimmed LED panel filmed with a rolling shutter) put v 2-5 % low,
#: which the smooth backlight model cannot follow
BANDS_RMS = 0.01
#: ... and above this many times the rms of its column means
BANDS_OVER_COLUMNS = 1.5


@functools.lru_cache(maxsize=32)
def _poly_basis(n, deg):
    t = np.linspace(-1.0, 1.0, n)
    b = np.stack([t ** k for k in range(deg + 1)], axis=1).astype(np.float32)
    b.setflags(write=False)
    return b


@functools.lru_cache(maxsize=32)
def _block_basis(rows, cols, block, deg):
    """Powers ``(py, px)`` of the block centres' [-1, 1] coordinates on the full working
    grid (the basis of :func:`_fit_backlight`'s normal equations)."""
    ty = ((np.arange(rows // block) + 0.5) * block - 0.5) / max(rows - 1, 1) * 2 - 1
    tx = ((np.arange(cols // block) + 0.5) * block - 0.5) / max(cols - 1, 1) * 2 - 1
    py = np.stack([ty ** k for k in range(deg + 1)], axis=1)
    px = np.stack([tx ** k for k in range(deg + 1)], axis=1)
    for a in (py, px):
        a.setflags(write=False)
    return py, px


def _fit_backlight(img, use, deg=3, block=5, *, lit_above=-math.inf, lo=-math.inf,
                   hi=math.inf, with_norm=False):
    """Tensor-product polynomial fit of ``img`` over pixels ``use``; returns the model.

    The fit runs on ``block x block`` means of the used pixels (blocks at least 80 %
    used), which is as good for a smooth illumination and many times faster; the normal
    equations, their solution and the model are one compiled pass
    (:func:`pilevision.profile._segment_kernels.backlight_model`). Pixels of ``use`` no
    brighter than ``lit_above`` are left out too; the model is clipped to ``[lo, hi]``.
    None when too few blocks are used or the system is singular; with ``with_norm``,
    ``(model, img / model)``.
    """
    rows, cols = img.shape
    rb, cb = rows // block, cols // block
    if rb < deg + 1 or cb < deg + 1:
        block, rb, cb = 1, rows, cols
    py, px = _block_basis(rows, cols, block, deg)
    status, bl, norm = backlight_model(
        np.ascontiguousarray(img, dtype=np.float32), np.ascontiguousarray(use, dtype=bool),
        float(lit_above), float(lo), float(hi), int(block), py, px,
        _poly_basis(rows, deg), _poly_basis(cols, deg))
    if status:
        return None
    return (bl, norm) if with_norm else bl


def _profile_rms(norm, lit, axis, min_px=20):
    """Relative rms, about a quadratic trend, of the means of ``norm`` (the image over its
    smooth backlight model) over the ``lit`` pixels of each row (``axis=1``) or column
    (``axis=0``) with at least ``min_px`` of them (0 with fewer than 8 such lines;
    :func:`pilevision.profile._segment_kernels.line_profile_rms`)."""
    s, n = line_sums(np.ascontiguousarray(norm, dtype=np.float32),
                     np.ascontiguousarray(lit, dtype=bool), int(axis))
    return line_profile_rms(s, n, int(min_px))


def _row_bands(norm, lit):
    """How banded the lit cell is along its rows: the rms of its row means about a smooth
    trend (:func:`_profile_rms`); above :data:`BANDS_RMS` only when it also exceeds
    ``BANDS_OVER_COLUMNS`` times that of its column means (what a smooth model leaves of
    a strong vignetting, and the noise, shows in both), else 0."""
    rows = _profile_rms(norm, lit, 1)
    if not rows > BANDS_RMS:      # (the common case: the columns need no look)
        return rows
    return rows if rows > BANDS_OVER_COLUMNS * _profile_rms(norm, lit, 0) else 0.0
