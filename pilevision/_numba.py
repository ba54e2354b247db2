"""The compiled kernels' shared ground: the jit decorator, the registry of kernels with
their warm-up arguments, the engine switch, and the few primitives every stage uses.

Each stage keeps its compiled loops beside it, in its own ``_kernels.py``
(:mod:`pilevision.calibrate._kernels`, :mod:`pilevision.profile._kernels`,
:mod:`pilevision.fit._kernels`, :mod:`pilevision.fit._cov_kernels`,
:mod:`pilevision.batch._kernels`). numba caches machine code per source file
(``cache=True``, keyed on the file's time stamp and size), so an edit to one stage's
kernels recompiles that stage's only. A kernel compiled into another (a callee) is not part
of the caller's cache key: after editing a primitive of this module, clear the cache
(``pilevision compile --force``) so that the stages' kernels are compiled against it again.

The kernels do in one call what took a dozen numpy operations each on a few hundred to a
few thousand values, where numpy's per-call overhead dominated; they are the only
implementation of what they compute. ``error_model="numpy"``: a division by zero gives inf
or NaN, as numpy's does, instead of raising.

Engine: ``PILEVISION_ENGINE=python`` (or ``NUMBA_DISABLE_JIT=1``) runs every kernel as
plain Python, with no compilation (slow per frame; for debugging and for machines where
numba cannot compile).
"""

from __future__ import annotations

import importlib
import math
import os
from collections.abc import Callable, Iterable

import numpy as np
from numba import njit

ENGINES = ("numba", "python")

#: the modules that hold compiled kernels, one per stage
KERNEL_MODULES = (
    "pilevision._numba",
    "pilevision.calibrate._kernels",
    "pilevision.profile._segment_kernels",
    "pilevision.profile._kernels",
    "pilevision.fit._kernels",
    "pilevision.fit._cov_kernels",
    "pilevision.batch._kernels",
)

#: (module, kernel, warm-up) for every kernel declared with ``warm=``
REGISTRY: list[tuple[str, Callable, Callable[[], Iterable[tuple]]]] = []


def engine() -> str:
    """The kernels' engine for this process: ``"numba"`` (compiled, the default) or
    ``"python"`` (``PILEVISION_ENGINE=python``)."""
    name = os.environ.get("PILEVISION_ENGINE", "numba").strip().lower() or "numba"
    if name not in ENGINES:
        raise ValueError(f"PILEVISION_ENGINE={name!r}: expected one of {', '.join(ENGINES)}")
    return name


_PYTHON = engine() == "python"


def jit(fn=None, *, warm: Callable[[], Iterable[tuple]] | None = None, inner: bool = False,
        **options):
    """Compile ``fn`` with numba (cached on disk, ``error_model="numpy"``), or leave it plain
    Python under the python engine. ``warm`` returns the argument tuples :func:`warm` calls
    the kernel with, one per type signature the stages pass (a kernel called only from other
    kernels needs none). ``inner``: called only from other kernels, never from Python, so
    compiled without the wrapper that converts Python objects (a third of the compile time
    of a kernel that takes named tuples); called from Python, such a kernel crashes the
    process (its plain-Python version is ``kernel.py_func``)."""
    if inner:
        options = dict(options, no_cpython_wrapper=True, no_cfunc_wrapper=True)

    def wrap(f):
        k = f if _PYTHON else njit(cache=True, error_model="numpy", **options)(f)
        if warm is not None:
            REGISTRY.append((f.__module__, k, warm))
        return k
    return wrap(fn) if fn is not None else wrap


def readonly(a: np.ndarray) -> np.ndarray:
    """``a`` made read-only (cached geometry and a Calibration's matrices are: a separate
    type signature for numba)."""
    a.setflags(write=False)
    return a


#: the kernel modules each command runs (a stage's kernels are compiled when it first runs)
COMMAND_MODULES = {
    "calibrate": ("pilevision._numba", "pilevision.calibrate._kernels"),
    "fit": KERNEL_MODULES[:-1],
    "batch": KERNEL_MODULES,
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
    procs = [subprocess.Popen([sys.executable, "-c", code, *g], env=env,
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


def warm(modules: Iterable[str] | None = None) -> int:
    """Load (compile first, on a new install or after an edit) the kernels of ``modules``
    (default: every stage's) for the argument types the stages pass, so that processes
    forked after this start at full speed. Returns the number of kernel signatures loaded."""
    names = tuple(KERNEL_MODULES if modules is None else modules)
    for name in names:
        importlib.import_module(name)
    n = 0
    for mod, kernel, args in list(REGISTRY):
        if mod in names:
            for a in args():
                kernel(*a)
                n += 1
    return n


# ----------------------------------------------------------------------------- linear algebra
@jit(warm=lambda: [(np.eye(2), np.ones(2), 0.0)])
def gauss_solve(A, b, damping):
    """Solve ``(A + damping diag(A)) x = b`` (k <= 16 or so) by Gaussian elimination with
    partial pivoting. Returns ``(ok, x)``; not ok when singular or not finite."""
    k = b.size
    M = np.empty((k, k + 1))
    for i in range(k):
        for j in range(k):
            M[i, j] = A[i, j]
        M[i, k] = b[i]
        if damping != 0.0:
            M[i, i] += damping * (M[i, i] + 1e-300)
    for c in range(k):
        piv, best = c, abs(M[c, c])
        for r in range(c + 1, k):
            v = abs(M[r, c])
            if v > best:
                piv, best = r, v
        if best == 0.0 or not math.isfinite(best):
            return False, np.zeros(k)
        if piv != c:
            for j in range(k + 1):
                tmp = M[c, j]
                M[c, j] = M[piv, j]
                M[piv, j] = tmp
        for r in range(c + 1, k):
            f = M[r, c] / M[c, c]
            if f != 0.0:
                for j in range(c, k + 1):
                    M[r, j] -= f * M[c, j]
    x = np.zeros(k)
    for i in range(k - 1, -1, -1):
        acc = M[i, k]
        for j in range(i + 1, k):
            acc -= M[i, j] * x[j]
        x[i] = acc / M[i, i]
        if not math.isfinite(x[i]):
            return False, x
    return True, x


@jit(inner=True)
def _select(a, k):
    """The k-th smallest value of ``a`` (reordered in place): Hoare's quickselect with a
    median-of-three pivot. (numba's np.median and np.sort take seconds to compile.)"""
    lo, hi = 0, a.size - 1
    while hi > lo:
        mid = (lo + hi) // 2
        if a[mid] < a[lo]:
            a[mid], a[lo] = a[lo], a[mid]
        if a[hi] < a[lo]:
            a[hi], a[lo] = a[lo], a[hi]
        if a[hi] < a[mid]:
            a[hi], a[mid] = a[mid], a[hi]
        pivot = a[mid]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return a[k]


@jit
def _median(v):
    """Median of ``v`` (a copy is reordered; NaN if empty). ``v`` must hold no NaN (the
    result would be arbitrary): the callers pass finite values."""
    n = v.size
    if n == 0:
        return math.nan
    a = v.copy()
    upper = _select(a, n // 2)
    if n % 2:
        return upper
    return 0.5 * (upper + _select(a[:n // 2], n // 2 - 1))


@jit(warm=lambda: [(np.linspace(1.0, 2.0, 8),)])
def mad(v):
    """Median absolute deviation from the median of the finite values ``v`` (unscaled)."""
    m = _median(v)
    return _median(np.abs(v - m))
