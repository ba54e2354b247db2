"""Imported by the process executor's fork server before it forks the workers: the
per-frame stages and their compiled kernels are loaded there once, not in every worker
(the fit's solver compiled whole only when it is cached: it is compiled ahead of time);
so is PyAV (about 0.1 s to import), which a worker decoding video segments needs at once.

The collector is held while they load and the objects they made are frozen after
(:mod:`pilevision._startup`): the workers forked then share them untouched. Kernels that
are not compiled yet are left alone (the run's own process compiles them, in parallel,
while this loads: a worker then loads them from the cache when it first runs one).
"""

import os

from .batch._server import parent_gone, quiet_child

quiet_child()            # (first: Ctrl-C is the main process's to handle; dies with it)
if parent_gone():
    os._exit(0)

from ._startup import hold_gc, preload_blas, settle_gc  # noqa: E402

hold_gc()
preload_blas()

from . import pipeline  # noqa: E402, F401
from ._compile import loaded_modules, uncompiled  # noqa: E402
from ._numba import warm  # noqa: E402
from .batch import tasks  # noqa: E402, F401

try:
    import av  # noqa: F401
    import av.logging  # noqa: F401
except ImportError:          # pragma: no cover (a base dependency; OpenCV reads without it)
    pass

_modules = loaded_modules("batch")
if not uncompiled(_modules):
    warm(_modules)
settle_gc()
