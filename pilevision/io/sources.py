"""Inputs and their frames: video files, folders of images and globs, streamed one frame at a
time, whatever the input is.

Every frame comes out as a :class:`FrameItem` that carries its source, its frame index and
its time (taken from the decoder, not counted by the caller) and either a grey image or the
reason it could not be decoded. A corrupt frame or a non-image file in a folder is an item
with ``error`` set; the iteration goes on.

Videos are decoded by :mod:`pilevision.io.video` (PyAV, OpenCV's ``VideoCapture`` as the
fallback): a frame is the luma plane, grey. Image files are read as ``pilevision fit`` reads
them (:func:`read_frame`: 8- or 16-bit kept, EXIF orientation respected, colour kept), so a
file gives the same row in either command; the pipeline converts colour to grey itself, with
the Rec. 709 weights.

Frame selection (``start``, ``stop``, ``step``) applies to each source's frame index with
Python slice semantics. Times: a video frame's ``time_s`` is its container timestamp from
the first frame's (``(pts - pts_0) * time_base``: frame 0 is at 0 s, as with OpenCV's
reader); ``fps`` overrides it with ``frame / fps``; image sequences use ``frame / fps``
and, without ``fps``, ``time_s = frame`` (the index, logged once per source).
"""

from __future__ import annotations

import errno
import glob
import logging
import os
import re
import stat
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ImageReadError
from .images import read_image, to_grey

__all__ = [
    "VIDEO_EXTENSIONS",
    "IMAGE_EXTENSIONS",
    "FrameItem",
    "Source",
    "natural_key",
    "expand_inputs",
    "iter_source",
    "iter_frames",
    "read_frame",
    "read_grey",
]

log = logging.getLogger(__name__)

VIDEO_EXTENSIONS = frozenset({".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg",
                              ".mpeg", ".wmv", ".mjpeg", ".mj2", ".nut", ".y4m", ".mts",
                              ".m2ts", ".ts", ".m2t", ".3gp", ".3g2", ".mxf", ".flv",
                              ".ogv", ".vob", ".dv", ".h264", ".h265", ".hevc", ".ivf"})
IMAGE_EXTENSIONS = frozenset({".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp",
                              ".pgm", ".ppm", ".pnm", ".pbm", ".jp2", ".exr", ".hdr"})
#: files in an image folder that are not frames (sidecars such as synth's truth .json);
#: skipped with a log line. Any other file is a frame, which fails if it is not an image.
SIDECAR_EXTENSIONS = frozenset({".json", ".txt", ".csv", ".md", ".yaml", ".yml", ".log",
                                ".html", ".py", ".ini", ".toml"})


@dataclass(frozen=True)
class FrameItem:
    """One frame of one source, decoded or not.

    Attributes
    ----------
    source : str
        The source's name (the video path, the folder, the glob pattern).
    frame : int
        Frame index within the source, from 0 (from the container timestamps for videos).
    time_s : float
        Time of the frame in seconds (container timestamp, ``frame / fps`` or the index).
    image : ndarray or None
        The picture, uint8 or uint16: grey ``(rows, cols)`` for a video frame (its luma
        plane), as :func:`read_frame` reads it for an image file (RGB ``(rows, cols, 3)``
        for a colour one); None if not decoded (``error`` set) or not loaded yet (``path``
        set, see :meth:`load`).
    error : str or None
        Why the frame could not be decoded; None when fine.
    path : str or None
        Image file to read lazily (image sequences with ``lazy=True``).
    """

    source: str
    frame: int
    time_s: float
    image: np.ndarray | None = field(default=None, repr=False, compare=False)
    error: str | None = None
    path: str | None = None

    @property
    def ok(self) -> bool:
        """True unless the frame is known to be undecodable."""
        return self.error is None

    def load(self) -> np.ndarray:
        """The image, read from ``path`` with :func:`read_frame` if needed.

        Raises
        ------
        ImageReadError
            If the frame carries a decode error or the file is not an image.
        """
        if self.error is not None:
            raise ImageReadError(self.error)
        if self.image is not None:
            return self.image
        if self.path is None:
            raise ImageReadError(f"{self.source}: frame {self.frame} has no image")
        return read_frame(self.path)


@dataclass(frozen=True)
class Source:
    """One input: a video file or an ordered sequence of image files."""

    name: str
    kind: str                      # "video" or "images"
    paths: tuple[str, ...]         # one path for a video; the frames for images

    def __len__(self) -> int:
        return 1 if self.kind == "video" else len(self.paths)


def natural_key(text: str) -> tuple:
    """Sort key that orders embedded numbers by value (``frame2`` before ``frame10``)."""
    parts = re.split(r"([0-9]+)", str(text))
    folded = tuple((0, int(p), "") if p.isdecimal() else (1, 0, p.lower()) for p in parts)
    return folded, str(text)          # case-insensitive first, the exact text breaks ties


def read_frame(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a frame: the reader ``pilevision fit`` uses
    (:func:`pilevision.io.images.read_image`: EXIF orientation applied, 8 or 16 bits kept,
    colour kept as RGB), so that a still in a folder and the same file given to ``fit``
    give the same row. The pipeline turns colour into grey itself (Rec. 709 weights, in
    linear light where it measures light).

    Raises
    ------
    ImageReadError
        The file does not exist, is not an image, is truncated or is too small.
    """
    return read_image(path)


def read_grey(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a grey array (uint8 or uint16): :func:`read_frame`, colour
    combined with :func:`pilevision.io.images.to_grey` (Rec. 709 weights).

    Raises
    ------
    ImageReadError
        The file does not exist or is not an image that can be decoded.
    """
    return to_grey(read_frame(path))


def _is_video(path: str) -> bool:
    return Path(path).suffix.lower() in VIDEO_EXTENSIONS


def _folder_frames(folder: str) -> list[str]:
    """The frame files of a folder, in natural order. An entry that cannot be a frame is
    skipped: sidecar and hidden files quietly, anything else that is not a regular file
    with a warning naming it and why (a link loop or a dangling link, a FIFO, which would
    block if opened, a sub-folder named like an image). A regular file that cannot be
    read stays: its frame fails with the reason."""
    paths = []
    for entry in sorted(os.scandir(folder), key=lambda e: natural_key(e.name)):
        if not _is_frame_name(entry.name):
            log.debug("%s: skipping %s (not a frame)", folder, entry.name)
            continue
        why = _not_a_file(entry.path)
        if why is None:
            paths.append(entry.path)
        elif why == "a folder" and Path(entry.name).suffix.lower() not in IMAGE_EXTENSIONS:
            log.debug("%s: skipping %s (a folder)", folder, entry.name)
        else:
            log.warning("%s: skipped: %s, not an image file", entry.path, why)
    return paths


def _not_a_file(path: str) -> str | None:
    """None for a regular file (or a link to one); otherwise what the entry is, in words.
    Only ``stat`` is called: a FIFO or a device is never opened."""
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        if os.path.islink(path):
            if exc.errno == errno.ELOOP:
                return "a symbolic link loop"
            if isinstance(exc, FileNotFoundError):
                return f"a dangling symbolic link (to {os.readlink(path)})"
        return f"cannot be examined ({exc.strerror or exc})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "a device"


def expand_inputs(inputs: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Source]:
    """Turn command-line inputs into an ordered list of sources.

    A video file is one source; a folder is one image sequence (its files in natural order,
    sidecar files such as ``.json`` skipped); a glob pattern gives one image sequence of the
    image files it matches (plus one source per video it matches); image files given one by
    one (a shell-expanded glob) are grouped per folder into one sequence. Sidecar and
    hidden files are skipped wherever they come from. Names are normalised (``imgs/`` is
    ``imgs``); an input given twice, or image files that a folder given too already holds,
    count once (with a warning).

    Raises
    ------
    ImageReadError
        An input that does not exist or a pattern that matches nothing.
    ValueError
        If ``inputs`` is empty.
    """
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    inputs = [os.fspath(p) for p in inputs]
    if not inputs:
        raise ValueError("inputs: at least one video, folder, image or glob is needed")
    sources: list[Source] = []
    loose: dict[str, list[str]] = {}          # parent folder -> image files given one by one

    def add_files(name: str, files: list[str]) -> None:
        images = [f for f in files if not _is_video(f) and _is_frame_name(f)]
        for f in files:
            if _is_video(f):
                sources.append(Source(os.path.normpath(f), "video", (f,)))
        if images:
            sources.append(Source(name, "images", tuple(sorted(images, key=natural_key))))

    for item in inputs:
        if os.path.isdir(item):
            files = _folder_frames(item)
            if not files:
                raise ImageReadError(f"{item}: folder has no frames")
            sources.append(Source(os.path.normpath(item), "images", tuple(files)))
        elif os.path.isfile(item):
            if _is_video(item):
                sources.append(Source(os.path.normpath(item), "video", (item,)))
            elif not _is_frame_name(item):
                log.warning("%s: skipped (a sidecar or hidden file, not a frame)", item)
            else:
                parent = os.path.normpath(os.path.dirname(item) or ".")
                if parent not in loose:
                    loose[parent] = []
                    sources.append(Source(parent, "images", ()))   # placeholder, keeps order
                loose[parent].append(item)
        elif glob.has_magic(item):
            matches = [m for m in glob.glob(item) if _glob_file(m)]
            if not matches:
                raise ImageReadError(f"{item}: pattern matches no files")
            add_files(os.path.normpath(item), sorted(matches, key=natural_key))
        else:
            raise ImageReadError(f"{item}: no such file or folder")
    out: list[Source] = []
    for s in sources:
        if s.kind == "images" and not s.paths:
            s = Source(s.name, "images", tuple(sorted(loose[s.name], key=natural_key)))
        out.append(Source(_label(s.name), s.kind, s.paths))
    if not out:
        raise ImageReadError(f"{', '.join(inputs)}: no video or image among the inputs "
                             "(sidecar and hidden files are skipped)")
    return _merge_same_names(out)


def _glob_file(path: str) -> bool:
    """A glob's match is a frame file; what cannot be (a link loop, a FIFO ...) is said and
    skipped, folders quietly."""
    why = _not_a_file(path)
    if why is not None and why != "a folder":
        log.warning("%s: skipped: %s, not an image file", path, why)
    return why is None


def _label(name: str) -> str:
    """A source's name as it goes into the tables: a file name that is not valid UTF-8
    (bytes from an old disk) gets U+FFFD where it cannot be shown, so that it can be
    written; the file is still opened by its own name."""
    try:
        name.encode("utf-8")
        return name
    except UnicodeEncodeError:
        return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def _is_frame_name(path: str) -> bool:
    name = os.path.basename(path)
    return not name.startswith(".") and Path(name).suffix.lower() not in SIDECAR_EXTENSIONS


def _merge_same_names(sources: list[Source]) -> list[Source]:
    """One source per name: a video given twice counts once; image sequences of one name (a
    folder and files inside it) become one, each file once, in natural order."""
    by_name: dict[str, Source] = {}
    for s in sources:
        old = by_name.get(s.name)
        if old is None:
            by_name[s.name] = s
            continue
        if old.kind != s.kind:
            raise ImageReadError(f"{s.name}: given as a video and as images")
        if s.kind == "video":
            log.warning("%s: given twice, read once", s.name)
            continue
        seen = {os.path.normpath(p) for p in old.paths}
        extra = [p for p in s.paths if os.path.normpath(p) not in seen]
        log.warning("%s: given more than once: its frames are read once%s", s.name,
                    f" ({len(extra)} more files)" if extra else "")
        if extra:
            by_name[s.name] = Source(s.name, "images",
                                     tuple(sorted(old.paths + tuple(extra), key=natural_key)))
    return list(by_name.values())


def _selected(index: int, start: int | None, stop: int | None, step: int) -> bool:
    if start is not None and index < start:
        return False
    if stop is not None and index >= stop:
        return False
    return (index - (start or 0)) % step == 0


def _check_selection(start, stop, step) -> None:
    if start is not None and (int(start) != start or start < 0):
        raise ValueError(f"start: must be a non-negative integer, got {start!r}")
    if stop is not None and (int(stop) != stop or stop < 0):
        raise ValueError(f"stop: must be a non-negative integer, got {stop!r}")
    if int(step) != step or step < 1:
        raise ValueError(f"step: must be a positive integer, got {step!r}")


def _iter_images(src: Source, start, stop, step, fps, lazy) -> Iterator[FrameItem]:
    if fps is None:
        log.info("%s: no --fps for an image sequence: time_s is the frame index", src.name)
    for i, path in enumerate(src.paths):
        if not _selected(i, start, stop, step):
            continue
        t = i / fps if fps else float(i)
        if lazy:
            yield FrameItem(src.name, i, t, path=path)
            continue
        try:
            yield FrameItem(src.name, i, t, image=read_frame(path), path=path)
        except ImageReadError as exc:
            yield FrameItem(src.name, i, t, error=f"{type(exc).__name__}: {exc}", path=path)


def iter_source(src: Source, *, start: int | None = None, stop: int | None = None,
                step: int = 1, fps: float | None = None, lazy: bool = False,
                backend: str = "auto", threads: bool = True) -> Iterator[FrameItem]:
    """Stream the frames of one source.

    Parameters
    ----------
    src : Source
        From :func:`expand_inputs`.
    start, stop, step : int
        Frame selection on the source's frame index (slice semantics).
    fps : float, optional
        Frames per second: ``time_s = frame / fps`` (overrides container timestamps).
    lazy : bool
        Image sequences: yield items with ``path`` set and no image (read later with
        :meth:`FrameItem.load`, e.g. in a worker process). Videos are always decoded.
    backend : {"auto", "pyav", "opencv"}
        Video decoder; "auto" uses PyAV and falls back to OpenCV.
    threads : bool
        Let FFmpeg's decoder use its threads (PyAV). ``False`` decodes on the calling
        thread only, as :func:`iter_chunk` does: slower for a whole video, quicker to a
        few frames (the decoder stops once their packets are in).
    """
    _check_selection(start, stop, step)
    if fps is not None and not fps > 0:
        raise ValueError(f"fps: must be positive, got {fps!r}")
    if backend not in ("auto", "pyav", "opencv"):
        raise ValueError(f"backend: must be 'auto', 'pyav' or 'opencv', got {backend!r}")
    if src.kind == "video":
        from .video.backend import iter_video

        return iter_video(src, start, stop, step, fps, backend, threads)
    return _iter_images(src, start, stop, step, fps, lazy)


def iter_frames(inputs, *, start: int | None = None, stop: int | None = None, step: int = 1,
                fps: float | None = None, lazy: bool = False,
                backend: str = "auto") -> Iterator[FrameItem]:
    """Stream the frames of all inputs, source after source (see :func:`iter_source`).

    Examples
    --------
    >>> for item in iter_frames(["run1.mp4", "stills/"], step=10):  # doctest: +SKIP
    ...     print(item.source, item.frame, item.time_s, item.ok)
    """
    for src in expand_inputs(inputs):
        yield from iter_source(src, start=start, stop=stop, step=step, fps=fps, lazy=lazy,
                               backend=backend)
