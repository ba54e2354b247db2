"""Which decoder reads a video: PyAV, or OpenCV when PyAV cannot open the file; a file that
opens in neither, or holds no video stream, is one failed row."""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Iterator

from ...errors import ImageReadError
from ..sources import FrameItem, Source
from .opencv import _iter_video_opencv
from .pyav import _iter_video_pyav

log = logging.getLogger(__name__)

def iter_video(src: Source, start, stop, step, fps, backend,
                threads: bool = True) -> Iterator[FrameItem]:
    path = src.paths[0]
    pyav_why = None                         # why PyAV could not open it (then OpenCV)
    if backend in ("auto", "pyav"):
        try:
            import av
            probe = av.open(path)           # fall back only if PyAV cannot open it
        except ImportError:
            if backend == "pyav":
                raise
        except Exception as exc:  # av.error.FFmpegError and friends
            why = _open_failure(path, exc)
            if backend == "pyav" or why.startswith("the file is empty"):
                yield FrameItem(src.name, 0, 0.0, error=f"{path}: cannot open: {why}")
                return
            log.info("%s: PyAV cannot open it (%s); trying OpenCV", path, why)
            pyav_why = why
        else:
            if not probe.streams.video:
                probe.close()
                yield FrameItem(src.name, 0, 0.0,
                                error=f"{path}: no video stream in the file (audio or data "
                                      "only)")
                return
            # (the packets are scanned through the probe: one opening fewer)
            yield from _named(_iter_video_pyav(path, start, stop, step, fps, opened=probe,
                                               thread_type="AUTO" if threads else "NONE"),
                              src.name)
            return
    try:
        yield from _named(_iter_video_opencv(path, start, stop, step, fps), src.name)
    except ImageReadError as exc:
        yield FrameItem(src.name, 0, 0.0,
                        error=str(exc) + (f" (FFmpeg: {pyav_why})" if pyav_why else ""))


def _open_failure(path: str, exc: Exception) -> str:
    """Why a video file does not open, in words: an empty file says so (FFmpeg's "Invalid
    data found" does not)."""
    try:
        if os.path.getsize(path) == 0:
            return "the file is empty (0 bytes)"
    except OSError:
        pass
    return " ".join(str(exc).split()) or type(exc).__name__


def _named(items: Iterator[FrameItem], name: str) -> Iterator[FrameItem]:
    """The decoders label frames with the path they opened; the rows carry the source's
    (normalised) name."""
    for it in items:
        yield it if it.source == name else dataclasses.replace(it, source=name)
