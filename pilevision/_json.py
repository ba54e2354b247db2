"""Strict-JSON values: NaN/inf -> None, numpy scalars -> Python, tuples -> lists."""

from __future__ import annotations

import math

import numpy as np


def json_clean(x):
    """``x`` with every value JSON can hold exactly (others as ``str``)."""
    if isinstance(x, dict):
        return {str(k): json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (str, type(None))):
        return x
    return str(x)
