"""A command's start-up (pilevision._startup): BLAS loaded alone, the collector held."""

import gc
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pilevision import _startup

ROOT = Path(__file__).resolve().parents[1]


def test_settle_without_hold_changes_nothing():
    before = gc.get_threshold(), gc.get_freeze_count()
    _startup.settle_gc()
    assert (gc.get_threshold(), gc.get_freeze_count()) == before


def test_hold_then_settle_restores_thresholds_and_freezes():
    saved = gc.get_threshold()
    try:
        _startup.hold_gc()
        assert gc.get_threshold()[0] == _startup.START_THRESHOLD
        _startup.hold_gc()                     # (a second hold keeps the first's values)
        keep = [[] for _ in range(10)]         # objects made meanwhile: frozen
        _startup.settle_gc()
        assert gc.get_threshold() == saved
        assert gc.get_freeze_count() >= len(keep)
    finally:
        gc.unfreeze()
        gc.set_threshold(*saved)


CHECK = r"""
import json, sys
import numpy as np
from pilevision import _startup
ok = _startup.preload_blas()
loaded_alone = "scipy.linalg" not in sys.modules
from numba import njit

@njit(cache=False)
def dot(a):
    return np.dot(a, a)

d = float(dot(np.arange(3.0)))          # numba's BLAS check and BLAS itself
import scipy.linalg
from scipy.linalg import cython_blas
print(json.dumps({"ok": ok, "alone": loaded_alone, "dot": d,
                  "attr": scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"],
                  "same": cython_blas is scipy.linalg.cython_blas,
                  "eig": scipy.linalg.eigvalsh(np.diag([2.0, 1.0])).tolist(),
                  "again": _startup.preload_blas()}))
"""


@pytest.mark.slow
def test_preload_blas_is_the_module_numba_and_scipy_use():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True,
                       text=True, check=True)
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res == {"ok": True, "alone": True, "dot": 5.0, "attr": True, "same": True,
                   "eig": [1.0, 2.0], "again": True}


def test_a_backlit_fit_loads_no_heavy_module_it_does_not_need():
    """A backlit photograph through the whole pipeline (as ``pilevision fit``) imports
    none of matplotlib, pandas, dask, scipy.signal, scipy.ndimage, scipy.stats (each costs
    0.1-0.6 s of start-up)."""
    code = (
        "import sys, json\n"
        "from pilevision.pipeline import analyze_image\n"
        f"r = analyze_image({str(ROOT / 'data' / 'samples' / 'sugar.jpg')!r}, material='sugar')\n"
        "heavy = ['matplotlib', 'pandas', 'dask', 'scipy.signal', 'scipy.ndimage',"
        " 'scipy.stats']\n"
        "print(json.dumps({'ok': bool(r.ok), 'loaded': [m for m in heavy if m in sys.modules]}))\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True, cwd=ROOT)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["ok"]
    assert got["loaded"] == []
