"""The compile step: which kernels are missing, the notice, the split between processes
and ``pilevision compile``."""

from __future__ import annotations

import importlib

import pytest

from pilevision import _compile, _numba
from pilevision.cli.app import main


def test_groups_balance_and_cover():
    mods = list(_numba.KERNEL_MODULES)
    groups = _compile._groups(mods, 2)
    assert sorted(m for g in groups for m in g) == sorted(mods)
    loads = [sum(_compile.COMPILE_S[m] for m in g) for g in groups]
    biggest = max(_compile.COMPILE_S.values())
    assert max(loads) - min(loads) <= biggest
    assert _compile._groups(mods[:1], 4) == [mods[:1]]


def test_estimate_rounds_up_to_5_s():
    one = _compile.compile_estimate_s(["pilevision.batch._kernels"], 1)
    assert one == 5
    serial = _compile.compile_estimate_s(_numba.KERNEL_MODULES, 1)
    assert serial >= sum(_compile.COMPILE_S.values())
    assert _compile.compile_estimate_s(_numba.KERNEL_MODULES, 2) < serial


def test_cached_kernels_need_nothing():
    # the session fixture compiled everything: nothing is said, nothing compiled
    assert _compile.uncompiled() == []
    assert _compile.prepare("fit") == []


def test_prepare_says_so_once(monkeypatch, capsys):
    monkeypatch.setattr(_compile, "_cached", lambda kernel: False)     # a new install
    monkeypatch.setattr(_compile, "compile_kernels", lambda m, **kw: list(m))
    todo = list(_compile.COMMAND_MODULES["fit"])
    assert _compile.prepare("fit") == todo
    kernels = _compile.uncompiled_kernels(todo)
    assert "pilevision.fit._kernels:wedge_line" in kernels
    assert not any(k.startswith(_compile.AHEAD_OF_TIME) for k in kernels)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pilevision: compiling pilevision's kernels for this machine, once: "
                   f"about {_compile.compile_estimate_s(kernels)} s"]


def test_kernel_groups_balance():
    """The compiling processes each take kernels of about equal compile time: the fit's
    kernels split in two within the slowest kernel of each other."""
    kernels = [k for k in _compile.KERNEL_S
               if k.split(":")[0] in _compile.COMMAND_MODULES["fit"]]
    groups = _compile._groups(kernels, 2)
    assert sorted(k for g in groups for k in g) == sorted(kernels)
    loads = [sum(_compile.KERNEL_S[k] for k in g) for g in groups]
    assert max(loads) - min(loads) <= max(_compile.KERNEL_S[k] for k in kernels)


def test_every_kernel_has_a_compile_time():
    for mod in _numba.KERNEL_MODULES:
        importlib.import_module(mod)
    keys = {_compile._key(m, k) for m, k, _ in _numba.REGISTRY}
    assert keys == set(_compile.KERNEL_S)


@pytest.mark.parametrize("argv", [["compile"], ["compile", "--jobs", "1"]])
def test_compile_command_when_compiled(argv, capsys):
    assert main(argv) == 0
    assert "compiled for this machine already" in capsys.readouterr().err


def test_compile_command_bad_jobs(capsys):
    assert main(["compile", "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err


def test_the_solver_is_compiled_ahead_of_time_or_for_long_runs(monkeypatch):
    """A new install: the commands compile the fit's solver only for a long run; the
    fork server loads it only when it is cached."""
    monkeypatch.setattr(_compile, "_cached", lambda kernel: False)
    monkeypatch.setattr(_compile, "compile_kernels", lambda m, **kw: list(m))
    solver = _compile.AHEAD_OF_TIME[0]
    assert solver not in _compile.prepare("fit")
    assert solver not in _compile.prepare("batch", frames=36)
    assert solver not in _compile.loaded_modules("batch")
    assert solver in _compile.prepare("batch", frames=_compile.LONG_RUN_FRAMES)
    monkeypatch.setattr(_compile, "_cached", lambda kernel: True)
    assert solver in _compile.loaded_modules("batch")
