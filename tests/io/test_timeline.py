"""The timeline on its own: pts -> frame index and time, with no video."""

from fractions import Fraction

import pytest

from pilevision.io.video.timeline import Timeline

TB = Fraction(1, 1000)


def test_presentation_order_and_times_from_the_first_frame():
    # a B-frame stream: pts come out of decode order, the table is sorted
    tl = Timeline([1000, 1040, 1080, 1120], t0=1000, time_base=TB)
    assert [tl.index_of(p) for p in (1000, 1080, 1040, 1120)] == [0, 2, 1, 3]
    assert tl.time_s(2, 1080) == pytest.approx(0.08)
    assert tl.pts_of(3) == 1120 and tl.pts_of(4) is None and tl.pts_of(-1) is None


def test_variable_frame_rate_keeps_every_frame_and_its_own_time():
    table = [0, 33, 66, 120, 125, 200]               # a phone's uneven spacing
    tl = Timeline(table, t0=0, time_base=TB)
    assert [tl.index_of(p) for p in table] == list(range(6))
    assert [tl.time_s(i, p) for i, p in enumerate(table)] == \
        pytest.approx([p / 1000 for p in table])


def test_a_segment_after_a_seek_keeps_the_full_decodes_indices():
    tl = Timeline([400, 440, 480], lo=10, t0=0, time_base=TB)
    assert tl.index_of(440) == 11 and tl.time_s(11, 440) == pytest.approx(0.44)
    assert tl.index_of(360) == 9                    # before the run (a leading picture)
    assert tl.index_of(520) == 13                   # after its last frame


def test_duplicate_pts_take_the_next_index_not_yet_covered():
    tl = Timeline([0, 40, 40, 40, 80], t0=0, time_base=TB)
    seen = []
    for _ in range(3):
        i = tl.index_of(40)
        seen.append(i)
        tl.covered = i + 1
    assert seen == [1, 2, 3]


def test_missing_or_unknown_pts_are_the_next_in_order():
    tl = Timeline([0, 40, 80], t0=0, time_base=TB)
    tl.counter = 2
    assert tl.index_of(None) == 2 and tl.index_of(50) == 2


def test_counted_frames_use_the_rate_or_the_first_pts_seen():
    tl = Timeline(None, rate=Fraction(4))
    tl.counter = 5
    assert tl.index_of(12345) == 5 and tl.time_s(5, 12345) == pytest.approx(1.25)
    tl = Timeline(None, time_base=TB)               # no rate: pts from the first seen
    assert tl.time_s(0, 500) == 0.0 and tl.time_s(1, 540) == pytest.approx(0.04)
    assert Timeline(None).time_s(7, None) == 7.0    # nothing at all: the index


def test_fps_and_slow_motion():
    tl = Timeline([0, 40], t0=0, time_base=TB, fps=10.0)
    assert tl.time_s(1, 40) == pytest.approx(0.1)
    tl = Timeline([0, 40], t0=0, time_base=TB, slow=0.125)
    assert tl.time_s(1, 40) == pytest.approx(0.005)


def test_gaps_in_the_decode_slots_are_counted_as_dropped_frames():
    tl = Timeline(None, rate=10)
    for dts in (0, 1, 2, 5, 6, None, 8):
        tl.slot(dts)
    assert tl.dropped == 3
    tl = Timeline([0, 1], t0=0, time_base=TB)       # pts known: not counted
    tl.slot(0)
    tl.slot(9)
    assert tl.dropped == 0
