"""The ``pilevision`` command line: a thin dispatcher over per-command modules.

Each command lives in ``pilevision/cli/<name>.py`` with ``add_parser(subparsers)``,
which registers its options and sets ``func`` to ``run(args) -> int``.
User errors (:class:`~pilevision.errors.PilevisionError`, bad arguments) come out as one
line on stderr and a non-zero exit code, never a traceback.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import logging
import sys

from .. import _startup
from .._logging import PipeSafeHandler, PipeSafeStream
from .._version import __version__
from ..errors import OutputExistsError, PilevisionError

COMMANDS = ("fit", "calibrate", "batch", "report", "synth", "compile")
#: the commands that run compiled kernels in this process: their start-up is that of numba
#: and of the kernels (:mod:`pilevision._startup`)
KERNEL_COMMANDS = ("fit", "calibrate", "batch")

log = logging.getLogger("pilevision")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr and exit code 2
    (``--help`` shows the usage)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pilevision",
        description="Surface profiles, BCRE fits and v(H) tables from photographs and "
                    "videos of 2D granular piles.")
    parser.add_argument("--version", action="version", version=f"pilevision {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"pilevision.cli.{name}").add_parser(sub)
    return parser


def add_common(p: argparse.ArgumentParser) -> None:
    """Options every command shares: -v/-q and --force."""
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    p.add_argument("-q", "--quiet", action="store_true", help="only errors")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def _setup_logging(args):
    """Send the ``pilevision`` logger to stderr at the level -v/-q ask for.

    Returns a function that restores the logger as it was, so that calling ``main()``
    in-process (tests, notebooks) leaves no global logging state behind.
    """
    level = logging.WARNING
    if getattr(args, "quiet", False):
        level = logging.ERROR
    elif getattr(args, "verbose", 0) >= 2:
        level = logging.DEBUG
    elif getattr(args, "verbose", 0) == 1:
        level = logging.INFO
    saved = (log.level, log.propagate, list(log.handlers))
    handler = PipeSafeHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("pilevision: %(levelname)s: %(message)s"))
    log.handlers = [handler]
    log.setLevel(level)
    log.propagate = False

    def restore():
        log.setLevel(saved[0])
        log.propagate = saved[1]
        log.handlers = saved[2]
    return restore


def _guard_streams():
    """stdout and stderr that go quiet once their reader has gone (``... | head -1``), for
    the command's life; returns the function that puts the originals back."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = PipeSafeStream(sys.stdout), PipeSafeStream(sys.stderr)

    def restore():
        sys.stdout, sys.stderr = saved
    return restore


class Stopped(KeyboardInterrupt):
    """SIGINT (Ctrl-C) or SIGTERM, raised in the main thread; ``signum`` says which."""

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = signum


def _send_later(thread_id: int, signum: int, delay_s: float = 0.02) -> None:
    """Signal ``signum`` to the thread ``thread_id`` after ``delay_s``."""
    import signal
    import time

    time.sleep(delay_s)
    signal.pthread_kill(thread_id, signum)


def _stop_on_signals(process_ends: bool):
    """SIGINT and SIGTERM raise :class:`Stopped` in the main thread (the run then ends as
    an interrupted one); later ones are ignored while it stops. Returns the function that
    puts the handlers back (left ignored once a signal came if ``process_ends``: the
    command line's process is ending, and a second Ctrl-C then must not print a
    traceback from the interpreter's shutdown)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    sigs = (signal.SIGINT, signal.SIGTERM)
    saved = {s: signal.getsignal(s) for s in sigs}
    came = []

    def stop(signum, frame):
        for s in sigs:
            signal.signal(s, signal.SIG_IGN)
        came.append(signum)
        raise Stopped(signum)

    saved_hook = sys.unraisablehook

    def unraisable(hook_args):
        # the signal landed in code whose exceptions cannot propagate (a weakref callback
        # of an import's lock, a finaliser): sent again from a thread a moment later, so
        # that it is raised once that code has returned, not lost (and no traceback
        # printed); landing in such code again, it is sent again
        if isinstance(hook_args.exc_value, Stopped):
            signum = hook_args.exc_value.signum
            signal.signal(signum, stop)
            threading.Thread(target=_send_later, daemon=True,
                             args=(threading.main_thread().ident, signum)).start()
            return
        saved_hook(hook_args)

    for s in sigs:
        signal.signal(s, stop)
    sys.unraisablehook = unraisable

    def restore():
        sys.unraisablehook = saved_hook
        if not (came and process_ends):
            for s, h in saved.items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)
    return restore


def main(argv: list[str] | None = None) -> int:
    """Run a command; returns its exit status (0 done, 1 failed or some frames failed,
    2 usage, 130 interrupted by Ctrl-C, 143 by SIGTERM)."""
    import signal

    process_ends = argv is None
    if process_ends:          # this process is the command's: its start-up kept short
        _startup.hold_gc()
    restore_signals = _stop_on_signals(process_ends=process_ends)
    restore_streams = _guard_streams()
    try:
        return _main(argv, process_ends)
    except KeyboardInterrupt as exc:
        words = list(sys.argv[1:] if argv is None else argv)
        command = next((w for w in words if not w.startswith("-")), None)
        hint = ": resume with --resume" if command == "batch" else ""
        print(f"pilevision: interrupted{hint}", file=sys.stderr)
        return 128 + int(getattr(exc, "signum", signal.SIGINT))
    finally:
        restore_streams()
        restore_signals()
        if process_ends:
            _startup.settle_gc()
            gc.collect()         # (what the command left: the start-up's objects frozen)
            gc.freeze()          # the interpreter's exit then walks none of them


def _main(argv: list[str] | None, process_ends: bool = False) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help/--version, 2 for usage errors
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    restore_logging = _setup_logging(args)
    if process_ends:        # (the collector held only for the commands that run kernels)
        if args.command in KERNEL_COMMANDS:
            _startup.preload_blas()
        else:
            _startup.settle_gc()
    try:
        return int(args.func(args) or 0)
    except OutputExistsError as exc:  # a usage error: nothing was run
        print(f"pilevision: error: {exc}", file=sys.stderr)
        return 2
    except PilevisionError as exc:
        print(f"pilevision: error: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # an invalid option value, raised up front by the library
        print(f"pilevision: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a folder that cannot be made, a disk full: the path says which
        print(f"pilevision: error: {exc}", file=sys.stderr)
        return 1
    finally:
        restore_logging()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
