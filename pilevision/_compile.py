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

#: a run of this many frames or more compiles :data:`AHEAD_OF_TIME` too: the compiled
#: solver saves more than its compile time there (about 15 s of one core against about
#: 2-3 ms of CPU per frame, 1.3 ms per flank fit)
LONG_RUN_FRAMES = 5000

#: the kernel modules each command runs (a stage's kernels are compiled when it first runs)
COMMAND_MODULES = {
    "calibrate": ("pilevision._numba", "pilevision.calibrate._kernels"),
    "fit": tuple(m for m in KERNEL_MODULES
                 if m not in AHEAD_OF_TIME and m != "pilevision.batch._kernels"),
    "batch": tuple(m for m in KERNEL_MODULES if m not in AHEAD_OF_TIME),
}

def loaded_modules(command: str) -> list[str]:
    """The kernel modules a process running ``command`` loads before its first frame:
    those it compiles (:data:`COMMAND_MODULES`) and those compiled ahead of time that
    numba's cache holds."""
    mods = list(COMMAND_MODULES[command])
    return mods + [m for m in AHEAD_OF_TIME if not uncompiled([m])]


#: about how long each kernel takes to compile (with the kernels it calls, where it is the
#: first to call them), in CPU seconds of one core of a 2-core machine
#: (``benchmarks/bench_compile_kernels.py``): for the notice and the split between
#: compiling processes
KERNEL_S = {
    "pilevision._numba:gauss_solve": 1.0,
    "pilevision._numba:mad": 0.7,
    "pilevision.calibrate._kernels:apply_homography": 0.6,
    "pilevision.calibrate._kernels:segment_angle_spread": 0.4,
    "pilevision.profile._segment_kernels:segment_columns": 2.8,
    "pilevision.profile._segment_kernels:backlight_model": 2.4,
    "pilevision.profile._segment_kernels:line_sums": 0.9,
    "pilevision.profile._segment_kernels:column_scan": 0.8,
    "pilevision.profile._segment_kernels:line_profile_rms": 0.8,
    "pilevision.profile._segment_kernels:otsu_threshold": 0.5,
    "pilevision.profile._kernels:band_surface": 2.3,
    "pilevision.profile._kernels:surface_finish": 1.5,
    "pilevision.profile._kernels:trimmed_line": 0.8,
    "pilevision.profile._kernels:front_band_gather": 0.8,
    "pilevision.profile._kernels:peak_in_window": 0.7,
    "pilevision.profile._kernels:band_gather": 0.6,
    "pilevision.profile._kernels:band_prelude": 0.5,
    "pilevision.profile._kernels:band_edges": 0.5,
    "pilevision.profile._kernels:working_grey8": 0.3,
    "pilevision.profile._kernels:box_nanmean": 0.3,
    "pilevision.profile._kernels:band_end_means": 0.3,
    "pilevision.profile._kernels:running_median7": 0.3,
    "pilevision.fit._kernels:wedge_line": 1.4,
    "pilevision.fit._kernels:lm_trial": 1.1,
    "pilevision.fit._kernels:edge_shift": 1.1,
    "pilevision.fit._kernels:shape_guess": 0.9,
    "pilevision.fit._kernels:shape_irls": 0.8,
    "pilevision.fit._kernels:weigh": 0.4,
    "pilevision.fit._kernels:normal_equations": 0.4,
    "pilevision.fit._kernels:omega_refine": 0.4,
    "pilevision.fit._kernels:omega_array": 0.3,
    "pilevision.fit._kernels:assemble": 0.3,
    "pilevision.fit._kernels:omega_derivatives": 0.2,
    "pilevision.fit._cov_kernels:lagged_meat": 0.8,
    "pilevision.fit._cov_kernels:noise_correlation": 0.3,
    "pilevision.fit._cov_kernels:residual_acf": 0.3,
    "pilevision.batch._kernels:fixed6_rows": 0.6,
    "pilevision.batch._kernels:on_grid6": 0.1,
    "pilevision.fit._solver_kernels:lm_solve": 8.6,
    "pilevision.fit._solver_kernels:sandwich_cov": 5.0,
}

#: what a compiling process adds to its kernels' times, in CPU seconds: its start (numba's
#: import) and what every process compiles again (numba's own overloads, shared callees)
PROCESS_S = 3.0

#: the same per kernel module
COMPILE_S = {m: round(sum(v for k, v in KERNEL_S.items() if k.split(":")[0] == m), 1)
             for m in KERNEL_MODULES}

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


def _cost(name: str) -> float:
    """About how long ``name`` (a kernel module, or one kernel ``"module:kernel"``) takes to
    compile, in seconds of one core."""
    if ":" in name:
        return KERNEL_S.get(name, 0.3)
    return COMPILE_S.get(name, 1.0)


def _groups(names: list[str], jobs: int) -> list[list[str]]:
    """``names`` (kernel modules or kernels) split into at most ``jobs`` groups of about
    equal compile time, each a run of consecutive names in the order of
    :data:`~pilevision._numba.KERNEL_MODULES` (the kernels of a module and the modules that
    share callees stay together: a callee is compiled again in every process whose kernels
    call it)."""
    rank = {m: i for i, m in enumerate(KERNEL_MODULES)}
    order = {k: i for i, k in enumerate(KERNEL_S)}
    names = sorted(names, key=lambda n: (rank.get(n.split(":")[0], len(rank)),
                                         order.get(n, 0), n))
    n_groups = max(1, min(jobs, len(names)))
    left = sum(_cost(n) for n in names)
    groups: list[list[str]] = [[]]
    load = 0.0
    for i, name in enumerate(names):
        target = left / (n_groups - len(groups) + 1)
        c = _cost(name)
        rest = len(names) - i
        if (groups[-1] and len(groups) < n_groups
                and (abs(load + c - target) > abs(load - target)
                     or rest <= n_groups - len(groups))):
            left -= load
            groups.append([])
            load = 0.0
            target = left / (n_groups - len(groups) + 1)
        groups[-1].append(name)
        load += c
    return groups


def _key(module: str, kernel) -> str:
    return f"{module}:{kernel.__name__}"


def uncompiled_kernels(modules: Iterable[str] | None = None) -> list[str]:
    """The kernels (``"module:kernel"``) of ``modules`` (default: all) without machine code
    in numba's cache for this machine."""
    names = set(uncompiled(modules))
    return [_key(mod, k) for mod, k, _ in REGISTRY if mod in names and not _cached(k)]


def warm_kernels(keys: Iterable[str]) -> int:
    """:func:`pilevision._numba.warm` of the kernels ``keys`` (``"module:kernel"``) only.
    Returns the number of kernel signatures loaded."""
    keys = set(keys)
    for name in {k.split(":")[0] for k in keys}:
        importlib.import_module(name)
    n = 0
    for mod, kernel, args in list(REGISTRY):
        if _key(mod, kernel) in keys:
            for a in args():
                kernel(*a)
                n += 1
    return n


def default_jobs() -> int:
    """Processes that compile at once: the CPUs this process may use, at most 4."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:      # pragma: no cover (macOS, Windows)
        n = os.cpu_count() or 1
    return max(1, min(n, 4))


def compile_estimate_s(modules: Iterable[str], jobs: int | None = None) -> int:
    """About how many seconds compiling ``modules`` (kernel modules or kernels) takes in
    ``jobs`` processes (rounded up to 5 s)."""
    groups = _groups(list(modules), jobs or default_jobs())
    s = max((PROCESS_S + sum(_cost(m) for m in g) for g in groups), default=0.0)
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
    kernels of about equal compile time (:data:`KERNEL_S`); this process loads nothing
    (each stage loads its kernels from the cache when it runs). ``tick`` is called about
    twice a second while they work (a progress bar's refresh). Returns the modules
    compiled.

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
    kernels = uncompiled_kernels(todo)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    code = "import sys; from pilevision._compile import warm_kernels; warm_kernels(sys.argv[1:])"
    # (in the package's own folder: ``-c`` puts the working folder first on sys.path, and
    # a source checkout there is another package than the one installed)
    procs = [subprocess.Popen([sys.executable, "-c", code, *g], env=env, cwd=root,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for g in _groups(kernels, jobs or default_jobs())]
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


def prepare(command: str, bar=None, frames: int | None = None) -> list[str]:
    """Before ``command`` (a key of :data:`COMMAND_MODULES`) runs its first frame: when
    some of its kernels are not compiled for this machine, say so once on stderr (with
    ``bar``, a tqdm bar: in its description too) and compile them in parallel
    (:func:`compile_kernels`). A run of at least :data:`LONG_RUN_FRAMES` ``frames``
    compiles the modules compiled ahead of time too (the fit's solver pays for itself
    there). Returns the modules compiled (none: nothing said)."""
    import sys

    modules = COMMAND_MODULES[command]
    if frames is not None and frames >= LONG_RUN_FRAMES:
        modules = (*modules, *AHEAD_OF_TIME)
    todo = uncompiled(modules)
    if not todo:
        return []
    msg = "pilevision: " + NOTICE.format(s=compile_estimate_s(uncompiled_kernels(todo)))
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
