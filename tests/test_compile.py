"""The compile step: which kernels are missing, the notice, the split between processes
and ``pilevision compile``."""

from __future__ import annotations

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
    todo = ["pilevision.fit._kernels"]
    monkeypatch.setattr(_compile, "uncompiled", lambda modules=None: list(todo))
    monkeypatch.setattr(_compile, "compile_kernels", lambda m, **kw: list(m))
    assert _compile.prepare("fit") == todo
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pilevision: compiling pilevision's kernels for this machine, once: "
                   f"about {_compile.compile_estimate_s(todo)} s"]


@pytest.mark.parametrize("argv", [["compile"], ["compile", "--jobs", "1"]])
def test_compile_command_when_compiled(argv, capsys):
    assert main(argv) == 0
    assert "compiled for this machine already" in capsys.readouterr().err


def test_compile_command_bad_jobs(capsys):
    assert main(["compile", "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err
