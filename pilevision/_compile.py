"""Compiling the kernels before a command needs them: which are missing from numba's cache
for this machine, the one-line notice, and the compilation in parallel processes (each
warming a group of kernel modules, :func:`pilevision._numba.warm`).

Apart from :mod:`pilevision._numba` so that an edit here does not invalidate the cached
machine code of the primitives there (numba keys its cache on the source file).
"""

from __future__ import annotations

import importlib
import math
import os
from collections.abc import Callable, Iterable

from ._numba import _PYTHON, KERNEL_MODULES, REGISTRY

#: the modules compiled only ahead of time (``pilevision compile``): the fit's solver
#: compiled whole, which the fit runs when it is in the cache and otherwise replaces by
#: its Python loop over the small kernels, to the bit (:func:`pilevision.fit._lsq.solver_engine`)
AHEAD_OF_TIME = ("pilevision.fit._solver_kernels",)

#: the kernel modules each command runs (a stage's kernels are compiled when it first runs)
COMMAND_MODULES = {
    "calibrate": ("pilevision._numba", "pilevision.calibrate._kernels"),
    "fit": tuple(m for m in KERNEL_MODULES
                 if m not in AHEAD_OF_TIME and m != "pilevision.batch._kernels"),
    "batch": tuple(m for m in KERNEL_MODULES if m not in AHEAD_OF_TIME),
}

#: about how long each module's kernels take to compile, in seconds of one core of a
#: 2-core machine (``benchmarks/bench_compile.py``): for the notice and the split between
#: compiling processes
COMPILE_S = {
    "pilevision._numba": 2.0,
    "pilevision.calibrate._kernels": 1.0,
    "pilevision.profile._segment_kernels": 9.5,
    "pilevision.profile._kernels": 8.0,
    "pilevision.fit._kernels": 18.5,
    "pilevision.fit._cov_kernels": 5.5,
    "pilevision.batch._kernels": 0.6,
    "pilevision.fit._solver_kernels": 20.0,
}

NOTICE = "compiling pilevision's kernels for this machine, once: about {s} s"


def _cached(kernel) -> bool:
    """Whether numba's cache holds machine code of ``kernel`` for this machine (True when
    that cannot be told: then nothing is said and the kernel compiles on its first call)."""
    try:
        from numba.core.registry import cpu_target

        magic = cpu_target.target_context.codegen().magic_tuple()
        return any(key[1] == magic for key in kernel._cache._cache_file._load_index())
    except Exception:     # pragma: no cover (numba's cache internals moved)
        return True


def uncompiled(modules: Iterable[str] | None = None) -> list[str]:
    """The kernel modules among ``modules`` (default: all) with a kernel that has no
    machine code in numba's cache for this machine (none under the python engine)."""
    names = tuple(KERNEL_MODULES if modules is None else modules)
    if _PYTHON:
        return []
    for name in names:
        importlib.import_module(name)
    return [name for name in names
            if not all(_cached(k) for mod, k, _ in REGISTRY if mod == name)]


def _groups(modules: list[str], jobs: int) -> list[list[str]]:
    """``modules`` split into at most ``jobs`` groups of about equal compile time."""
    groups: list[list[str]] = [[] for _ in range(max(1, min(jobs, len(modules))))]
    load = [0.0] * len(groups)
    for name in sorted(modules, key=lambda m: -COMPILE_S.get(m, 1.0)):
        i = load.index(min(load))
        groups[i].append(name)
        load[i] += COMPILE_S.get(name, 1.0)
    return groups


def default_jobs() -> int:
    """Processes that compile at once: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:      # pragma: no cover (macOS, Windows)
        n = os.cpu_count() or 1
    return max(1, min(n, 4))


def compile_estimate_s(modules: Iterable[str], jobs: int | None = None) -> int:
    """About how many seconds compiling ``modules`` takes in ``jobs`` processes (rounded
    up to 5 s)."""
    groups = _groups(list(modules), jobs or default_jobs())
    s = max((sum(COMPILE_S.get(m, 1.0) for m in g) for g in groups), default=0.0)
    return int(5 * math.ceil(s / 5))


def clear_cache(modules: Iterable[str] | None = None) -> int:
    """Delete numba's cached machine code of ``modules`` (default: all); returns the
    number of files deleted."""
    n = 0
    for name in tuple(KERNEL_MODULES if modules is None else modules):
        mod = importlib.import_module(name)
        kernels = [k for m, k, _ in REGISTRY if m == name]
        if _PYTHON or not kernels:
            continue
        stem = os.path.splitext(os.path.basename(mod.__file__))[0]
        folder = kernels[0]._cache._cache_path
        for f in os.listdir(folder) if os.path.isdir(folder) else ():
            if f.startswith(stem + ".") and f.endswith((".nbi", ".nbc")):
                os.remove(os.path.join(folder, f))
                n += 1
    return n


def compile_kernels(modules: Iterable[str] | None = None, *, jobs: int | None = None,
                    tick: Callable[[], None] | None = None) -> list[str]:
    """Compile the kernels of ``modules`` (default: all) that numba's cache lacks, in
    ``jobs`` processes at once (default :func:`default_jobs`), each warming a group of
    modules; this process loads nothing (each stage loads its kernels from the cache when
    it runs). ``tick`` is called about twice a second while they work (a progress bar's
    refresh). Returns the modules compiled.

    Raises
    ------
    RuntimeError
        A compiling process failed (its stderr's last line).
    """
    import subprocess
    import sys
    import time

    todo = uncompiled(modules)
    if not todo:
        return []
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    code = "import sys; from pilevision._numba import warm; warm(sys.argv[1:])"
    # (in the package's own folder: ``-c`` puts the working folder first on sys.path, and
    # a source checkout there is another package than the one installed)
    procs = [subprocess.Popen([sys.executable, "-c", code, *g], env=env, cwd=root,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for g in _groups(todo, jobs or default_jobs())]
    while any(p.poll() is None for p in procs):
        if tick is not None:
            tick()
        time.sleep(0.5)
    for p in procs:
        err = p.stderr.read().strip()
        p.stderr.close()
        if p.returncode:
            last = err.splitlines()[-1] if err else f"exit code {p.returncode}"
            raise RuntimeError(f"compiling pilevision's kernels failed: {last}")
    return todo


def prepare(command: str, bar=None) -> list[str]:
    """Before ``command`` (a key of :data:`COMMAND_MODULES`) runs its first frame: when
    some of its kernels are not compiled for this machine, say so once on stderr (with
    ``bar``, a tqdm bar: in its description too) and compile them in parallel
    (:func:`compile_kernels`). Returns the modules compiled (none: nothing said)."""
    import sys

    todo = uncompiled(COMMAND_MODULES[command])
    if not todo:
        return []
    msg = "pilevision: " + NOTICE.format(s=compile_estimate_s(todo))
    if bar is None or getattr(bar, "disable", True):
        print(msg, file=sys.stderr, flush=True)
        return compile_kernels(todo)
    desc = bar.desc
    bar.write(msg, file=sys.stderr)
    bar.set_description_str(f"{desc}: compiling kernels (once)")
    try:
        return compile_kernels(todo, tick=bar.refresh)
    finally:
        bar.set_description_str(desc)
