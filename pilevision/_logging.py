"""A log handler that survives its stream closing: ``pilevision batch ... 2>&1 | head -1``
must not stop the run when ``head`` exits. The first write that finds the pipe closed
sends every later record to nowhere; the work goes on and its exit status still says how
it went."""

from __future__ import annotations

import errno
import logging
import os

__all__ = ["PipeSafeHandler"]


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
        except (BrokenPipeError, ValueError):
            self._went_away()
        except OSError as exc:
            if exc.errno != errno.EPIPE:
                raise
            self._went_away()

    def handleError(self, record: logging.LogRecord) -> None:
        # StreamHandler.emit reports its own failures here; a closed pipe is not one
        import sys

        exc = sys.exc_info()[1]
        if isinstance(exc, (BrokenPipeError, ValueError)) or (
                isinstance(exc, OSError) and exc.errno == errno.EPIPE):
            self._went_away()
            return
        super().handleError(record)
