"""Cutting a video into runs of frames that parallel workers decode on their own (each from
a keyframe), and decoding one such run with the same indices and times as a full decode."""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass

from ..sources import FrameItem, _check_selection
from .pyav import _iter_video_pyav, _scan_packets, _SeekMissed

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class VideoChunk:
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
    #: the last chunk of a file cut short: the frames its header lists (rows for the
    #: lost ones after the chunk's own)
    expected: int | None = None

    def starting_at(self, begin: int) -> VideoChunk:
        """The same chunk (same keyframe to seek to) from a later first frame."""
        begin = max(self.begin, min(int(begin), self.end))
        return dataclasses.replace(self, begin=begin,
                                   pts=self.pts[begin - self.begin:])


def split_video(path: str | os.PathLike, *, begin: int = 0, end: int | None = None,
                n_parts: int = 8, min_frames: int = 16,
                max_frames: int | None = None, taper: bool = False) -> list[VideoChunk]:
    """Cut ``begin <= frame < end`` of a video into about ``n_parts`` independently
    decodable chunks (at least ``min_frames`` each; with ``max_frames``, more parts when
    needed so that none is much longer: a chunk ends at the first keyframe after
    ``max_frames``). ``taper``: chunks shrink towards the end (each ends at the first
    keyframe after ``2 / n_parts`` of the frames still to cut, or ``min_frames``), so that
    parallel workers taking them in turn finish together instead of one decoding the last
    long chunk alone (500 frames, 2 workers: 7 chunks of 72 frames left one worker 72
    frames of work after the other had finished).

    Reads the packets only (no decoding) to find the keyframes; cuts are made at keyframes
    only (so no frame is decoded twice), hence a video with one keyframe gives one chunk.
    Returns ``[]`` when the video has no usable timestamps, or is an MPEG transport stream
    (.ts, .mts, .m2ts: seeking in it lands after the keyframe asked for, so every chunk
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
    table, keys, expected, offsets = scan
    if offsets:                     # timestamps that restart: seeking cannot place frames
        return []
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
    chunks = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        before = [p for k, p in key_idx if k <= a]
        seek = before[-1] if before and a > 0 else None
        chunks.append(VideoChunk(path, a, b, seek, table[0], tuple(table[a:b]),
                                     expected if b == n and expected > n else None))
    return chunks


def iter_chunk(seg: VideoChunk, *, start: int | None = None, stop: int | None = None,
                 step: int = 1, fps: float | None = None,
                 threads: bool = False) -> Iterator[FrameItem]:
    """The frames of one :class:`VideoChunk` (selection as for :func:`iter_source`);
    the same frames, indices and times as a full decode of the video.

    ``threads=False`` decodes in the calling thread only: chunks are decoded by parallel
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
