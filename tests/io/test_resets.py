"""Timestamps that restart: two MPEG transport streams joined with ``cat``."""

import numpy as np
import pytest
from support import make_frames, write_video

from pilevision.io.video.timeline import Resets, reset_offsets


def test_reset_offsets_continue_each_run_one_interval_after_the_last():
    runs = [[9000, 18000, 27000], [9000, 27000, 18000], [100, 9100]]
    assert reset_offsets(runs[:1]) == []
    off = reset_offsets(runs)
    assert off[:2] == [0, 27000 + 9000 - 9000]
    assert min(runs[2]) + off[2] == max(runs[1]) + off[1] + 9000
    assert reset_offsets([[5], [5]], default_interval=3) == [0, 3]   # spacing unknown


def test_resets_follow_the_runs_in_decode_and_output_order():
    r = Resets([0, 100])
    # decode order: the dts goes back at the second run's first packet
    assert [r.packet(p, d) for p, d in ((10, 0), (30, 10), (20, 20), (10, 0), (30, 10))] \
        == [10, 30, 20, 110, 130]
    # output order: the pts goes back; never beyond the run being fed
    assert [r.frame(p) for p in (10, 20, 30, 10, 20)] == [10, 20, 30, 110, 120]
    assert Resets().packet(7, 3) == 7 and Resets().frame(7) == 7


@pytest.mark.video
@pytest.mark.parametrize("codec, options", [("mpeg2video", {}),
                                             ("libx264", {"bf": "2", "g": "6"})])
def test_joined_transport_streams_give_every_frame_in_order(tmp_path, codec, options):
    """Frames 12-23 restart at the first one's timestamps: 11 of 24 frames were dropped
    without a word and the rest numbered 0, 2, 4 ..."""
    from pilevision.io.video import expand_inputs, iter_frames, iter_source

    frames = make_frames(24)
    write_video(tmp_path / "a.ts", frames[:12], codec=codec, pix_fmt="yuv420p",
                options=options)
    write_video(tmp_path / "b.ts", frames[12:], codec=codec, pix_fmt="yuv420p",
                options=options)
    joined = tmp_path / "ab.ts"
    joined.write_bytes((tmp_path / "a.ts").read_bytes() + (tmp_path / "b.ts").read_bytes())
    items = list(iter_frames(joined))
    assert [it.frame for it in items] == list(range(24))
    assert all(it.ok for it in items)
    times = np.array([it.time_s for it in items])
    assert np.all(np.diff(times) > 0)
    np.testing.assert_allclose(times, np.arange(24) / 10, atol=1e-9)
    for it in items:                          # each frame's own picture (its bar)
        err = [np.abs(it.image.astype(int) - g).mean() for g in frames]
        assert int(np.argmin(err)) == it.frame
    some = list(iter_source(expand_inputs(joined)[0], start=10, stop=20, threads=False))
    assert [it.frame for it in some] == list(range(10, 20)) and all(it.ok for it in some)
