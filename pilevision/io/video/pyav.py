"""Decoding a video with PyAV: which stream to read, its timestamps from a scan of the
packets, and the frames, each with its index in presentation order, its time, and a failed
row for every frame that damage stops or spoils."""

from __future__ import annotations

import bisect
import collections
import logging
from collections.abc import Iterator

from ..sources import FrameItem, _selected
from .pictures import luma as _luma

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

