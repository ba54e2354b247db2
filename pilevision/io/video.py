"""Frame sources: video files, folders of images and globs, streamed one frame at a time.

Every frame comes out as a :class:`FrameItem` that carries its source, its frame index and
its time (taken from the decoder, not counted by the caller) and either a grey image or the
reason it could not be decoded. A corrupt frame or a non-image file in a folder is an item
with ``error`` set; the iteration goes on.

Videos are decoded with PyAV (container timestamps, the luma plane straight to a grey
array); OpenCV's ``VideoCapture`` is the fallback when PyAV cannot open a file. Image files
are read with OpenCV as grey (``IMREAD_GRAYSCALE | IMREAD_ANYDEPTH``: 8- or 16-bit kept,
EXIF orientation respected, colour converted with the Rec. 601 luma weights, which is what
the luma plane of a video is).

A video frame's index is its position in presentation order (the frames' timestamps are
read from the packets first, so a variable frame rate, as phones record, loses no frame and
gives no duplicate index); phone videos stored rotated are turned upright as a player shows
them. Frame selection (``start``, ``stop``, ``step``) applies to each source's frame index
with Python slice semantics. Times: a video frame's ``time_s`` is its container timestamp
from the first frame's (``(pts - pts_0) * time_base``: frame 0 is at 0 s, as with OpenCV's
reader); ``fps`` overrides it with ``frame / fps``; image sequences use ``frame / fps``
and, without ``fps``, ``time_s = frame`` (the index, logged once per source).
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import glob
import logging
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ImageReadError

__all__ = [
    "VIDEO_EXTENSIONS",
    "IMAGE_EXTENSIONS",
    "FrameItem",
    "Source",
    "natural_key",
    "expand_inputs",
    "iter_source",
    "iter_frames",
    "read_grey",
    "VideoSegment",
    "split_video",
    "iter_segment",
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
        Grey image ``(rows, cols)``, uint8 or uint16; None if not decoded (``error`` set) or
        not loaded yet (``path`` set, see :meth:`load`).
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
        """The grey image, read from ``path`` if needed.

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
        return read_grey(self.path)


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


def read_grey(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a grey array (uint8 or uint16).

    Raises
    ------
    ImageReadError
        The file does not exist or is not an image OpenCV can decode.
    """
    import cv2

    path = os.fspath(path)
    data = np.fromfile(path, dtype=np.uint8) if os.path.isfile(path) else None
    if data is None:
        raise ImageReadError(f"{path}: no such file")
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH) if data.size else None
    if image is None:
        raise ImageReadError(f"{path}: not an image (cannot decode)")
    return image


def _is_video(path: str) -> bool:
    return Path(path).suffix.lower() in VIDEO_EXTENSIONS


def _folder_frames(folder: str) -> list[str]:
    paths = []
    for entry in sorted(os.scandir(folder), key=lambda e: natural_key(e.name)):
        if not entry.is_file():
            continue
        if not _is_frame_name(entry.name):
            log.debug("%s: skipping %s (not a frame)", folder, entry.name)
            continue
        paths.append(entry.path)
    return paths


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
            matches = [m for m in glob.glob(item) if os.path.isfile(m)]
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
            yield FrameItem(src.name, i, t, image=read_grey(path), path=path)
        except ImageReadError as exc:
            yield FrameItem(src.name, i, t, error=f"{type(exc).__name__}: {exc}", path=path)


_Y_PLANE_FORMATS = frozenset({"yuv420p", "yuv422p", "yuv444p", "yuv440p", "yuv411p",
                              "yuv410p", "nv12", "nv21"})
_FULL_RANGE_FORMATS = frozenset({"yuvj420p", "yuvj422p", "yuvj444p", "yuvj440p"})
_GREY_BITS = {"gray": 8, "gray9le": 9, "gray9be": 9, "gray10le": 10, "gray10be": 10,
              "gray12le": 12, "gray12be": 12, "gray14le": 14, "gray14be": 14,
              "gray16le": 16, "gray16be": 16}
_RANGE_MPEG = 1                          # AVCOL_RANGE_MPEG: limited ("tv") range


def _grey_plane(frame, bits: int) -> np.ndarray:
    """A grey video frame at full scale: 8-bit as it is, deeper data as uint16 spanning
    0-65535 (10- and 12-bit values are scaled up, as a 16-bit image of them would be);
    flagged limited range (16-235 at 8 bits) expanded to full range."""
    raw = frame.to_ndarray()
    limited = int(getattr(frame, "color_range", 0) or 0) == _RANGE_MPEG
    if bits == 8 and not limited:
        return raw
    top = (1 << bits) - 1
    v = raw.astype(np.float64)
    if limited:
        black, span = 16 << (bits - 8), 219 << (bits - 8)
        v = (v - black) * (top / span)
    if bits == 8:
        return np.clip(np.rint(v), 0, 255).astype(np.uint8)
    return np.clip(np.rint(v * (65535.0 / top)), 0, 65535).astype(np.uint16)


#: the HDR transfers of phone video (H.273 codes): SMPTE ST 2084 (PQ, HDR10) and ARIB
#: STD-B67 (HLG, as iPhones record)
_TRC_PQ, _TRC_HLG = 16, 18
_HDR_TRC = (_TRC_PQ, _TRC_HLG)
#: PQ's display light taken as full scale (1000 cd/m2, where phones' HDR peaks)
_PQ_FULL_SCALE = 0.1


def _hdr_linear(frame, trc: int) -> np.ndarray:
    """Linear light (uint16 at full scale) of an HDR frame's luma: HLG's inverse OETF
    (scene light) or PQ's EOTF (display light, 1000 cd/m2 as full scale, brighter clipped
    there). No ``--response`` curve undoes these: read as sRGB, v came out 2 % low (z -2.5
    on every frame). The 16-bit linear result is what ``response="auto"`` takes as
    linear."""
    e = frame.to_ndarray(format="gray16le").astype(np.float64) / 65535.0
    if trc == _TRC_HLG:
        a, b, c = 0.17883277, 0.28466892, 0.55991073
        lin = np.where(e <= 0.5, e * e / 3.0, (np.exp((e - c) / a) + b) / 12.0)
    else:
        m1, m2, c1, c2, c3 = 0.1593017578125, 78.84375, 0.8359375, 18.8515625, 18.6875
        p = np.power(np.clip(e, 0.0, 1.0), 1.0 / m2)
        lin = np.power(np.maximum(p - c1, 0.0) / (c2 - c3 * p), 1.0 / m1) / _PQ_FULL_SCALE
    return np.clip(np.rint(lin * 65535.0), 0, 65535).astype(np.uint16)


def _luma(frame, sar=None) -> np.ndarray:
    """Grey array of a decoded PyAV frame, upright.

    The Y plane is taken as it is when it is already full range (MJPEG's yuvj*,
    full-range flagged video); limited-range video (16-235) goes through swscale's
    conversion to full-range grey, which is what a still image of the same scene reads as.
    Grey formats keep their depth (uint16 at full scale above 8 bits). The frame is turned
    as the container's display matrix says (phones store portrait or upside-down frames
    with a rotation that players apply), so that it looks as a player shows it.
    """
    name = frame.format.name
    trc = int(getattr(frame, "color_trc", 0) or 0)
    if trc in _HDR_TRC:
        grey = _hdr_linear(frame, trc)
    elif name in _FULL_RANGE_FORMATS or (name in _Y_PLANE_FORMATS
                                         and int(getattr(frame, "color_range", 0) or 0) == 2):
        plane = frame.planes[0]
        arr = np.frombuffer(plane, np.uint8).reshape(frame.height, plane.line_size)
        grey = arr[:, :frame.width].copy()
    elif name in _GREY_BITS:
        grey = _grey_plane(frame, _GREY_BITS[name])
    else:
        grey = frame.to_ndarray(format="gray")
    if sar and sar != 1:
        grey = _square_pixels(grey, sar)
    # a display matrix with a reflection (a front camera's mirror image): FFmpeg's rotation
    # is that of the matrix after a vertical flip of the stored frame (an hflip read as a
    # 180 degree turn put the image upside down)
    if _mirrored(frame):
        grey = grey[::-1]
    # PyAV's rotation: degrees counter-clockwise that undo the stored orientation
    turns = int(round(float(getattr(frame, "rotation", 0) or 0) / 90.0)) % 4
    if turns:
        return np.ascontiguousarray(np.rot90(grey, turns))
    return np.ascontiguousarray(grey) if grey.strides[0] < 0 else grey


def _square_pixels(grey: np.ndarray, sar) -> np.ndarray:
    """A frame of non-square pixels (``sar``: their width over height; camcorders, DV,
    anamorphic video) stretched, as a player shows it: wider pixels widen the frame,
    narrower ones heighten it (linear interpolation; nothing is thrown away). Read as
    stored, the cell looked 1.5-2.3 times too wide and every frame failed."""
    import cv2

    h, w = grey.shape
    size = (int(round(w * sar)), h) if sar > 1 else (w, int(round(h / sar)))
    return cv2.resize(grey, size, interpolation=cv2.INTER_LINEAR)


def _mirrored(frame) -> bool:
    """True when the frame's display matrix reflects it (negative determinant)."""
    try:
        import ctypes

        import av
        sd = frame.side_data.get(av.sidedata.sidedata.Type.DISPLAYMATRIX)
        if sd is None or sd.buffer_size < 36:
            return False
        m = np.frombuffer(ctypes.string_at(sd.buffer_ptr, 36), np.int32).astype(float)
    except Exception:                      # no side data (older PyAV, other frames)
        return False
    return m[0] * m[4] - m[1] * m[3] < 0


_DISPOSITION_ATTACHED_PIC = 1024


def _stream_seconds(stream) -> float:
    if stream.duration is not None and stream.time_base is not None:
        return float(stream.duration * stream.time_base)
    tag = dict(stream.metadata or {}).get("DURATION")      # Matroska's
    try:
        h, m, sec = str(tag).split(":")
        return 3600 * float(h) + 60 * float(m) + float(sec)
    except (TypeError, ValueError):
        return 0.0


def video_stream(container):
    """The video stream to read: not a cover picture, the longest, then the largest (a
    file with a small proxy or thumbnail track first had that one read: 480x270 instead
    of 960x540, or the one frame of a cover image instead of the video)."""
    streams = [s for s in container.streams.video
               if not int(s.disposition) & _DISPOSITION_ATTACHED_PIC] or \
        list(container.streams.video)
    return max(streams, key=lambda s: (round(_stream_seconds(s), 1),
                                       int(s.width or 0) * int(s.height or 0), -s.index))


def _slow_motion(container, stream, path, say: bool) -> float:
    """Playback time to capture time: an Android slow-motion video is stored at its
    playback rate (30 frames/s) with the rate it was captured at in the container's
    ``com.android.capture.fps`` (240): its times were 8x real time (u 8x too low)."""
    tags = {**dict(container.metadata or {}), **dict(stream.metadata or {})}
    try:
        capture = float(tags.get("com.android.capture.fps", "nan"))
    except ValueError:
        return 1.0
    playback = float(stream.average_rate or stream.guessed_rate or 0)
    if not (capture > 0 and playback > 0 and capture > 1.2 * playback):
        return 1.0
    if say:
        log.warning("%s: slow-motion video (captured at %g frames/s, played at %g): times "
                    "are capture times", path, capture, playback)
    return playback / capture


#: FFmpeg's AVFMT_NOTIMESTAMPS: the format stores no timestamps (raw streams)
_AVFMT_NOTIMESTAMPS = 0x80


def _stream_clock(stream):
    """(time_base, rate): what turns a pts, or a counted frame's index, into a time."""
    return stream.time_base, stream.average_rate or stream.guessed_rate


def _scan_packets(path: str, container=None):
    """The video stream's frame timestamps, read from the packets only (no decoding):
    ``(pts, keyframe_pts)``, ``pts`` sorted (presentation order: a frame's index is its
    pts's position here, so a variable frame rate loses no frame). None when a packet
    carries no pts (then frames are counted as they come out). A container broken part-way
    gives the timestamps before the break. Packets an edit list hides (a clip trimmed
    without re-encoding) are not frames. In AVI a codec that reorders frames (MPEG-4 part 2
    with packed B-frames, H.264) has no real pts: None there too. Returns
    ``(pts, keyframe_pts, expected)``, ``expected`` the frames the header lists when the
    file holds fewer (cut short), else ``len(pts)``. ``container``: the file already
    opened (about 17 ms an opening for 1080p H.264), read to its end and closed here."""
    import av

    pts, keys = [], []
    discarded = 0
    with container if container is not None else av.open(path) as c:
        stream = video_stream(c)
        codec = getattr(stream.codec_context, "codec", None)
        if c.format.name == "avi" and getattr(codec, "reorder", True) \
                and not getattr(codec, "intra_only", False):
            return None
        declared = int(stream.frames or 0)
        try:
            for packet in c.demux(stream):
                if not packet.size:
                    continue
                if getattr(packet, "is_discard", False):
                    discarded += 1
                    continue
                if packet.pts is None:
                    return None
                pts.append(int(packet.pts))
                if packet.is_keyframe:
                    keys.append(int(packet.pts))
        except av.error.FFmpegError:
            pass
    # fewer packets than the header lists: the file is cut short (a recording not closed,
    # a copy not finished); the frames it lost are counted so that they get rows
    expected = max(declared - discarded, len(pts)) if declared > len(pts) + discarded \
        else len(pts)
    return sorted(pts), sorted(set(keys)), expected


def _iter_video_pyav(path: str, start, stop, step, fps, *, seek_pts=None, lo=0,
                     hi=None, pts=None, t0=None, thread_type="AUTO",
                     expected=None, opened=None) -> Iterator[FrameItem]:
    """Decode frames ``lo <= frame < hi`` (selected by start/stop/step), seeking first to
    the keyframe at ``seek_pts`` when given.

    A frame's index is its position in presentation order, found from its pts among the
    packets' (``pts``: those of frames ``lo..hi-1``; default: all, read first by
    :func:`_scan_packets`); its time is ``(pts - t0) * time_base`` with ``t0`` the pts of
    frame 0 (default: the first frame's). ``thread_type``: FFmpeg's decoder threading
    ("AUTO": frame and slice threads, "NONE": this thread only). ``opened``: the file
    already opened, for the scan of its packets (closed here).
    """
    import av

    table = None
    if pts is not None:
        table = list(pts)
    elif lo == 0 and seek_pts is None:
        scan = _scan_packets(path, opened)
        opened = None
        table = scan[0] if scan else None
        if scan and expected is None:
            expected = scan[2]
    if opened is not None:
        opened.close()
    if t0 is None and table:
        t0 = table[0]
    container = av.open(path)
    try:
        stream = video_stream(container)
        if len(container.streams.video) > 1 and stream.index != \
                container.streams.video[0].index and lo == 0:
            log.info("%s: %d video streams: stream #%d (%dx%d) is read", path,
                     len(container.streams.video), stream.index, stream.width, stream.height)
        stream.thread_type = thread_type
        # refuse damaged data rather than conceal it (patched pictures came out ok rows)
        stream.codec_context.options = {**stream.codec_context.options,
                                        "err_detect": "explode"}
        tb, rate = _stream_clock(stream)
        if container.format.flags & _AVFMT_NOTIMESTAMPS and not fps:
            # a raw stream (.h264, .hevc, .mjpeg from a Raspberry Pi or an IP camera): the
            # demuxer invents its timestamps at 25 frames/s; the frames are counted at the
            # rate the codec's own headers give (a 4 frames/s clip was timed 6.25x fast)
            table_times = False
            rate = stream.codec_context.framerate
            if not rate:
                rate = stream.average_rate or 25
                if lo == 0:
                    log.warning("%s: a raw video stream with no frame rate in it: times "
                                "assume %s frames/s; give --fps", path, rate)
        else:
            table_times = True
        slow = 1.0 if fps else _slow_motion(container, stream, path, lo == 0)
        sar = stream.sample_aspect_ratio       # (None or 1: square pixels)
        counter = lo
        n_table = len(table) if table is not None else 0
        end = hi if stop is None else (stop if hi is None else min(stop, hi))

        def index_of(p) -> int:
            if p is None or table is None:
                return counter
            i = bisect.bisect_left(table, p)
            if i < n_table and table[i] == p:
                # frames sharing one pts (a careless muxer): the next one not yet out
                while i + 1 < n_table and table[i + 1] == p and lo + i < covered:
                    i += 1
                return lo + i
            if i == 0:
                return lo - 1             # before this run's first frame (after a seek)
            if i == n_table:
                return lo + n_table       # after its last
            return counter                # not a packet's pts: the next in order

        def item(index: int, p, image=None, error=None) -> FrameItem:
            nonlocal t0
            if fps:
                t = index / fps
            elif table_times and table is not None and p is not None and tb is not None:
                t = float((p - t0) * tb)
            elif rate:                   # frames counted: a constant rate
                t = index / float(rate)
            elif table_times and p is not None and tb is not None:
                t0 = p if t0 is None else t0
                t = float((p - t0) * tb)
            else:
                t = float(index)
            return FrameItem(path, index, t * slow, image=image, error=error)

        def pts_of(index: int):
            j = index - lo
            return table[j] if table is not None and 0 <= j < n_table else None

        if seek_pts is not None:
            container.seek(seek_pts, stream=stream, backward=True, any_frame=False)
        # A damaged packet's frame (and the frames that depend on it, which the decoder
        # then drops) must still get a row: packet errors are held, by the packet's index,
        # until the output shows which frames are missing. A frame that does not come out
        # with no error since the last good one is no picture (an N-VOP: "the same as
        # before"), not damage: no row.
        errors: dict[int, str] = {}
        damaged = False
        covered = lo                    # every index below this has been accounted for
        # Damage the decoder conceals: it outputs the frame (and the frames predicted from
        # it) with status ok, patched from neighbours (v 6-28 % off on such frames). It is
        # told to refuse damaged data instead (``err_detect=explode``: such a packet's frame
        # then fails to decode, as above), and a frame it still marks corrupt fails. Either
        # taints the frames after it up to the next keyframe: failed rows. Where the packets
        # carry pts (``by_pts``) that is reckoned in decode order: the frames fed to the
        # decoder after the damage up to the next keyframe's packet (``taint``), and an open
        # GOP's leading pictures after that keyframe (fed after it, shown before it: their
        # references are in the damaged GOP). In output order alone (``chain``, also kept)
        # a keyframe decoded before the damage but shown after it ended the taint: frames
        # predicted from the damaged one came out ok with wrong pictures, 3-29 DN off.
        chain: str | None = None
        by_pts = table is not None
        taint: str | None = None
        lead: tuple | None = None           # (keyframe pts, taint) for leading pictures
        tainted: dict = {}                  # pts of frames fed while tainted -> why
        start_key = None                    # pts of the first keyframe fed
        recent: collections.deque = collections.deque(maxlen=256)    # (pts, key) fed
        n_keys = 0                          # keyframe packets fed
        last_dts = None
        dropped = 0                     # frames missing from the file, not yet said

        def damaged_item(index, p, why):
            return item(index, p, error=f"{path}: frame {index}: damaged: {why}")

        def missing(upto: int) -> Iterator[FrameItem]:
            nearby = next(iter(errors.values()), None)
            for j in range(covered, upto if end is None else min(upto, end)):
                exc = errors.pop(j, None)
                if _selected(j, start, end, step):
                    why = exc if exc is not None else (
                        f"not decoded (damaged data nearby: {nearby})" if nearby
                        else "not decoded")
                    yield item(j, pts_of(j), error=f"{path}: frame {j}: {why}")

        first = True
        done = broken = flushed = False
        # The packets of the frames wanted, by pts (with every packet sharing one). Once
        # the last of them has gone to the decoder, the frames it still holds back (its
        # reorder delay) are drained from it, instead of being pushed out by the next
        # keyframe's packets: those were decoded for nothing at the end of every segment
        # (about 45 ms a segment, 1080p H.264). Only when decoding on this thread: a
        # frame-threaded decoder drained with damaged data in it gave no frames and no
        # error (rows lost) or failed intact frames.
        wanted = None
        if end is not None and table is not None and end > lo and thread_type == "NONE":
            every = collections.Counter(table)
            wanted = {p: every[p] for p in table[:int(end) - lo]}
        packets = container.demux(stream)
        while not done and not flushed:
            try:
                packet = next(packets)
            except StopIteration:
                break
            except av.error.FFmpegError as exc:     # broken container: stop this source
                yield item(counter, None, error=f"{path}: frame {counter}: demux: {exc}")
                covered = max(covered, counter + 1)
                broken = True
                break
            if table is None and packet.size and packet.dts is not None:
                # frames counted as they come out (AVI with a reordering codec): a gap in
                # the packets' slots is a frame missing from the file (a capture's drop)
                if last_dts is not None and packet.dts - last_dts > 1:
                    dropped += int(packet.dts - last_dts - 1)
                last_dts = packet.dts
            if wanted and packet.pts in wanted:
                wanted[packet.pts] -= 1
                if not wanted[packet.pts]:
                    del wanted[packet.pts]
                flushed = not wanted
            if by_pts and packet.pts is not None:
                if packet.is_keyframe:
                    if start_key is None:
                        start_key = packet.pts
                    n_keys += 1
                    lead = (packet.pts, taint) if taint is not None else None
                    taint = None
                elif taint is not None:
                    tainted[packet.pts] = taint
                elif lead is not None and packet.pts < lead[0]:
                    tainted[packet.pts] = lead[1]
                recent.append((packet.pts, packet.is_keyframe))
            try:
                frames = packet.decode()
            except av.error.FFmpegError as exc:
                index = index_of(packet.pts)
                counter = index + 1
                why = (f"predicted from a frame that could not be decoded (frame {index} or "
                       "just before it), with no keyframe between")
                # Not for the first keyframe's leading pictures (predicted from the GOP
                # before it, which was not decoded; no later frame is), nor in the first
                # GOP after a seek: there, on an open GOP, H.264's decoder refuses the first
                # P-frame's packet and then puts out every frame intact, that one too (an
                # undamaged open-GOP file failed frames in every segment). There the
                # output-order reckoning alone applies, as where packets carry no pts.
                exempt = (start_key is not None and packet.pts is not None
                          and packet.pts < start_key) or (
                    seek_pts is not None and n_keys <= 1)
                if not exempt:
                    taint = why
                n_threads = stream.codec_context.thread_count   # (known once decoding)
                lag = n_threads if thread_type != "NONE" and n_threads > 1 else 0
                if by_pts and lag and not exempt:
                    # frame threads report it up to ``lag`` packets late: the packets fed
                    # just before may be the damaged one's or predicted from it
                    for p_, key in list(recent)[-lag - 1:-1]:
                        if not key:
                            tainted.setdefault(p_, why)
                if index >= covered:
                    errors[index] = f"damaged: the decoder refused its data ({exc})"
                    damaged = True
                    chain = why
                frames = []
                if not flushed:
                    continue
            drain_error = None
            if flushed:
                try:
                    frames = [*frames, *stream.codec_context.decode(None)]
                except av.error.FFmpegError as exc:
                    drain_error = f"damaged: the decoder refused its data ({exc})"
            for frame in frames:
                if dropped:
                    # where the lost frame was is not known here (an AVI's frame pts
                    # are decode slots, for some codecs out of order): said, not placed
                    log.warning("%s: %d frame(s) missing from the file (dropped by the "
                                "recording) near frame %d: the later frames' numbers and "
                                "times are early by as many; re-mux it (to MKV or MP4) "
                                "with timestamps, or check the recording", path, dropped,
                                counter)
                    dropped = 0
                index = index_of(frame.pts)
                if first and seek_pts is not None and index > lo:
                    raise _SeekMissed(index)
                was_first, first = first, False
                counter = index + 1
                if end is not None and index >= end:
                    done = True
                    break
                if index < covered:
                    continue
                if index > covered and damaged:
                    yield from missing(index)
                elif index > covered and was_first and seek_pts is None:
                    # a recording that starts after a keyframe (an IP camera's capture, a
                    # cut without re-encoding or edit list): the frames before the first
                    # one the decoder can start from never come out
                    for j in range(covered, index):
                        if _selected(j, start, end, step):
                            yield item(j, pts_of(j), error=(
                                f"{path}: frame {j}: not decodable: the stream starts "
                                "without the keyframe it is predicted from"))
                errors.pop(index, None)
                damaged = bool(errors)
                covered = index + 1
                selected = _selected(index, start, end, step)
                if frame.is_corrupt:
                    chain = (f"predicted from frame {index}, which the decoder reports "
                             "damaged, with no keyframe between")
                    if by_pts:                  # the packets fed after its own
                        after = False
                        for p_, key in recent:
                            if after and key:
                                break
                            if after:
                                tainted.setdefault(p_, chain)
                            after = after or p_ == frame.pts
                        else:
                            if after and taint is None:
                                taint = chain   # and those still to come
                    if selected:
                        yield damaged_item(index, frame.pts,
                                           "the decoder reports damaged data in it "
                                           "(concealed)")
                    continue
                # (either reckoning fails a frame: a frame-threaded decoder reports damage
                # a few packets late, where the decode order alone misses frames)
                why = tainted.pop(frame.pts, None) if by_pts else None
                if why is None and chain is not None and not frame.key_frame:
                    why = chain
                if why is not None:
                    if selected:
                        yield damaged_item(index, frame.pts, why)
                    continue
                chain = None
                if selected:
                    yield item(index, frame.pts, image=_luma(frame, sar))
            if drain_error is not None and (end is None or covered < end):
                errors.setdefault(covered, drain_error)   # the frames still held: failed
        if errors and not broken:       # damaged frames at the end that never came out
            upto = max(max(errors) + 1, lo + n_table)
            yield from missing(upto)
            covered = max(covered, upto)
        if expected is not None and expected > lo + n_table and not done:
            # a file cut short: the frames its header lists beyond its data
            last = expected if stop is None else min(expected, stop)
            for j in range(covered, last):
                if _selected(j, start, stop, step):
                    yield item(j, pts_of(j), error=(
                        f"{path}: frame {j}: missing: the file ends after "
                        f"{lo + n_table} of the {expected} frames its header lists (cut "
                        "short: a recording not closed, a copy not finished)"))
    finally:
        container.close()


class _SeekMissed(Exception):
    """Seeking landed after the wanted frame (the caller decodes from the start instead)."""


@dataclass(frozen=True)
class VideoSegment:
    """A run of frames ``begin <= frame < end`` of one video that a worker can decode on its
    own: seek to the keyframe at ``seek_pts`` (None: from the start), decode, keep the
    frames of the range. ``t0`` is the pts of frame 0 and ``pts`` those of the run's frames
    (presentation order), so indices and times match a full decode."""

    path: str
    begin: int
    end: int
    seek_pts: int | None
    t0: int | None
    pts: tuple[int, ...] = ()
    #: the last segment of a file cut short: the frames its header lists (rows for the
    #: lost ones after the segment's own)
    expected: int | None = None

    def starting_at(self, begin: int) -> VideoSegment:
        """The same segment (same keyframe to seek to) from a later first frame."""
        begin = max(self.begin, min(int(begin), self.end))
        return dataclasses.replace(self, begin=begin,
                                   pts=self.pts[begin - self.begin:])


def split_video(path: str | os.PathLike, *, begin: int = 0, end: int | None = None,
                n_parts: int = 8, min_frames: int = 16,
                max_frames: int | None = None, taper: bool = False) -> list[VideoSegment]:
    """Cut ``begin <= frame < end`` of a video into about ``n_parts`` independently
    decodable segments (at least ``min_frames`` each; with ``max_frames``, more parts when
    needed so that none is much longer: a segment ends at the first keyframe after
    ``max_frames``). ``taper``: segments shrink towards the end (each ends at the first
    keyframe after ``2 / n_parts`` of the frames still to cut, or ``min_frames``), so that
    parallel workers taking them in turn finish together instead of one decoding the last
    long segment alone (500 frames, 2 workers: 7 segments of 72 frames left one worker 72
    frames of work after the other had finished).

    Reads the packets only (no decoding) to find the keyframes; cuts are made at keyframes
    only (so no frame is decoded twice), hence a video with one keyframe gives one segment.
    Returns ``[]`` when the video has no usable timestamps, or is an MPEG transport stream
    (.ts, .mts, .m2ts: seeking in it lands after the keyframe asked for, so every segment
    would decode from the start): then decode it in one go.
    """
    import av

    path = os.fspath(path)
    c = av.open(path)
    if "mpegts" in c.format.name:
        c.close()
        return []
    scan = _scan_packets(path, c)
    if not scan or not scan[0] or not scan[1]:
        return []
    table, keys, expected = scan
    position: dict[int, int] = {}
    for i, p in enumerate(table):
        position.setdefault(p, i)
    n = len(table)
    end = n if end is None else min(end, n)
    if end <= begin:
        return []
    key_idx = sorted((position[p], p) for p in keys)
    length = max(min_frames, -(-(end - begin) // max(1, n_parts)))
    if max_frames is not None:
        length = max(min_frames, min(length, int(max_frames)))
    cuts = [begin]
    for k, _ in key_idx:
        want = length
        if taper:
            want = max(min_frames, min(length, -(-2 * (end - cuts[-1]) // max(1, n_parts))))
        if k - cuts[-1] >= want and end - k >= min_frames // 2:
            cuts.append(k)
    cuts.append(end)
    segments = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        before = [p for k, p in key_idx if k <= a]
        seek = before[-1] if before and a > 0 else None
        segments.append(VideoSegment(path, a, b, seek, table[0], tuple(table[a:b]),
                                     expected if b == n and expected > n else None))
    return segments


def iter_segment(seg: VideoSegment, *, start: int | None = None, stop: int | None = None,
                 step: int = 1, fps: float | None = None,
                 threads: bool = False) -> Iterator[FrameItem]:
    """The frames of one :class:`VideoSegment` (selection as for :func:`iter_source`);
    the same frames, indices and times as a full decode of the video.

    ``threads=False`` decodes in the calling thread only: segments are decoded by parallel
    workers, one core each (2 workers, 2 cores, 1080p H.264 with the pipeline: 31 frames/s
    this way, 25 with FFmpeg's threads on top).
    """
    _check_selection(start, stop, step)
    kw = dict(lo=seg.begin, hi=seg.end, pts=seg.pts, t0=seg.t0,
              thread_type="AUTO" if threads else "NONE", expected=seg.expected)
    try:
        yield from _iter_video_pyav(seg.path, start, stop, step, fps, seek_pts=seg.seek_pts,
                                    **kw)
    except _SeekMissed:
        log.info("%s: seek missed frame %d; decoding from the start", seg.path, seg.begin)
        yield from _iter_video_pyav(seg.path, start, stop, step, fps, **kw)


def _iter_video_opencv(path: str, start, stop, step, fps) -> Iterator[FrameItem]:
    import cv2

    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise ImageReadError(f"{path}: cannot open as a video")
    try:
        rate = cap.get(cv2.CAP_PROP_FPS) or 0.0
        index = -1
        while True:
            ok = cap.grab()
            if not ok:
                break
            index += 1
            if stop is not None and index >= stop:
                break
            if not _selected(index, start, stop, step):
                continue
            t = index / fps if fps else cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if not fps and t == 0.0 and index > 0 and rate:
                t = index / rate
            ok, image = cap.retrieve()
            if not ok or image is None:
                yield FrameItem(path, index, t, error=f"{path}: frame {index}: cannot decode")
                continue
            if image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            yield FrameItem(path, index, t, image=image)
    finally:
        cap.release()


def _iter_video(src: Source, start, stop, step, fps, backend,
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
        thread only, as :func:`iter_segment` does: slower for a whole video, quicker to a
        few frames (the decoder stops once their packets are in).
    """
    _check_selection(start, stop, step)
    if fps is not None and not fps > 0:
        raise ValueError(f"fps: must be positive, got {fps!r}")
    if backend not in ("auto", "pyav", "opencv"):
        raise ValueError(f"backend: must be 'auto', 'pyav' or 'opencv', got {backend!r}")
    if src.kind == "video":
        return _iter_video(src, start, stop, step, fps, backend, threads)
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
