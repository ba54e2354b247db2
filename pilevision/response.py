"""Camera response curves: linear light <-> the values a camera writes.

Blur happens in the optics, in linear light, before the camera applies its tone curve;
edges must therefore be located after undoing the curve. ``response`` is one of
``"linear"``, ``"srgb"`` or a positive float gamma (value = linear ** (1/gamma)).
"""

from __future__ import annotations

import numpy as np


def _check(response):
    if response in ("linear", "srgb"):
        return response
    try:
        g = float(response)
    except (TypeError, ValueError):
        raise ValueError(
            f"response must be 'linear', 'srgb' or a positive gamma value, got {response!r}"
        ) from None
    if not g > 0:
        raise ValueError(f"response gamma must be positive, got {response!r}")
    return g


def encode(linear, response="linear") -> np.ndarray:
    """Linear light in [0, 1] -> camera values in [0, 1]."""
    r = _check(response)
    x = np.asarray(linear)
    x = np.clip(x if x.dtype in (np.float32, np.float64) else x.astype(np.float64), 0.0, 1.0)
    if r == "linear":
        return x
    if r == "srgb":
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.power(x, 1.0 / r)


def decode(values, response="linear", dtype=np.float32) -> np.ndarray:
    """Camera values in [0, 1] -> linear light in [0, 1]."""
    r = _check(response)
    y = np.clip(np.asarray(values, dtype=dtype), 0.0, 1.0)
    if r == "linear":
        return y
    if r == "srgb":
        return np.where(y <= 0.04045, y / 12.92,
                        np.power((y + 0.055) / 1.055, 2.4)).astype(dtype, copy=False)
    return np.power(y, r).astype(dtype, copy=False)


def decode_lut(response="linear", bits=8) -> np.ndarray:
    """Lookup table (float32, 2**bits entries) from integer camera values to linear light."""
    n = 2 ** bits
    return decode(np.arange(n, dtype=np.float64) / (n - 1), response).astype(np.float32)
