"""One writer per output folder: an OS file lock held for the whole run.

The lock is ``DIR/.pilevision.lock``, locked with ``flock`` (``msvcrt.locking`` on
Windows): the operating system releases it when the process ends, however it ends
(``kill -9`` included), so a stale lock never blocks a later run. The file holds the
holder's pid, host and start time, for the one-line message a second run gets. The file
itself stays behind (removing it while another process waits on it would let two runs
lock two different files).
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

from ..errors import PilevisionError

__all__ = ["LOCK_NAME", "OutputBusyError", "OutputLock"]

LOCK_NAME = ".pilevision.lock"


class OutputBusyError(PilevisionError):
    """Another live run writes the output folder."""


def _try_lock(fd: int) -> bool:
    try:
        import fcntl
    except ImportError:                      # pragma: no cover (Windows)
        import msvcrt

        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _unlock(fd: int) -> None:
    try:
        import fcntl
    except ImportError:                      # pragma: no cover (Windows)
        import msvcrt

        os.lseek(fd, 0, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
        return
    fcntl.flock(fd, fcntl.LOCK_UN)


def holder(out_dir) -> dict:
    """What the lock file of ``out_dir`` says of its last holder (empty if nothing)."""
    try:
        return json.loads((Path(out_dir) / LOCK_NAME).read_text() or "{}")
    except (OSError, ValueError):
        return {}


class OutputLock:
    """The output folder's lock; a context manager. :meth:`acquire` creates the folder
    if needed and raises :class:`OutputBusyError` naming the holder when another process
    has it."""

    def __init__(self, out_dir, command: str = "pilevision batch"):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / LOCK_NAME
        self.command = command
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> OutputLock:
        if self._fd is not None:
            return self
        self.out_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        if not _try_lock(fd):
            os.close(fd)
            h = holder(self.out_dir)
            for _ in range(20):        # (the holder writes its name just after locking)
                if h:
                    break
                time.sleep(0.025)
                h = holder(self.out_dir)
            who = (f"pid {h.get('pid')} on {h.get('host')}, {h.get('command', 'a run')} "
                   f"started {h.get('started_utc')}" if h else "another process")
            raise OutputBusyError(f"{self.out_dir}: another run writes this folder ({who}); "
                                  "wait for it to end, or give another --out")
        info = {"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            _unlock(fd)
        finally:
            os.close(fd)

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
