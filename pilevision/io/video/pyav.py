"""Decoding a video with PyAV: which stream to read, its timestamps from a scan of the
packets, and the frames, each with its index in presentation order, its time, and a failed
row for every frame that damage stops or spoils."""

from __future__ import annotations

import collections
import logging
from collections.abc import Iterator
from dataclasses import dataclass

from ..sources import FrameItem, _selected
from .damage import DamageTracker
from .pictures import luma as _luma
from .timeline import Resets, Timeline, reset_offsets

log = logging.getLogger(__name__)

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
    ``(pts, keyframe_pts, expected, offsets)``, ``expected`` the frames the header lists
    when the file holds fewer (cut short), else ``len(pts)``. Where the timestamps restart
    (recordings joined with ``cat``: the dts goes backwards), each run's pts continue the
    run before (``offsets``: one a run, added to its pts; ``[]`` when none restarts).
    ``container``: the file already opened (about 17 ms an opening for 1080p H.264), read
    to its end and closed here."""
    import av

    runs: list[list[int]] = [[]]
    keys = []
    discarded = 0
    last_dts = None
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
                if Resets.is_new_run(last_dts, packet.dts):
                    runs.append([])
                last_dts = packet.dts if packet.dts is not None else last_dts
                runs[-1].append(int(packet.pts))
                if packet.is_keyframe:
                    keys.append((len(runs) - 1, int(packet.pts)))
        except av.error.FFmpegError:
            pass
        tb, rate = _stream_clock(stream)
    one = round(1 / (rate * tb)) if rate and tb else 1
    offsets = reset_offsets(runs, one)
    if offsets:
        pts = [p + off for run, off in zip(runs, offsets) for p in run]
        keys = [(k, p + offsets[k]) for k, p in keys]
    else:
        pts = runs[0]
    keys = [p for _, p in keys]
    # fewer packets than the header lists: the file is cut short (a recording not closed,
    # a copy not finished); the frames it lost are counted so that they get rows
    expected = max(declared - discarded, len(pts)) if declared > len(pts) + discarded \
        else len(pts)
    return sorted(pts), sorted(set(keys)), expected, offsets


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

    table, offsets = None, ()
    if pts is not None:
        table = list(pts)
    elif lo == 0 and seek_pts is None:
        scan = _scan_packets(path, opened)
        opened = None
        table = scan[0] if scan else None
        if scan and expected is None:
            expected = scan[2]
        if scan and scan[3]:
            offsets = scan[3]
            log.warning("%s: the timestamps restart %d time(s) (recordings joined?): the "
                        "frames after a restart continue the times before it", path,
                        len(offsets) - 1)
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
        timeline = _timeline(container, stream, path, table, lo=lo, t0=t0, fps=fps)
        timeline.resets = Resets(offsets)
        end = hi if stop is None else (stop if hi is None else min(stop, hi))
        rows = _Rows(path, timeline, start, end, step, stream.sample_aspect_ratio)
        tracker = DamageTracker(by_pts=table is not None, after_seek=seek_pts is not None)
        if seek_pts is not None:
            container.seek(seek_pts, stream=stream, backward=True, any_frame=False)
        # The packets of the frames wanted, by pts (with every packet sharing one). Once
        # the last of them has gone to the decoder, the frames it still holds back (its
        # reorder delay) are drained from it, instead of being pushed out by the next
        # keyframe's packets: those were decoded for nothing at the end of every chunk
        # (about 45 ms a chunk, 1080p H.264). Only when decoding on this thread: a
        # frame-threaded decoder drained with damaged data in it gave no frames and no
        # error (rows lost) or failed intact frames.
        wanted = None
        if end is not None and table is not None and end > lo and thread_type == "NONE":
            every = collections.Counter(table)
            wanted = {p: every[p] for p in table[:int(end) - lo]}
        done, broken = yield from _decode(container, stream, rows, tracker,
                                          after_seek=seek_pts is not None,
                                          threaded=thread_type != "NONE", wanted=wanted)
        n_table = timeline.n_table
        if tracker.errors and not broken:   # damaged frames at the end that never came out
            upto = max(max(tracker.errors) + 1, lo + n_table)
            yield from rows.missing(tracker, upto)
            timeline.covered = max(timeline.covered, upto)
        if expected is not None and expected > lo + n_table and not done:
            # a file cut short: the frames its header lists beyond its data
            last = expected if stop is None else min(expected, stop)
            for j in range(timeline.covered, last):
                if _selected(j, start, stop, step):
                    yield rows.item(j, timeline.pts_of(j), error=(
                        f"{path}: frame {j}: missing: the file ends after "
                        f"{lo + n_table} of the {expected} frames its header lists (cut "
                        "short: a recording not closed, a copy not finished)"))
    finally:
        container.close()


def _timeline(container, stream, path, table, *, lo, t0, fps) -> Timeline:
    """The timeline of a decode of ``stream``: its clock, a raw stream's frame rate, a
    slow-motion video's capture rate."""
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
    return Timeline(table, lo=lo, t0=t0, time_base=tb, rate=rate, table_times=table_times,
                    fps=fps, slow=slow)


@dataclass
class _Rows:
    """The rows of one decode: frame items, failed or not, for the frames selected
    (``start <= frame < end``, every ``step``-th), with the timeline's times."""

    path: str
    timeline: Timeline
    start: int | None
    end: int | None
    step: int
    sar: object = None                 # the pixels' aspect ratio (None or 1: square)

    def selected(self, index: int) -> bool:
        return _selected(index, self.start, self.end, self.step)

    def item(self, index: int, p, image=None, error=None) -> FrameItem:
        return FrameItem(self.path, index, self.timeline.time_s(index, p), image=image,
                         error=error)

    def damaged(self, index: int, p, why: str) -> FrameItem:
        return self.item(index, p, error=f"{self.path}: frame {index}: damaged: {why}")

    def missing(self, tracker: DamageTracker, upto: int) -> Iterator[FrameItem]:
        """Failed rows for the frames from ``covered`` to ``upto`` that did not come out
        (their held errors, or the damage nearby)."""
        tl = self.timeline
        nearby = tracker.nearby()
        for j in range(tl.covered, upto if self.end is None else min(upto, self.end)):
            exc = tracker.take_error(j)
            if self.selected(j):
                why = exc if exc is not None else (
                    f"not decoded (damaged data nearby: {nearby})" if nearby
                    else "not decoded")
                yield self.item(j, tl.pts_of(j), error=f"{self.path}: frame {j}: {why}")

    def frame(self, tracker: DamageTracker, frame, pts, index: int,
              at_start: bool) -> Iterator[FrameItem]:
        """The row of decoded frame ``frame`` (its pts on the timeline: ``pts``) at
        ``index`` (not yet covered), after those of the frames before it that never came
        out. ``at_start``: the first frame of a decode from the start of the file."""
        tl = self.timeline
        if index > tl.covered and tracker.damaged:
            yield from self.missing(tracker, index)
        elif index > tl.covered and at_start:
            # a recording that starts after a keyframe (an IP camera's capture, a cut
            # without re-encoding or edit list): the frames before the first one the
            # decoder can start from never come out
            for j in range(tl.covered, index):
                if self.selected(j):
                    yield self.item(j, tl.pts_of(j), error=(
                        f"{self.path}: frame {j}: not decodable: the stream starts "
                        "without the keyframe it is predicted from"))
        tracker.take_error(index)
        tl.covered = index + 1
        selected = self.selected(index)
        if frame.is_corrupt:
            tracker.corrupt(index, pts)
            if selected:
                yield self.damaged(index, pts,
                                   "the decoder reports damaged data in it (concealed)")
            return
        why = tracker.verdict(pts, frame.key_frame)
        if why is not None:
            if selected:
                yield self.damaged(index, pts, why)
            return
        if selected:
            yield self.item(index, pts, image=_luma(frame, self.sar))


def _decode(container, stream, rows: _Rows, tracker: DamageTracker, *, after_seek: bool,
            threaded: bool, wanted: dict | None):
    """Feed the packets to the decoder and yield the rows of the frames that come out, up
    to ``rows.end`` (or, with ``wanted``, until its packets are in: the decoder is drained
    then). Returns ``(done, broken)``: the end was reached, the container broke."""
    import av

    tl, path, end = rows.timeline, rows.path, rows.end
    first = True
    done = broken = flushed = False
    packets = container.demux(stream)
    while not done and not flushed:
        try:
            packet = next(packets)
        except StopIteration:
            break
        except av.error.FFmpegError as exc:     # broken container: stop this source
            yield rows.item(tl.counter, None, error=f"{path}: frame {tl.counter}: demux: {exc}")
            tl.covered = max(tl.covered, tl.counter + 1)
            broken = True
            break
        if packet.size:
            tl.slot(packet.dts)
        pts = tl.resets.packet(packet.pts, packet.dts, counted=bool(packet.size) and not
                               getattr(packet, "is_discard", False))
        if wanted and pts in wanted:
            wanted[pts] -= 1
            if not wanted[pts]:
                del wanted[pts]
            flushed = not wanted
        tracker.fed(pts, packet.is_keyframe)
        try:
            frames = packet.decode()
        except av.error.FFmpegError as exc:
            index = tl.index_of(pts)
            tl.counter = index + 1
            n_threads = stream.codec_context.thread_count   # (known once decoding)
            tracker.refused(index, pts, covered=tl.covered, reason=str(exc),
                            lag=n_threads if threaded and n_threads > 1 else 0)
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
            if tl.dropped:
                # where the lost frame was is not known here (an AVI's frame pts are
                # decode slots, for some codecs out of order): said, not placed
                log.warning("%s: %d frame(s) missing from the file (dropped by the "
                            "recording) near frame %d: the later frames' numbers and times "
                            "are early by as many; re-mux it (to MKV or MP4) with "
                            "timestamps, or check the recording", path, tl.dropped,
                            tl.counter)
                tl.dropped = 0
            pts = tl.resets.frame(frame.pts)
            index = tl.index_of(pts)
            if first and after_seek and index > tl.lo:
                raise _SeekMissed(index)
            was_first, first = first, False
            tl.counter = index + 1
            if end is not None and index >= end:
                done = True
                break
            if index < tl.covered:
                continue
            yield from rows.frame(tracker, frame, pts, index, was_first and not after_seek)
        if drain_error is not None and (end is None or tl.covered < end):
            tracker.errors.setdefault(tl.covered, drain_error)   # the frames still held
    return done, broken


class _SeekMissed(Exception):
    """Seeking landed after the wanted frame (the caller decodes from the start instead)."""

