"""Camera response curves: linear light <-> the values a camera writes.

Blur happens in the optics, in linear light, before the camera applies its tone curve;
edges must therefore be located after undoing the curve. ``response`` is one of
``"linear"``, ``"srgb"``, ``"bt709"`` (the Rec. 709 camera curve of video) or a positive
float gamma (value = linear ** (1/gamma)). The analysis functions also take ``"auto"``
(their default), resolved per image by :func:`resolve`: ``"srgb"`` for 8-bit data, which
ordinary cameras and phones write gamma-encoded, and ``"linear"`` for 16-bit and float
data (raw converters, scientific cameras).
"""

from __future__ import annotations

import numpy as np

NAMES = ("linear", "srgb", "bt709")
# Rec. 709 camera curve, with the constants that make its two pieces meet (the standard
# rounds them to 1.099 and 0.018)
_A709, _B709 = 1.09929682680944, 0.018053968510807
AUTO = "auto"


def _check(response):
    if isinstance(response, str) and response in NAMES:
        return response
    try:
        g = float(response)
    except (TypeError, ValueError):
        raise ValueError(
            f"response must be 'auto', 'linear', 'srgb', 'bt709' or a positive gamma value "
            f"such as 2.2, got {response!r}") from None
    if not g > 0:
        raise ValueError(f"response gamma must be positive, got {response!r}")
    return g


def check(response):
    """``response`` as the analysis takes it (``"auto"`` or a curve); ValueError if not."""
    if isinstance(response, str) and response == AUTO:
        return AUTO
    return _check(response)


def resolve(response, data):
    """The curve to undo for ``data`` (an array or a dtype): ``"auto"`` (or None) is
    ``"srgb"`` for 8-bit values and ``"linear"`` for deeper or float ones; any other
    response is returned as it is (checked)."""
    if response is None or (isinstance(response, str) and response == AUTO):
        dt = data if isinstance(data, np.dtype) else np.asarray(data).dtype
        return "srgb" if dt == np.uint8 else "linear"
    return _check(response)


def encode(linear, response="linear") -> np.ndarray:
    """Linear light in [0, 1] -> camera values in [0, 1]."""
    r = _check(response)
    x = np.asarray(linear)
    x = np.clip(x if x.dtype in (np.float32, np.float64) else x.astype(np.float64), 0.0, 1.0)
    if r == "linear":
        return x
    if r == "srgb":
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    if r == "bt709":
        return np.where(x < _B709, 4.5 * x, _A709 * np.power(x, 0.45) - (_A709 - 1.0))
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
    if r == "bt709":
        return np.where(y < 4.5 * _B709, y / 4.5,
                        np.power((y + _A709 - 1.0) / _A709, 1 / 0.45)).astype(dtype,
                                                                             copy=False)
    return np.power(y, r).astype(dtype, copy=False)


def decode_lut(response="linear", bits=8) -> np.ndarray:
    """Lookup table (float32, 2**bits entries) from integer camera values to linear light."""
    n = 2 ** bits
    return decode(np.arange(n, dtype=np.float64) / (n - 1), response).astype(np.float32)
