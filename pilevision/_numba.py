"""The compiled kernels' shared ground: the jit decorator, the registry of kernels with
their warm-up arguments, the engine switch, and the few primitives every stage uses.

Each stage keeps its compiled loops beside it, in its own ``_kernels.py``
(:mod:`pilevision.calibrate._kernels`, :mod:`pilevision.profile._kernels`,
:mod:`pilevision.fit._kernels`, :mod:`pilevision.fit._cov_kernels`,
:mod:`pilevision.batch._kernels`; the fit's solver compiled whole,
:mod:`pilevision.fit._solver_kernels`, only ahead of time). numba caches machine code per
source file (``cache=True``, keyed on the file's time stamp and size), so an edit to one stage's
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
    "pilevision.fit._solver_kernels",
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
