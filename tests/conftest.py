"""Shared test set-up: markers, and the compiled kernels loaded once per session.

Markers: ``slow`` (process-level runs and large renders; ``-m "not slow"`` for a quick
loop), ``video`` (encodes or decodes video files), ``dask`` (starts a Dask cluster).
Helpers that several modules import (tiny videos, image folders, renders through a lens)
live in ``support.py`` beside this file.
"""

from __future__ import annotations

import pytest


def pytest_configure(config):
    for name, what in (("slow", "process-level runs and large renders"),
                       ("video", "encodes or decodes video files"),
                       ("dask", "starts a Dask cluster")):
        config.addinivalue_line("markers", f"{name}: {what}")


@pytest.fixture(scope="session", autouse=True)
def _kernels_loaded():
    """Every stage's kernels compiled (on a fresh install or after an edit; in parallel
    processes) before the first test, so that no test's timing includes the compilation;
    each test's process loads the kernels it uses from the cache."""
    from pilevision._compile import compile_kernels

    compile_kernels()
