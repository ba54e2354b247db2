"""A log handler and a stream wrapper that survive their stream closing: ``pilevision
batch ... 2>&1 | head -1`` must not stop the run when ``head`` exits. The first write
that finds the pipe closed sends every later one to nowhere; the work goes on and its
exit status still says how it went."""

from __future__ import annotations

import errno
import logging
import os

__all__ = ["PipeSafeHandler", "PipeSafeStream"]


def _reader_gone(exc) -> bool:
    """Whether ``exc`` says the stream's reader has gone (a closed pipe, or a stream
    already closed)."""
    return isinstance(exc, (BrokenPipeError, ValueError)) or (
        isinstance(exc, OSError) and exc.errno == errno.EPIPE)


class PipeSafeHandler(logging.StreamHandler):
    """A :class:`logging.StreamHandler` that goes quiet, instead of raising, once its
    stream's reader has gone (``BrokenPipeError``, ``EPIPE``, or a closed stream)."""

    closed_pipe = False

    def _went_away(self) -> None:
        self.closed_pipe = True
        try:
            self.setStream(open(os.devnull, "w"))     # lives as long as the handler
        except (OSError, ValueError):               # pragma: no cover
            pass

    def emit(self, record: logging.LogRecord) -> None:
        if self.closed_pipe:
            return
        try:
            super().emit(record)
            self.flush()
        except (OSError, ValueError) as exc:
            if not _reader_gone(exc):
                raise
            self._went_away()

    def handleError(self, record: logging.LogRecord) -> None:
        # StreamHandler.emit reports its own failures here; a closed pipe is not one
        import sys

        if _reader_gone(sys.exc_info()[1]):
            self._went_away()
            return
        super().handleError(record)


class PipeSafeStream:
    """A text stream that goes quiet, instead of raising, once its reader has gone: every
    write is flushed at once, and the first that finds the pipe closed points the stream's
    file descriptor at ``os.devnull`` (so that neither a later write nor the interpreter's
    flush at exit fails). Everything else is the wrapped stream's."""

    def __init__(self, stream):
        self._stream = stream
        self.closed_pipe = False

    @property
    def wrapped(self):
        return self._stream

    def _went_away(self) -> None:
        self.closed_pipe = True
        try:
            fd = self._stream.fileno()
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, fd)
            finally:
                os.close(null)
        except (OSError, ValueError, AttributeError):   # no file descriptor (a StringIO)
            pass

    def _guarded(self, call, *args):
        if self.closed_pipe:
            return None
        try:
            return call(*args)
        except (OSError, ValueError) as exc:
            if not _reader_gone(exc):
                raise
            self._went_away()
        return None

    def write(self, text: str) -> int:
        self._guarded(lambda: (self._stream.write(text), self._stream.flush()))
        return len(text)

    def flush(self) -> None:
        self._guarded(self._stream.flush)

    def __getattr__(self, name):
        return getattr(self._stream, name)
