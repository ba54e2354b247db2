"""Imported by the process executor's fork server before it forks the workers: the
per-frame stages and their compiled kernels are loaded there once, not in every worker
(the fit's solver compiled whole only when it is cached: it is compiled ahead of time);
so is PyAV (about 0.1 s to import), which a worker decoding video segments needs at once."""

from .batch.tasks import quiet_child

quiet_child()            # (in the fork server: Ctrl-C is the main process's to handle)

from . import pipeline  # noqa: E402, F401
from ._compile import loaded_modules  # noqa: E402
from ._numba import warm  # noqa: E402

try:
    import av  # noqa: F401
    import av.logging  # noqa: F401
except ImportError:          # pragma: no cover (a base dependency; OpenCV reads without it)
    pass

warm(loaded_modules("batch"))
