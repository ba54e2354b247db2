"""The process executor's fork server: one process that imports the per-frame stages and
loads their compiled kernels (:mod:`pilevision._preload`, about 1 s of one core), from
which the workers are forked ready to run.

:func:`start` starts it as soon as a run knows it will use it (the command line: once its
arguments are parsed), so that it loads while the run's own process imports, checks its
inputs, locks its folder and calibrates; the pool then finds it running. This module
imports nothing of pilevision, so that starting it costs the command almost nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys

#: what the fork server imports before it forks a worker
PRELOAD = ["pilevision._preload", "numpy", "cv2", "pilevision.batch.tasks"]

#: the resource tracker's warning of a run killed with -9, kept off the terminal
_QUIET = "ignore:resource_tracker:UserWarning"


def context():
    """The multiprocessing context of the process executor: ``forkserver``, else
    ``spawn``."""
    import multiprocessing as mp

    methods = mp.get_all_start_methods()
    return mp.get_context("forkserver" if "forkserver" in methods else "spawn")


def start(ctx=None):
    """Start the fork server (and multiprocessing's resource tracker) unless running;
    returns the context (:func:`context`). Nothing is started for ``spawn``."""
    ctx = context() if ctx is None else ctx
    if _QUIET not in sys.warnoptions:
        # the resource tracker, which cleans up the semaphores of a run killed with -9,
        # would say so on the terminal: a -W flag the helper processes inherit
        sys.warnoptions.append(_QUIET)
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()     # (it unblocks the signals of its caller)
    with signals_held():         # the helper processes start deaf to Ctrl-C (see there)
        if ctx.get_start_method() == "forkserver":
            ctx.set_forkserver_preload(PRELOAD)
            from multiprocessing import forkserver
            with safe_path(), _env(_PARENT, str(os.getpid())):
                forkserver.ensure_running()
    return ctx


#: the fork server's environment: the process that started it
_PARENT = "PILEVISION_FORK_PARENT"


def parent_gone() -> bool:
    """In the fork server: whether the process that started it has ended already (then
    ``PR_SET_PDEATHSIG``, set after it, never comes: a run that stopped on a usage error
    while the server started)."""
    want = os.environ.get(_PARENT)
    return want is not None and str(os.getppid()) != want


def pid() -> int | None:
    """The running fork server's process id (None: none started by this process)."""
    from multiprocessing import forkserver
    return getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)


def stop() -> None:
    """Kill the fork server, if this process started one (the next :func:`start`, or the
    pool's own, starts another): after the kernels it was loading were compiled anew, or
    when a run stops before it is needed."""
    p = pid()
    if p is not None:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass


def quiet_child() -> None:
    """In a worker process (or the fork server): ignore SIGINT and SIGTERM, which a
    terminal's Ctrl-C and ``kill`` of the process group send to every process (the main
    process stops the run and ends the workers itself), and die with the parent process
    (Linux: ``PR_SET_PDEATHSIG``), so that none is left behind if it is killed."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PDEATHSIG
        except (OSError, AttributeError):       # pragma: no cover
            pass


@contextlib.contextmanager
def _env(name: str, value: str):
    """``os.environ[name] = value`` while the block runs (for the processes it starts)."""
    saved = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if saved is None:
            del os.environ[name]
        else:
            os.environ[name] = saved


@contextlib.contextmanager
def safe_path():
    """The fork server starts as ``python -c ...``, which puts the working folder first on
    its sys.path, and it imports pilevision before it takes the parent's path: from a
    source checkout's top folder it would load the checkout, not the package installed
    (and compile its kernels again). ``PYTHONSAFEPATH`` (Python 3.11+) leaves the working
    folder out, for the processes started meanwhile."""
    with _env("PYTHONSAFEPATH", "1"):
        yield


@contextlib.contextmanager
def signals_held():
    """SIGINT and SIGTERM held back (blocked, not lost) in this thread while the block
    runs: the fork server started meanwhile inherits the blocked mask, so that a Ctrl-C
    while it loads its modules prints no traceback from it; this process gets the signal
    when the block ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
