"""Imported by the process executor's fork server before it forks the workers: the
per-frame stages and their compiled kernels are loaded there once, not in every worker;
so is PyAV (about 0.1 s to import), which a worker decoding video segments needs at once.
The collector is held while they load and the objects they made are frozen after
(:mod:`pilevision._startup`): the workers forked then share them untouched."""

from ._startup import hold_gc, preload_blas, settle_gc

hold_gc()

from .batch.tasks import quiet_child  # noqa: E402

quiet_child()            # (in the fork server: Ctrl-C is the main process's to handle)

preload_blas()

from . import pipeline  # noqa: E402, F401
from ._numba import warm  # noqa: E402

try:
    import av  # noqa: F401
    import av.logging  # noqa: F401
except ImportError:          # pragma: no cover (a base dependency; OpenCV reads without it)
    pass

warm()
settle_gc()
