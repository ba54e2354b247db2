"""Formatting of values with uncertainties for people (tables, figure titles)."""

from __future__ import annotations

import math


def pm(value, err, nd: int = 2, unit: str = "", fixed: bool = False) -> str:
    """``value ± err unit`` with the error to 2 significant digits (at least ``nd``
    decimals); ``(fixed)`` for a fixed parameter, ``± n/a`` for a missing uncertainty."""
    if value is None or not math.isfinite(value):
        return f"n/a {unit}".strip()
    if fixed:
        return f"{value:.{nd}f} {unit} (fixed)".replace("  ", " ").strip()
    if err is None or not math.isfinite(err):
        return f"{value:.{nd}f} ± n/a {unit}".strip()
    if err > 0:
        nd = max(nd, min(6, 1 - int(math.floor(math.log10(err)))))
    return f"{value:.{nd}f} ± {err:.{nd}f} {unit}".strip()
