"""The one JSON policy: strict JSON, NaN and infinities written as null.

Strict parsers (JavaScript's, jq, most languages' defaults) refuse ``NaN`` and
``Infinity``, which Python's ``json`` writes by default. Every JSON file and line pilevision
writes goes through :func:`dumps` (or :func:`json_clean` and ``allow_nan=False``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import numpy as np

__all__ = ["dumps", "json_clean"]


def json_clean(x, default: Callable | None = None):
    """``x`` with every value JSON can hold exactly: NaN/inf -> None, numpy scalars ->
    Python numbers, tuples -> lists.

    Other objects go through ``default`` (which returns something JSON can hold, as
    ``json.dumps``'s ``default`` does), else ``str``.
    """
    if isinstance(x, dict):
        return {str(k): json_clean(v, default) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_clean(v, default) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (str, type(None))):
        return x
    if default is not None:
        y = default(x)
        if y is not x:
            return json_clean(y, default)
    return str(x)


def dumps(obj, *, default: Callable | None = None, **kw) -> str:
    """``json.dumps`` of :func:`json_clean` (``obj``) with ``allow_nan=False``: strict
    JSON (``kw``: ``indent`` and the like)."""
    return json.dumps(json_clean(obj, default), allow_nan=False, **kw)
