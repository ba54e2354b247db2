"""Lazy attributes of a package (PEP 562): ``import pilevision`` (or a stage's subpackage)
loads none of its submodules, so a command pays only for the stages it runs (matplotlib
only for figures, dask only for dask, PyAV only for video, scipy's pieces where used)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable


def attributes(package: str, names: dict[str, str]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package``: each name of ``names`` imported on first
    access from the submodule it maps to (relative, e.g. ``".flank"``), then kept in the
    package's namespace; a submodule's name imports it."""
    def __getattr__(name: str):
        if name in names:
            value = getattr(importlib.import_module(names[name], package), name)
        else:
            try:
                value = importlib.import_module(f"{package}.{name}")
            except ModuleNotFoundError as exc:
                if exc.name != f"{package}.{name}":
                    raise
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(names) | set(vars(sys.modules[package])))
    return __getattr__, __dir__
