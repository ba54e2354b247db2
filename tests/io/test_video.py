"""Frame sources: videos read against the arrays they were written from and the same frames
read as images; folders, globs, frame selection, times, corrupt and non-image frames."""

from __future__ import annotations

import dataclasses
import os
from fractions import Fraction

import av
import cv2
import numpy as np
import pytest
from support import RATE, H, N, W, make_frames, write_folder, write_video

from pilevision.errors import ImageReadError
from pilevision.io.video import expand_inputs, iter_frames, natural_key, read_grey

pytestmark = pytest.mark.video


def test_natural_key_orders_numbers_by_value():
    names = ["frame10.png", "frame2.png", "frame1.png", "Frame3.png"]
    assert sorted(names, key=natural_key) == ["frame1.png", "frame2.png", "Frame3.png",
                                              "frame10.png"]
    # digits that are not decimal (superscripts) are text, not numbers
    assert sorted(["a1\u00b22.png", "a1.png"], key=natural_key) == ["a1.png", "a1\u00b22.png"]


def test_ffv1_video_equals_arrays_and_image_folder(tmp_path):
    frames = make_frames()
    write_video(tmp_path / "v.mkv", frames)
    paths = write_folder(tmp_path / "imgs", frames)
    video = list(iter_frames(tmp_path / "v.mkv"))
    images = list(iter_frames(tmp_path / "imgs"))
    assert [it.frame for it in video] == list(range(N))
    assert [it.frame for it in images] == list(range(N))
    for it, im, f, p in zip(video, images, frames, paths):
        assert it.ok and im.ok and it.image.dtype == np.uint8 and it.image.shape == (H, W)
        np.testing.assert_array_equal(it.image, f)          # FFV1 is lossless
        np.testing.assert_array_equal(it.image, im.image)   # reader == image reader
        np.testing.assert_array_equal(read_grey(p), f)
        assert im.path == p
    # container timestamps: 10 fps
    np.testing.assert_allclose([it.time_s for it in video], np.arange(N) / RATE, atol=1e-9)
    assert {it.source for it in video} == {str(tmp_path / "v.mkv")}


@pytest.mark.parametrize("name, codec, pix_fmt, options, mean_tol, p99_tol", [
    # lossy: mean and 99th-percentile error in grey levels; measured on this 64x48 pattern
    # (the sharp frame-number bar rings in 8x8 DCT blocks): MJPEG/MPEG-4 ~3.4-4.5 mean,
    # 15-28 p99; H.264 at crf 10 ~0.5 mean, 2 p99. A neighbouring frame is ~22 levels off.
    ("v.avi", "mjpeg", "yuvj420p", {"qscale": "2"}, 5.0, 25),
    ("v.mov", "mjpeg", "yuvj422p", {"qscale": "2"}, 5.0, 25),
    ("v.mp4", "libx264", "yuv420p", {"crf": "10"}, 1.0, 4),
    ("v.mkv", "mpeg4", "yuv420p", {"qscale": "2"}, 6.0, 40),
])
def test_lossy_video_matches_arrays_within_tolerance(tmp_path, name, codec, pix_fmt,
                                                     options, mean_tol, p99_tol):
    frames = make_frames()
    write_video(tmp_path / name, frames, codec=codec, pix_fmt=pix_fmt, options=options)
    items = list(iter_frames(tmp_path / name))
    assert [it.frame for it in items] == list(range(N))
    np.testing.assert_allclose([it.time_s for it in items], np.arange(N) / RATE, atol=1e-6)
    for it, f in zip(items, frames):
        d = np.abs(it.image.astype(float) - f)
        assert d.mean() < mean_tol and np.percentile(d, 99) <= p99_tol, (it.frame, d.mean())
        # the frame is the right one: much closer to its own array than to a neighbour's
        other = frames[(it.frame + 3) % N]
        assert d.mean() < np.abs(it.image.astype(float) - other).mean()


def test_opencv_fallback_reads_same_frames(tmp_path):
    frames = make_frames()
    write_video(tmp_path / "v.avi", frames, codec="mjpeg", pix_fmt="yuvj420p",
                options={"qscale": "2"})
    src = expand_inputs(tmp_path / "v.avi")[0]
    from pilevision.io.video import iter_source
    a = list(iter_source(src, backend="pyav"))
    b = list(iter_source(src, backend="opencv"))
    assert [i.frame for i in a] == [i.frame for i in b] == list(range(N))
    np.testing.assert_allclose([i.time_s for i in b], np.arange(N) / RATE, atol=1e-6)
    for x, y in zip(a, b):
        # OpenCV goes through BGR and back: at most a couple of grey levels apart
        assert np.abs(x.image.astype(int) - y.image).max() <= 3


def test_selection_and_fps(tmp_path):
    frames = make_frames()
    write_video(tmp_path / "v.mkv", frames)
    write_folder(tmp_path / "imgs", frames)
    for inp in (tmp_path / "v.mkv", tmp_path / "imgs"):
        items = list(iter_frames(inp, start=2, stop=11, step=3))
        assert [it.frame for it in items] == [2, 5, 8]
        for it in items:
            np.testing.assert_array_equal(it.image, frames[it.frame])
        items = list(iter_frames(inp, fps=4.0, stop=3))
        np.testing.assert_allclose([it.time_s for it in items], [0, 0.25, 0.5])
    # an image folder without fps: time is the index
    assert [it.time_s for it in iter_frames(tmp_path / "imgs", stop=3)] == [0.0, 1.0, 2.0]
    with pytest.raises(ValueError, match="step"):
        list(iter_frames(tmp_path / "imgs", step=0))
    with pytest.raises(ValueError, match="fps"):
        list(iter_frames(tmp_path / "imgs", fps=-1))


def _textured(n, h=144, w=256):
    """Frames with grain-like texture (packets large enough to damage in the middle)."""
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (h + 2 * n, w), dtype=np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    return [np.clip(0.5 * base[2 * i:2 * i + h] + 60 * np.sin(xx / 9 + i / 3) + 60, 0,
                    255).astype(np.uint8) for i in range(n)]


def _damaged_copy(src, dst, packets, fill=0):
    """``src`` re-muxed with 2 % of the bytes of the given packets (past their first 64,
    and a third in) overwritten: zeros (``fill``; an unreadable sector of an SD card) or,
    with ``fill=None``, random bytes (bit errors; these often decode without a complaint
    from the decoder, and then cannot be told from a good frame)."""
    rng = np.random.default_rng(0)
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        ist = inp.streams.video[0]
        ost = out.add_stream_from_template(ist)
        for k, pk in enumerate([q for q in inp.demux(ist) if q.size]):
            b = bytearray(bytes(pk))
            if k in packets:
                lo, m = 64 + (len(b) - 64) // 3, max(16, len(b) // 50)
                b[lo:lo + m] = (bytes([fill]) * m if fill is not None
                                else rng.integers(0, 256, m, dtype=np.uint8).tobytes())
            q = av.Packet(bytes(b))
            q.pts, q.dts, q.time_base, q.is_keyframe, q.stream = (pk.pts, pk.dts,
                                                                  pk.time_base,
                                                                  pk.is_keyframe, ost)
            out.mux(q)


@pytest.mark.parametrize("codec, pix_fmt, options, ext, bad, after", [
    ("libx264", "yuv420p", {"g": "8", "bf": "0", "crf": "18", "threads": "1"}, "mp4", 3,
     range(4, 8)),
    ("mjpeg", "yuvj420p", {"qscale": "2"}, "avi", 3, ())])
def test_damage_the_decoder_conceals_fails_the_frames_it_reaches(tmp_path, codec, pix_fmt,
                                                                 options, ext, bad, after):
    """A decoder conceals damaged data and outputs the frame, patched from its neighbours
    (on rendered piles v came out 6-28 % off, status ok): the frame it marks corrupt or
    logs an error for gets a failed row saying so, and so do the frames predicted from it
    up to the next keyframe (H.264, keyframes every 8 frames); the others are read as from
    the undamaged file, whole or in segments."""
    from pilevision.io.video import iter_chunk, split_video
    frames = _textured(16)
    write_video(tmp_path / f"src.{ext}", frames, codec=codec, pix_fmt=pix_fmt,
                options=options)
    _damaged_copy(tmp_path / f"src.{ext}", tmp_path / f"bad.{ext}", {bad})
    clean = list(iter_frames(tmp_path / f"src.{ext}"))
    assert all(it.ok for it in clean)
    items = list(iter_frames(tmp_path / f"bad.{ext}"))
    assert [it.frame for it in items] == list(range(16))
    failed = {it.frame for it in items if not it.ok}
    assert failed == {bad, *after}
    assert "damaged" in items[bad].error and f"frame {bad}" in items[bad].error
    for k in after:
        assert f"frame {bad}" in items[k].error, items[k].error
    for a, b in zip(items, clean):
        if a.ok:
            np.testing.assert_array_equal(a.image, b.image)
    segs = split_video(tmp_path / f"bad.{ext}", n_parts=3)
    if len(segs) > 1:
        parts = [it for s in segs for it in iter_chunk(s)]
        assert {it.frame for it in parts if not it.ok} == failed


def test_corrupt_frame_in_video_is_an_error_item_and_reading_goes_on(tmp_path):
    frames = make_frames()
    write_video(tmp_path / "v.avi", frames, codec="mjpeg", pix_fmt="yuvj420p",
                options={"qscale": "2"}, corrupt={5})
    items = list(iter_frames(tmp_path / "v.avi"))
    assert [it.frame for it in items] == list(range(N))
    assert [it.ok for it in items] == [i != 5 for i in range(N)]
    assert "frame 5" in items[5].error and items[5].image is None
    assert items[5].time_s == pytest.approx(0.5)
    assert np.abs(items[6].image.astype(float) - frames[6]).mean() < 3


def test_folder_natural_order_non_image_and_sidecars(tmp_path):
    frames = make_frames(11)
    folder = tmp_path / "imgs"
    write_folder(folder, frames, pattern="f{}.png")          # f0 ... f10
    (folder / "f3.png").write_text("this is not a png")      # corrupt frame 3
    (folder / "f10.json").write_text("{}")                   # sidecar: not a frame
    (folder / ".hidden.png").write_bytes(b"")
    items = list(iter_frames(folder))
    assert [os.path.basename(it.path) for it in items] == [f"f{i}.png" for i in range(11)]
    assert [it.ok for it in items] == [i != 3 for i in range(11)]
    assert "f3.png" in items[3].error
    np.testing.assert_array_equal(items[10].image, frames[10])
    lazy = list(iter_frames(folder, lazy=True))
    assert all(it.image is None for it in lazy)
    np.testing.assert_array_equal(lazy[10].load(), frames[10])
    with pytest.raises(ImageReadError, match="f3.png"):
        lazy[3].load()


def test_sixteen_bit_images_keep_their_depth(tmp_path):
    f = (np.arange(H * W, dtype=np.uint16).reshape(H, W) * 20)
    folder = tmp_path / "d"
    folder.mkdir()
    cv2.imwrite(str(folder / "a1.png"), f)
    (it,) = list(iter_frames(folder))
    assert it.image.dtype == np.uint16
    np.testing.assert_array_equal(it.image, f)


def test_globs_several_inputs_and_loose_files(tmp_path):
    frames = make_frames(4)
    paths = write_folder(tmp_path / "imgs", frames)
    write_video(tmp_path / "v.mkv", frames)
    srcs = expand_inputs([str(tmp_path / "imgs" / "frame*.png"), tmp_path / "v.mkv"])
    assert [(s.kind, len(s.paths)) for s in srcs] == [("images", 4), ("video", 1)]
    # shell-expanded files in lexical order: one natural-order sequence per folder
    srcs = expand_inputs(sorted(paths + [str(tmp_path / "v.mkv")]))
    assert [s.kind for s in srcs] == ["images", "video"]
    assert list(srcs[0].paths) == paths
    items = list(iter_frames([tmp_path / "imgs", tmp_path / "v.mkv"]))
    assert len(items) == 8 and [it.frame for it in items] == [0, 1, 2, 3] * 2
    with pytest.raises(ImageReadError, match="nope"):
        expand_inputs([tmp_path / "nope.mp4"])
    with pytest.raises(ImageReadError, match="matches no files"):
        expand_inputs([str(tmp_path / "*.tif")])
    with pytest.raises(ValueError, match="inputs"):
        expand_inputs([])


def test_sidecars_names_and_inputs_given_twice(tmp_path, monkeypatch):
    frames = make_frames(4)
    paths = write_folder(tmp_path / "imgs", frames)
    for p in paths:                                  # synth writes truth beside each image
        open(p[:-4] + ".json", "w").write("{}")
    (tmp_path / "imgs" / ".thumb.png").write_bytes(b"x")
    write_video(tmp_path / "v.mkv", frames)
    monkeypatch.chdir(tmp_path)
    # a glob and a shell-expanded list skip sidecars and hidden files, as a folder does
    for inp in (["imgs/*"], sorted(str(p) for p in (tmp_path / "imgs").iterdir())):
        srcs = expand_inputs(inp)
        assert len(srcs) == 1 and list(srcs[0].paths) == [p.replace(str(tmp_path) + "/", "")
                                                          if not inp[0].startswith("/") else p
                                                          for p in paths], inp
    with pytest.raises(ImageReadError, match="no video or image among the inputs"):
        expand_inputs(["imgs/frame0.json", "imgs/.thumb.png"])
    # one spelling per input: 'imgs/' and './imgs' are 'imgs'
    assert [s.name for s in expand_inputs(["imgs/"])] == ["imgs"]
    assert [s.name for s in expand_inputs(["./imgs"])] == ["imgs"]
    # given twice, or a folder and a file inside it: read once, the frames in order
    srcs = expand_inputs(["imgs", "imgs/frame3.png", "v.mkv", "./v.mkv", "imgs/"])
    assert [(s.name, s.kind, len(s.paths)) for s in srcs] == [("imgs", "images", 4),
                                                              ("v.mkv", "video", 1)]
    items = list(iter_frames(["imgs/frame3.png", "imgs"]))
    assert [it.frame for it in items] == [0, 1, 2, 3]
    np.testing.assert_array_equal(items[3].load(), frames[3])


def test_unopenable_video_is_one_error_item(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all" * 10)
    items = list(iter_frames(bad))
    assert len(items) == 1 and not items[0].ok and "bad.mp4" in items[0].error
    assert "FFmpeg: " in items[0].error and "Invalid data" in items[0].error  # its reason
    empty = tmp_path / "empty.mp4"                 # a recording that never started
    empty.write_bytes(b"")
    items = list(iter_frames(empty))
    assert len(items) == 1 and items[0].error.endswith("the file is empty (0 bytes)")


def test_streaming_decodes_lazily(tmp_path):
    write_video(tmp_path / "v.mkv", make_frames())
    it = iter_frames(tmp_path / "v.mkv")
    first = next(it)
    assert first.frame == 0
    it.close()                  # a generator: nothing else was decoded or held


@pytest.mark.parametrize("codec, pix_fmt, options, n_parts, n_segs", [
    ("libx264", "yuv420p", {"crf": "18", "g": "5", "bf": "2"}, 4, 4),   # B-frames, GOP 5
    ("libx264", "yuv420p", {"crf": "18", "g": "7", "bf": "3"}, 3, 3),
    ("libx264", "yuv420p", {"crf": "18"}, 3, 1),    # one keyframe: no cut
    ("mjpeg", "yuvj420p", {"qscale": "2"}, 5, 5),   # intra only, with a corrupt frame
])
def test_video_chunks_decode_the_same_frames_as_one_pass(tmp_path, codec, pix_fmt,
                                                           options, n_parts, n_segs):
    from pilevision.io.video import iter_chunk, split_video

    frames = make_frames(40)
    path = tmp_path / "v.mkv"
    write_video(path, frames, codec=codec, pix_fmt=pix_fmt, options=options,
                corrupt={17} if codec == "mjpeg" else ())
    whole = list(iter_frames(path))
    segs = split_video(path, n_parts=n_parts, min_frames=4)
    assert len(segs) == n_segs and segs[0].begin == 0 and segs[-1].end == 40
    assert all(s.seek_pts is not None for s in segs[1:])
    assert all(a.end == b.begin for a, b in zip(segs[:-1], segs[1:]))
    parts = [it for seg in segs for it in iter_chunk(seg)]
    assert [(i.frame, i.time_s, i.ok) for i in parts] == [(i.frame, i.time_s, i.ok)
                                                         for i in whole]
    for a, b in zip(parts, whole):
        if b.ok:
            np.testing.assert_array_equal(a.image, b.image)
    # the selection applies across segments exactly as in one pass
    sel = [it.frame for seg in split_video(path, begin=3, end=31, n_parts=n_parts,
                                           min_frames=4)
           for it in iter_chunk(seg, start=3, stop=31, step=4)]
    assert sel == list(range(3, 31, 4))


def _zero_packets(src, dst, frames, same_pts=None) -> None:
    """Copy a video, zeroing the packets of the given frames (by presentation order);
    ``same_pts=(i, j)``: frame j's packet gets frame i's pts (a careless muxer)."""
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        ist = inp.streams.video[0]
        ost = out.add_stream_from_template(ist)
        packets = [p for p in inp.demux(ist) if p.size]
        order = sorted(p.pts for p in packets)
        for p in packets:
            k = order.index(p.pts)
            if k in frames:
                q = av.Packet(bytes(p.size))
                q.pts, q.dts, q.time_base = p.pts, p.dts, p.time_base
                p = q
            if same_pts and k == same_pts[1]:
                p.pts = order[same_pts[0]]
            p.stream = ost
            out.mux(p)


def test_a_run_of_frames_ends_without_decoding_past_it(tmp_path):
    """H.264 with B-frames: the decoder holds its last frames back until more packets
    come. A run's last frames were pushed out by decoding the next keyframe's packets:
    wasted work at the end of every worker's segment (about 45 ms a 1080p segment), and
    damage there failed the run's own intact frames (6 and 7 below, "predicted from a
    frame that could not be decoded"). They are now drained from the decoder once the
    run's packets are in (decoding on one thread, as the workers' segments do)."""
    from pilevision.io.video import expand_inputs, iter_chunk, iter_source, split_video

    clean, bad = tmp_path / "clean.mp4", tmp_path / "bad.mp4"
    write_video(clean, make_frames(24), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "18", "bf": "3", "g": "8"})
    _zero_packets(clean, bad, {8})                 # the second keyframe is damaged
    truth = {it.frame: it.image for it in iter_frames(clean)}
    # (cut where the undamaged file has its keyframes: the zeroed packet lost its flag)
    segs = [dataclasses.replace(s, path=str(bad))
            for s in split_video(clean, n_parts=3, min_frames=1, max_frames=4)]
    assert [(s.begin, s.end) for s in segs] == [(0, 8), (8, 16), (16, 24)]
    one_pass = iter_source(expand_inputs(bad)[0], stop=8, threads=False)
    for items in (list(iter_chunk(segs[0])), list(one_pass)):
        assert [it.frame for it in items] == list(range(8))
        assert all(it.ok for it in items), [it.error for it in items if not it.ok]
        for it in items:
            np.testing.assert_array_equal(it.image, truth[it.frame])
    # the damaged keyframe's own segment still says so
    assert not next(iter_chunk(segs[1])).ok


def _signature(items):
    import hashlib
    return [(it.frame, it.ok, hashlib.md5(it.image.tobytes()).hexdigest() if it.ok else None)
            for it in items]


def test_a_run_drained_early_keeps_frames_sharing_a_pts_and_float_bounds(tmp_path):
    """Two packets with one pts (frames 13 and 14): a run ending at 14 waits for both
    before draining the decoder (drained after the first, frame 13 came out ok with
    frame 14's picture). A float stop (5.0) is a stop like 5."""
    from pilevision.io.video import expand_inputs, iter_source

    clean, dup = tmp_path / "clean.mp4", tmp_path / "dup.mp4"
    write_video(clean, make_frames(30), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "20", "bf": "1", "g": "8", "preset": "veryfast"})
    _zero_packets(clean, dup, set(), same_pts=(13, 14))
    src = expand_inputs(dup)[0]
    whole = _signature(iter_source(src, threads=False))
    assert _signature(iter_source(src, stop=14, threads=False)) == whole[:14]
    five = list(iter_source(expand_inputs(clean)[0], stop=5.0, threads=False))
    assert [it.frame for it in five] == list(range(5)) and all(it.ok for it in five)


def test_frame_threaded_decoding_is_not_drained_early(tmp_path, monkeypatch):
    """FFmpeg's frame threads (what a decoder on a machine of several cores uses): drained
    with a damaged packet still in it, the decoder gave no frames and no error (frames 8-10
    of a stop at 11 had no rows) or failed intact ones. Threaded runs decode on as before:
    every selected frame has a row, and the intact ones before the damage are ok."""
    from pilevision.io.video import iter_frames

    opened = av.open

    def threaded(*a, **k):              # three decoder threads, whatever the machine
        c = opened(*a, **k)
        for s in c.streams.video:
            s.codec_context.thread_count = 3
        return c

    clean, bad = tmp_path / "clean.mp4", tmp_path / "bad.mp4"
    write_video(clean, make_frames(30), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "20", "bf": "3", "g": "10",
                         "x264-params": "b-pyramid=normal:b-adapt=0:scenecut=0"})
    _zero_packets(clean, bad, {10})                # the keyframe at 10
    truth = {f: sig for f, _, sig in _signature(iter_frames(clean))}
    monkeypatch.setattr(av, "open", threaded)
    for stop in (10, 11, 12):
        items = list(iter_frames(bad, stop=stop))
        assert [it.frame for it in items] == list(range(stop))
        assert all(ok for _, ok, _ in _signature(items[:8]))
        assert all(sig == truth[f] for f, ok, sig in _signature(items) if ok)


def test_long_videos_are_cut_into_short_segments(tmp_path):
    """A segment's rows come back together: however long the video and few the parts
    asked for, max_frames keeps each to about that many frames (cut at keyframes)."""
    from pilevision.io.video import split_video

    path = tmp_path / "v.mkv"
    write_video(path, make_frames(60), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "18", "g": "5"})
    assert len(split_video(path, n_parts=1, min_frames=4)) == 1
    segs = split_video(path, n_parts=1, min_frames=4, max_frames=12)
    lengths = [s.end - s.begin for s in segs]
    assert sum(lengths) == 60 and max(lengths) <= 12 + 5 and len(segs) >= 4, lengths


def test_tapered_segments_let_parallel_workers_finish_together(tmp_path):
    """Equal segments taken in turn by 2 workers leave one of them decoding the last
    segment alone (7 segments: 4 for one, 3 for the other); tapered segments shrink
    towards the end, so that both finish together, and decode the same frames as one
    pass."""
    import heapq

    from pilevision.io.video import iter_chunk, split_video

    path = tmp_path / "v.mkv"
    write_video(path, make_frames(70), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "18", "g": "5"})

    def makespan(segs, workers=2):
        done = [0] * workers
        for seg in segs:           # each segment to the first worker free
            heapq.heapreplace(done, done[0] + seg.end - seg.begin)
        return max(done)

    even = split_video(path, n_parts=8, min_frames=4, max_frames=10)
    tapered = split_video(path, n_parts=8, min_frames=4, max_frames=10, taper=True)
    lengths = [s.end - s.begin for s in tapered]
    assert sum(lengths) == 70 and lengths[-1] <= 5 and lengths[0] >= lengths[-1]
    assert makespan(even) == 40                      # 7 segments of 10: 4 to one worker
    assert makespan(tapered) == 35                   # the ideal: half of the 70 frames
    parts = [(i.frame, i.time_s) for seg in tapered for i in iter_chunk(seg)]
    assert parts == [(i.frame, i.time_s) for i in iter_frames(path)]


def test_a_frame_the_decoder_drops_still_gets_a_row(tmp_path):
    """MPEG-4 part 2: a zeroed packet makes the decoder drop that frame silently (its
    error comes on another packet). Every frame gets a row, the lost one failed; so are
    the frames predicted from it up to the next keyframe (none here): decoded against
    the frame before the lost one they are 6-8 DN off the undamaged file's on average
    (they were ok rows before)."""
    frames = make_frames(12)
    p = tmp_path / "m4.mp4"
    write_video(p, frames, codec="mpeg4", pix_fmt="yuv420p", corrupt={5})
    items = list(iter_frames(p))
    assert [it.frame for it in items] == list(range(12))
    bad = [it.frame for it in items if it.error is not None]
    assert bad == list(range(5, 12)) and "frame 5" in items[5].error
    assert all("could not be decoded" in items[k].error for k in range(6, 12))
    assert all(it.image is not None for it in items if it.error is None)
    # with --step, only the selected frames, the lost one among them
    assert [(it.frame, it.error is None) for it in iter_frames(p, step=5)] == \
        [(0, True), (5, False), (10, False)]


def _write_timed(path, frames, pts, time_base, codec="ffv1", pix_fmt="gray", rate=RATE,
                 options=None):
    """Encode grey arrays at the given pts (a variable frame rate)."""
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=rate, options=options or {})
        s.width, s.height, s.pix_fmt = W, H, pix_fmt
        s.time_base = s.codec_context.time_base = time_base
        for f, t in zip(frames, pts):
            vf = av.VideoFrame.from_ndarray(f, format="gray")
            vf.pts, vf.time_base = t, time_base
            for pk in s.encode(vf):
                c.mux(pk)
        for pk in s.encode():
            c.mux(pk)


@pytest.mark.parametrize("case", ["gap", "jitter", "burst"])
def test_variable_frame_rate_keeps_every_frame_in_order(tmp_path, case):
    """Phones record at a variable rate: every frame is read, its index its position in
    presentation order (no two frames share one, none is dropped), its time its own."""
    frames = make_frames(12)
    tb = Fraction(1, 1000)
    pts = {"gap": [100 * i if i < 4 else 100 * (i + 2) for i in range(12)],  # 2 slots empty
           # 10 fps nominal: intervals 60-130 ms; frames 60 ms apart round to one slot
           "jitter": [0, 100, 170, 230, 330, 460, 530, 640, 700, 800, 930, 1000],
           # 10 fps, then 30 fps
           "burst": [0, 100, 200, 300, 333, 367, 400, 433, 467, 500, 600, 700]}[case]
    p = tmp_path / "vfr.mkv"
    _write_timed(p, frames, pts, tb)
    items = list(iter_frames(p))
    assert [it.frame for it in items] == list(range(12))
    assert all(it.error is None for it in items)
    for it in items:
        np.testing.assert_array_equal(it.image, frames[it.frame])
    np.testing.assert_allclose([it.time_s for it in items], np.array(pts) / 1000, atol=1e-9)
    # a B-frame H.264 stream at these times, cut into segments: the same frames and times
    from pilevision.io.video import iter_chunk, split_video
    q = tmp_path / "vfr.mp4"
    _write_timed(q, frames, pts, tb, codec="libx264", pix_fmt="yuv420p",
                 options={"crf": "18", "g": "3", "bf": "2"})
    whole = list(iter_frames(q))
    assert [it.frame for it in whole] == list(range(12))
    np.testing.assert_allclose([it.time_s for it in whole], np.array(pts) / 1000, atol=1e-9)
    for it in whole:      # each frame is its own: closest to its array, not a neighbour's
        d = [np.abs(it.image.astype(float) - f).mean() for f in frames]
        assert int(np.argmin(d)) == it.frame
    segs = split_video(q, n_parts=3, min_frames=3)
    assert len(segs) >= 2
    parts = [it for seg in segs for it in iter_chunk(seg)]
    assert [(i.frame, i.time_s) for i in parts] == [(i.frame, i.time_s) for i in whole]


def test_times_start_at_the_first_frame(tmp_path):
    """A stream whose timestamps start at 5 s: frame 0 is at 0 s in both readers."""
    frames = make_frames(6)
    p = tmp_path / "late.mkv"
    _write_timed(p, frames, [50 + i for i in range(6)], Fraction(1, RATE), codec="mjpeg",
                 pix_fmt="yuvj420p", options={"qscale": "2"})
    src = expand_inputs(p)[0]
    from pilevision.io.video import iter_source
    for backend in ("pyav", "opencv"):
        items = list(iter_source(src, backend=backend))
        assert [it.frame for it in items] == list(range(6)), backend
        np.testing.assert_allclose([it.time_s for it in items], np.arange(6) / RATE,
                                   atol=1e-6, err_msg=backend)


def _set_display_matrix(path, a, b, c, d, tx, ty):
    """Patch an MP4's track header matrix (16.16 fixed point), as phones write it."""
    data = bytearray(path.read_bytes())
    i = data.find(b"tkhd")
    assert i > 0 and data[i + 4] == 0            # version 0 box
    m = i + 4 + 40
    data[m:m + 36] = np.array([a, b, 0, c, d, 0, tx, ty, 1 << 30], ">i4").tobytes()
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("turn", [1, 2, 3])
def test_rotated_phone_video_is_read_upright(tmp_path, turn):
    """The stored pixels are the upright frame turned by 90, 180 or 270 degrees, with the
    matrix that tells a player to turn them back: the reader returns the upright frame."""
    one = 1 << 16
    upright = make_frames(3)
    stored = [np.ascontiguousarray(np.rot90(f, turn)) for f in upright]
    h, w = stored[0].shape
    mat = {1: (0, one, -one, 0, h * one, 0), 2: (-one, 0, 0, -one, w * one, h * one),
           3: (0, -one, one, 0, 0, w * one)}[turn]
    _assert_shown_as(tmp_path / "phone.mp4", stored, mat, upright)


def _assert_shown_as(p, stored, mat, shown):
    """Encode ``stored`` with the display matrix ``mat``; the reader returns ``shown``."""
    write_video(p, stored, codec="libx264", pix_fmt="yuv420p", options={"crf": "10"})
    _set_display_matrix(p, *mat)
    items = list(iter_frames(p))
    assert len(items) == len(shown)
    for it, f in zip(items, shown):
        assert it.image.shape == f.shape
        assert np.abs(it.image.astype(float) - f).mean() < 1.5


@pytest.mark.parametrize("case", ["hflip", "vflip", "transpose", "antitranspose"])
def test_mirrored_phone_video_is_read_as_a_player_shows_it(tmp_path, case):
    """A display matrix with a reflection (front cameras mirror): FFmpeg's rotation is
    that of the matrix after a vertical flip, so a horizontal mirror read as a 180 degree
    turn put the frame upside down (every frame failed as "upside down?"). The reader
    returns what a player shows."""
    one = 1 << 16
    shown = make_frames(3)
    h0, w0 = shown[0].shape
    op, mat = {
        "hflip": (lambda f: f[:, ::-1], (-one, 0, 0, one, w0 * one, 0)),
        "vflip": (lambda f: f[::-1], (one, 0, 0, -one, 0, h0 * one)),
        "transpose": (lambda f: f.T, (0, one, one, 0, 0, 0)),
        "antitranspose": (lambda f: f[::-1, ::-1].T, (0, -one, -one, 0, h0 * one,
                                                      w0 * one))}[case]
    _assert_shown_as(tmp_path / "front.mp4", [np.ascontiguousarray(op(f)) for f in shown],
                     mat, shown)


def _write_planes(path, pix_fmt, planes, color_range=None):
    with av.open(str(path), "w") as c:
        s = c.add_stream("ffv1", rate=RATE)
        s.width, s.height, s.pix_fmt = W, H, pix_fmt
        if color_range is not None:
            s.codec_context.color_range = color_range
        for a in planes:
            fr = av.VideoFrame(W, H, pix_fmt)
            p = fr.planes[0]
            buf = np.zeros((H, p.line_size // a.dtype.itemsize), a.dtype)
            buf[:, :W] = a
            p.update(buf.tobytes())
            if color_range is not None:
                fr.color_range = color_range
            for pk in s.encode(fr):
                c.mux(pk)
        for pk in s.encode():
            c.mux(pk)


@pytest.mark.parametrize("bits", [10, 12])
def test_deep_grey_video_is_read_at_full_scale(tmp_path, bits):
    """10- and 12-bit grey video (scientific cameras): uint16 spanning 0-65535, as a
    16-bit image of the same values reads (else the frame looks black)."""
    f = make_frames(1)[0].astype(np.uint16) << (bits - 8)
    p = tmp_path / "deep.mkv"
    _write_planes(p, f"gray{bits}le", [f, f])
    items = list(iter_frames(p))
    assert len(items) == 2 and items[0].image.dtype == np.uint16
    expect = np.rint(f * (65535.0 / ((1 << bits) - 1)))
    np.testing.assert_array_equal(items[0].image, expect)


def test_limited_range_grey_video_is_expanded(tmp_path):
    """Grey flagged limited range (16-235) maps to 0-255, like limited-range YUV."""
    f = make_frames(1)[0]
    y = np.clip(np.rint(16 + f * (219 / 255)), 0, 255).astype(np.uint8)
    p = tmp_path / "tv.mkv"
    _write_planes(p, "gray", [y], color_range=1)
    (it,) = list(iter_frames(p))
    assert np.abs(it.image.astype(int) - f).max() <= 1


def test_camcorder_and_phone_extensions_are_videos(tmp_path):
    frames = make_frames(3)
    for name in ("clip.MTS", "clip.m2ts", "clip.ts", "clip.3gp"):
        p = tmp_path / name
        fmt = "3gp" if name.endswith("3gp") else "mpegts"
        write_video(p, frames, codec="mpeg4" if fmt == "3gp" else "mpeg2video",
                    pix_fmt="yuv420p", fmt=fmt)
        (src,) = expand_inputs(p)
        assert src.kind == "video", name
        items = list(iter_frames(p))
        assert [it.frame for it in items] == [0, 1, 2] and all(it.ok for it in items), name
        if fmt == "mpegts":      # seeking misses in a transport stream: decoded in one go
            from pilevision.io.video import split_video
            assert split_video(p, n_parts=3, min_frames=1) == []


def test_a_clip_trimmed_without_reencoding_starts_at_its_first_shown_frame(tmp_path):
    """A clip cut at a keyframe before its first shown frame (phone galleries, ffmpeg -ss
    -c copy): the edit list hides the frames before it, which are no rows (they were
    'not decoded' failures, with times shifted by them)."""
    frames = make_frames(24)
    src = tmp_path / "whole.mp4"
    write_video(src, frames, codec="libx264", pix_fmt="yuv420p",
                options={"crf": "10", "g": "8", "bf": "2"})
    cut = tmp_path / "trimmed.mp4"
    with av.open(str(src)) as inp, av.open(str(cut), "w") as out:
        ist = inp.streams.video[0]
        ost = out.add_stream_from_template(ist)
        packets = [p for p in inp.demux(ist) if p.size]
        d = int(round(1 / (RATE * ist.time_base)))          # pts per frame
        for p in packets:                                    # from keyframe 8, shown from 11
            if p.dts < 5 * d or p.pts < 8 * d:
                continue
            p.pts -= 11 * d
            p.dts -= 11 * d
            p.stream = ost
            out.mux(p)
    items = list(iter_frames(cut))
    assert [it.frame for it in items] == list(range(13)) and all(it.ok for it in items)
    np.testing.assert_allclose([it.time_s for it in items], np.arange(13) / RATE, atol=1e-6)
    for it in items:
        d = [np.abs(it.image.astype(float) - f).mean() for f in frames]
        assert int(np.argmin(d)) == it.frame + 11


def _nvop(increment: int) -> bytes:
    """An MPEG-4 part 2 'not coded' P-VOP (5-bit time increment at a resolution of 10)."""
    bits = "01" + "0" + "1" + format(increment % 10, "05b") + "1" + "0"
    bits += "0" + "1" * (-(len(bits) + 1) % 8)
    return b"\x00\x00\x01\xb6" + int(bits, 2).to_bytes(len(bits) // 8, "big")


@pytest.mark.parametrize("packed", [False, True])
def test_avi_with_reordered_frames_is_counted(tmp_path, packed):
    """AVI has no real presentation timestamps: with a codec that reorders frames (MPEG-4
    part 2 B-frames) the frames are counted as they come out. DivX 'packed B-frames' (P
    and B in one packet, then an N-VOP placeholder) gave pts 1, 3, 2, 5, 4 ...: 31 of 64
    frames failed and every row was a frame late. Now all in order, none failed."""
    frames = make_frames(20)
    p = tmp_path / "b.avi"
    write_video(p, frames, codec="mpeg4", pix_fmt="yuv420p",
                options={"qscale": "2", "bf": "1", "g": "6"})
    if packed:
        with av.open(str(p)) as c:
            st = c.streams.video[0]
            pk = [(bytes(q), q.is_keyframe, q.time_base) for q in c.demux(st) if q.size]
        vop = [b[b.find(b"\x00\x00\x01\xb6") + 4] >> 6 for b, *_ in pk]   # 2 = B
        out, i = [], 0
        while i < len(pk):
            if i + 1 < len(pk) and vop[i + 1] == 2:
                out += [(pk[i][0] + pk[i + 1][0], pk[i][1]), (_nvop(len(out) + 1), False)]
                i += 2
            else:
                out.append(pk[i][:2])
                i += 1
        j = out[0][0].find(b"\x00\x00\x01\xb6")      # the DivX user data says 'packed'
        out[0] = (out[0][0][:j] + b"\x00\x00\x01\xb2DivX503b1393p" + out[0][0][j:], True)
        q_path = tmp_path / "packed.avi"
        with av.open(str(p)) as c, av.open(str(q_path), "w") as w:
            ost = w.add_stream_from_template(c.streams.video[0])
            for k, (b, key) in enumerate(out):
                q = av.Packet(b)
                q.pts = q.dts = k
                q.time_base, q.stream, q.is_keyframe = pk[0][2], ost, key
                w.mux(q)
        p = q_path
    items = list(iter_frames(p))
    assert [it.frame for it in items] == list(range(20)) and all(it.ok for it in items)
    np.testing.assert_allclose([it.time_s for it in items], np.arange(20) / RATE, atol=1e-6)
    for it in items:
        d = [np.abs(it.image.astype(float) - f).mean() for f in frames]
        assert int(np.argmin(d)) == it.frame


def test_a_raw_stream_is_timed_at_its_codecs_rate(tmp_path, caplog):
    """A raw .h264 or .hevc file (Raspberry Pi and IP cameras write them) stores no
    timestamps; FFmpeg's demuxer invents them at 25 frames/s, so a 4 frames/s clip was
    timed 6.25x fast (u 20.9 cm/s for 3.2). The codec's own rate times it; a raw MJPEG
    stream, which has none, is timed at 25 frames/s with a warning to give --fps."""
    import logging

    frames = make_frames(8)
    write_video(tmp_path / "pi.h264", frames, codec="libx264", pix_fmt="yuv420p", rate=4,
                fmt="h264")
    items = list(iter_frames(tmp_path / "pi.h264"))
    assert [it.frame for it in items] == list(range(8)) and all(it.ok for it in items)
    assert [it.time_s for it in items] == pytest.approx([i / 4 for i in range(8)])
    assert [it.time_s for it in iter_frames(tmp_path / "pi.h264", fps=10)] == \
        pytest.approx([i / 10 for i in range(8)])
    write_video(tmp_path / "cam.mjpeg", frames, codec="mjpeg", pix_fmt="yuvj420p", rate=4,
                fmt="mjpeg", options={"qscale": "2"})
    with caplog.at_level(logging.WARNING, logger="pilevision.io.video"):
        items = list(iter_frames(tmp_path / "cam.mjpeg"))
    assert [it.time_s for it in items] == pytest.approx([i / 25 for i in range(8)])
    assert any("cam.mjpeg" in r.getMessage() and "--fps" in r.getMessage()
               for r in caplog.records)


def test_a_recording_that_starts_after_a_keyframe_gives_rows_to_its_first_frames(tmp_path):
    """A capture that starts mid-GOP (an IP camera's stream, a cut without re-encoding
    or edit list): its first frames are predicted from a keyframe it does not hold and
    never come out. They get failed rows saying so (they had none: the first row was
    frame 5 at 0.5 s); the frames from the first keyframe on are read as they are."""
    frames = _textured(12)
    write_video(tmp_path / "full.mp4", frames, codec="libx264", pix_fmt="yuv420p",
                options={"g": "8", "bf": "0", "crf": "18"})
    with av.open(str(tmp_path / "full.mp4")) as inp, \
            av.open(str(tmp_path / "cut.mp4"), "w") as out:
        ist = inp.streams.video[0]
        ost = out.add_stream_from_template(ist)
        for k, pk in enumerate([q for q in inp.demux(ist) if q.size]):
            if k >= 3:                      # from a P-frame on: no keyframe until frame 8
                pk.stream = ost
                out.mux(pk)
    items = list(iter_frames(tmp_path / "cut.mp4"))
    assert [it.frame for it in items] == list(range(9))
    assert [it.ok for it in items] == [False] * 5 + [True] * 4
    assert all("keyframe" in it.error for it in items[:5])
    assert [it.time_s for it in items] == pytest.approx([i / RATE for i in range(9)])
    whole = list(iter_frames(tmp_path / "full.mp4"))
    for a, b in zip(items[5:], whole[8:]):
        np.testing.assert_array_equal(a.image, b.image)


def _write_hdr(path, signals, trc):
    """10-bit HEVC, limited range, BT.2020, with the transfer ``trc`` flagged (as phones
    record HDR); ``signals``: the transfer's code values in [0, 1]."""
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx265", rate=RATE,
                         options={"crf": "12", "x265-params": "log-level=error"})
        s.height, s.width = signals[0].shape
        s.pix_fmt = "yuv420p10le"
        cc = s.codec_context
        cc.color_range, cc.color_trc, cc.color_primaries, cc.colorspace = 1, trc, 9, 9
        for e in signals:
            fr = av.VideoFrame(e.shape[1], e.shape[0], "yuv420p10le")
            y = np.rint(64 + 876 * e).astype(np.uint16)
            for k, p in enumerate(fr.planes):
                a = y if k == 0 else np.full((p.height, p.width), 512, np.uint16)
                buf = np.zeros((p.height, p.line_size // 2), np.uint16)
                buf[:, :a.shape[1]] = a
                p.update(buf.tobytes())
            fr.color_range, fr.color_trc, fr.color_primaries, fr.colorspace = 1, trc, 9, 9
            for pk in s.encode(fr):
                c.mux(pk)
        for pk in s.encode():
            c.mux(pk)


@pytest.mark.parametrize("trc", [18, 16])
def test_hdr_video_is_read_as_linear_light(tmp_path, trc):
    """HDR phone video (HLG as iPhones record, PQ/HDR10) has a tone curve no --response
    undoes: read as sRGB, v came out 2 % low with z -2.5 on every frame. Its luma is read
    through the inverse curve to linear light (uint16, which response "auto" takes as
    linear): within 2 % of the light that was encoded (HEVC at crf 12)."""
    if "libx265" not in av.codecs_available:
        pytest.skip("no HEVC encoder in this FFmpeg")
    yy, xx = np.mgrid[0:64, 0:128]
    lin = 0.02 + 0.5 * (xx / 127.0) * (0.6 + 0.4 * np.cos(yy / 20.0))   # linear light
    if trc == 18:                                   # HLG's OETF
        a, b, c = 0.17883277, 0.28466892, 0.55991073
        sig = np.where(lin <= 1 / 12, np.sqrt(3 * lin),
                       a * np.log(np.maximum(12 * lin - b, 1e-9)) + c)
    else:                                           # PQ's inverse EOTF, 1000 cd/m2 = 0.1
        m1, m2, c1, c2, c3 = 0.1593017578125, 78.84375, 0.8359375, 18.8515625, 18.6875
        ym = (0.1 * lin) ** m1
        sig = ((c1 + c2 * ym) / (1 + c3 * ym)) ** m2
    _write_hdr(tmp_path / "hdr.mp4", [sig] * 3, trc)
    items = list(iter_frames(tmp_path / "hdr.mp4"))
    assert len(items) == 3 and all(it.ok for it in items)
    got = items[1].image
    assert got.dtype == np.uint16
    rel = np.abs(got / 65535.0 - lin) / lin
    assert np.median(rel) < 0.02 and np.percentile(rel, 95) < 0.05


@pytest.mark.parametrize("name, options", [
    ("cut.avi", {"codec": "mjpeg", "pix_fmt": "yuvj420p", "options": {"qscale": "2"}}),
    ("cut.mp4", {"codec": "libx264", "pix_fmt": "yuv420p",
                 "options": {"g": "4", "bf": "0"},
                 "container_options": {"movflags": "faststart"}})])
def test_a_file_cut_short_gives_rows_to_the_frames_its_header_lists(tmp_path, name,
                                                                    options):
    """A recording not closed or a copy not finished: the header (AVI's, an MP4's index
    at the front) lists more frames than the data holds. Those frames had no rows (the
    run ended ok after the last frame read); they get failed rows saying the file is cut
    short, in one pass and in segments alike."""
    from pilevision.io.video import iter_chunk, split_video
    frames = _textured(16)
    write_video(tmp_path / name, frames, **options)
    data = (tmp_path / name).read_bytes()
    (tmp_path / name).write_bytes(data[:int(0.55 * len(data))])
    items = list(iter_frames(tmp_path / name))
    assert [it.frame for it in items] == list(range(16))
    n_ok = sum(it.ok for it in items)
    assert 4 <= n_ok <= 10 and all(it.ok for it in items[:n_ok])
    # after the good frames all fail: the last packets read are damaged (which frame a
    # threaded decoder names for it varies), the frames beyond the data are "cut short"
    assert not any(it.ok for it in items[n_ok:])
    assert sum("cut short" in it.error for it in items[n_ok:]) >= 16 - n_ok - 3
    assert "cut short" in items[-1].error
    assert [it.time_s for it in items[:n_ok]] == pytest.approx([i / RATE for i in range(n_ok)])
    segs = split_video(tmp_path / name, n_parts=3)
    if len(segs) > 1:
        parts = [it for s in segs for it in iter_chunk(s)]
        assert [(it.frame, it.ok) for it in parts] == [(it.frame, it.ok) for it in items]


def test_android_slow_motion_is_timed_at_its_capture_rate(tmp_path, caplog):
    """Android stores a slow-motion video at its playback rate (30 frames/s) and the rate
    it was captured at in ``com.android.capture.fps`` (240): its times were playback
    times, 8x real time (u 8x too low). They are capture times now, said once; --fps
    still overrides."""
    import logging

    frames = make_frames(6)
    write_video(tmp_path / "slowmo.mp4", frames, codec="libx264", pix_fmt="yuv420p", rate=30)
    with av.open(str(tmp_path / "slowmo.mp4")) as inp, \
            av.open(str(tmp_path / "tagged.mp4"), "w",
                    options={"movflags": "use_metadata_tags"}) as out:
        out.metadata["com.android.capture.fps"] = "240.000000"
        ist = inp.streams.video[0]
        ost = out.add_stream_from_template(ist)
        for pk in inp.demux(ist):
            if pk.size:
                pk.stream = ost
                out.mux(pk)
    with caplog.at_level(logging.WARNING, logger="pilevision.io.video"):
        items = list(iter_frames(tmp_path / "tagged.mp4"))
    assert [it.time_s for it in items] == pytest.approx([i / 240 for i in range(6)])
    assert any("slow-motion" in r.getMessage() for r in caplog.records)
    assert [it.time_s for it in iter_frames(tmp_path / "slowmo.mp4")] == \
        pytest.approx([i / 30 for i in range(6)])
    assert [it.time_s for it in iter_frames(tmp_path / "tagged.mp4", fps=100)] == \
        pytest.approx([i / 100 for i in range(6)])


def test_the_main_video_track_is_read_not_a_proxy_or_cover(tmp_path):
    """A file whose first video stream is a small proxy track, or a one-frame cover image
    (Matroska), had that one read (480x270 instead of 960x540; one frame instead of the
    video). The longest, then largest, stream that is not an attached picture is read."""
    frames = make_frames(6)
    big = [cv2.resize(f, (2 * W, 2 * H)) for f in frames]
    for name, first in (("proxy.mp4", "proxy"), ("cover.mkv", "cover")):
        with av.open(str(tmp_path / name), "w") as c:
            a = c.add_stream("libx264" if first == "proxy" else "mjpeg", rate=RATE)
            a.height, a.width = H, W
            a.pix_fmt = "yuv420p" if first == "proxy" else "yuvj420p"
            b = c.add_stream("libx264", rate=RATE)
            b.height, b.width = 2 * H, 2 * W
            b.pix_fmt = "yuv420p"
            for i in range(len(frames)):
                if first == "proxy" or i == 0:
                    for p in a.encode(av.VideoFrame.from_ndarray(frames[i], format="gray")):
                        c.mux(p)
                for p in b.encode(av.VideoFrame.from_ndarray(big[i], format="gray")):
                    c.mux(p)
            for s in (a, b):
                for p in s.encode():
                    c.mux(p)
        items = list(iter_frames(tmp_path / name))
        assert len(items) == 6 and all(it.ok for it in items), name
        assert items[0].image.shape == (2 * H, 2 * W), name
        assert np.abs(items[3].image.astype(float) - big[3]).mean() < 3


@pytest.mark.parametrize("sar", [(4, 3), (10, 11)])
def test_non_square_pixels_are_stretched_as_a_player_shows_them(tmp_path, sar):
    """Camcorder and DV video store non-square pixels (sample aspect ratio 4:3, 10:11):
    read as stored, the cell looked 1.5-2.3 times too wide and every frame failed. The
    frame is stretched to square pixels (the wider dimension, by interpolation)."""
    from fractions import Fraction

    ratio = Fraction(*sar)
    shown = [cv2.resize(f, (4 * W, 4 * H), interpolation=cv2.INTER_CUBIC)
             for f in make_frames(3)]
    w_st = 2 * int(round(2 * W / ratio)) if ratio > 1 else 4 * W        # (even: 4:2:0)
    h_st = 4 * H if ratio > 1 else 2 * int(round(2 * H * ratio))
    stored = [cv2.resize(f, (w_st, h_st), interpolation=cv2.INTER_AREA) for f in shown]
    with av.open(str(tmp_path / "dv.mp4"), "w") as c:
        s = c.add_stream("libx264", rate=RATE, options={"crf": "10"})
        s.height, s.width = h_st, w_st
        s.pix_fmt = "yuv420p"
        s.codec_context.sample_aspect_ratio = ratio
        for f in stored:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="gray")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    items = list(iter_frames(tmp_path / "dv.mp4"))
    assert len(items) == 3
    for it, f in zip(items, shown):
        got = it.image
        assert abs(got.shape[1] / got.shape[0] - W / H) < 0.02
        back = cv2.resize(got.astype(np.float32), (4 * W, 4 * H))
        assert np.abs(back - f).mean() < 2.5


@pytest.mark.parametrize("codec, options", [
    ("mpeg4", {"qscale": "2", "bf": "1", "g": "6"}),
    ("libx264", {"crf": "18", "bf": "1", "g": "6", "x264-params": "b-pyramid=none"})])
def test_a_frame_dropped_from_an_avi_with_b_frames_is_said(tmp_path, codec, options,
                                                          caplog):
    """AVI with B-frames: frames are counted as they come out. A frame missing from the
    file (a capture's dropped chunk) puts every later row a frame early, and nothing said
    so. The gap in the packets' slots is warned about, naming the file and the frame
    near it (the lost frame's place is not known: an AVI's frame pts are decode slots);
    an AVI without a gap is not."""
    import logging

    write_video(tmp_path / "full.avi", make_frames(18), codec=codec, pix_fmt="yuv420p",
                options=options)
    with av.open(str(tmp_path / "full.avi")) as inp, \
            av.open(str(tmp_path / "drop.avi"), "w") as out:
        ist = inp.streams.video[0]
        ost = out.add_stream_from_template(ist)
        n = 0
        for pk in inp.demux(ist):
            if not pk.size:
                continue
            n += 1
            if n == 8:                         # the 8th packet in decode order is lost
                continue
            pk.stream = ost
            out.mux(pk)
    with caplog.at_level(logging.WARNING, logger="pilevision.io.video"):
        assert len(list(iter_frames(tmp_path / "full.avi"))) == 18
        assert not caplog.records
        list(iter_frames(tmp_path / "drop.avi"))
    said = [r.getMessage() for r in caplog.records]
    assert any("drop.avi" in m and "missing from the file" in m for m in said), said


def test_frames_predicted_from_a_damaged_one_are_never_ok_with_a_wrong_picture(tmp_path):
    """H.264 with pyramid B-frames, one packet zeroed at a time. The frames predicted from
    it were failed only until a keyframe came *out* of the decoder; a keyframe decoded
    before the damage but shown after it ended that, and frames decoded after the damage
    came out ok with wrong pictures (3-29 DN off; 174 of 5040 rows in a sweep of three
    encodings). Reckoned in decode order (decoding on one thread, from the start), no ok
    row has a picture other than the undamaged file's. (In the first GOP after a seek the
    output-order reckoning alone still applies: see _iter_video_pyav.)"""
    import hashlib

    from pilevision.io.video import expand_inputs, iter_source

    def md5(a):
        return hashlib.md5(a.tobytes()).hexdigest()

    clean = tmp_path / "clean.mp4"
    write_video(clean, make_frames(24), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "20", "bf": "3", "g": "10",
                         "x264-params": "b-pyramid=normal:b-adapt=0:scenecut=0"})
    truth = {it.frame: md5(it.image) for it in iter_frames(clean)}
    n_failed = 0
    for k in range(1, 20):
        if k == 10:                                   # (a keyframe)
            continue
        bad = tmp_path / f"bad{k}.mp4"
        _zero_packets(clean, bad, {k})
        items = list(iter_source(expand_inputs(bad)[0], threads=False))
        assert [it.frame for it in items] == list(range(24))
        wrong = [it.frame for it in items if it.ok and md5(it.image) != truth[it.frame]]
        assert not wrong, (k, wrong)
        n_failed += sum(not it.ok for it in items)
        assert not items[k].ok and items[0].ok and items[20].ok   # keyframes 0, 20
    assert n_failed < 0.35 * 18 * 24, n_failed       # the rest of its GOP
