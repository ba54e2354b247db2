"""The damage tracker on its own: sequences of packets (pts, keyframe flags), refusals and
corrupt frames, with no video."""

from pilevision.io.video.damage import DamageTracker


def feed(tr, packets):
    for pts, key in packets:
        tr.fed(pts, key)


def test_a_refused_packet_taints_the_packets_fed_after_it_up_to_the_next_keyframe():
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (1, False)])
    tr.refused(1, 1, covered=1, lag=0, reason="boom")
    assert tr.damaged and "boom" in tr.errors[1]
    feed(tr, [(2, False), (3, False), (4, True), (5, False)])
    assert tr.verdict(2, False) is not None and tr.verdict(3, False) is not None
    assert tr.verdict(4, True) is None                 # the keyframe ends it
    assert tr.verdict(5, False) is None
    assert tr.take_error(1) and not tr.damaged


def test_an_open_gops_leading_pictures_after_the_damage_are_tainted():
    # decode order: I0 P4 b2 [I8] b6 b7 : b6, b7 are shown before I8 and predicted from P4
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (4, False)])
    tr.refused(4, 4, covered=1, lag=0, reason="x")
    feed(tr, [(2, False), (8, True), (6, False), (7, False), (12, False)])
    assert tr.verdict(2, False) and tr.verdict(6, False) and tr.verdict(7, False)
    assert tr.verdict(8, True) is None and tr.verdict(12, False) is None


def test_the_output_order_chain_taints_until_a_keyframe_comes_out():
    tr = DamageTracker(by_pts=False)                   # packets with no pts
    tr.fed(None, True)
    tr.refused(3, None, covered=3, lag=0, reason="x")
    assert tr.verdict(None, False) is not None
    assert tr.verdict(None, True) is None               # a keyframe out: ends the chain
    assert tr.verdict(None, False) is None


def test_the_first_keyframes_leading_pictures_are_exempt():
    # a file that starts with an open GOP's keyframe: pictures before it are refused, as
    # their references are not in the file; nothing after them is tainted
    tr = DamageTracker(by_pts=True)
    feed(tr, [(4, True), (2, False)])
    tr.refused(0, 2, covered=0, lag=0, reason="no ref")
    feed(tr, [(8, False)])
    assert tr.taint is None and 8 not in tr.tainted
    assert tr.verdict(8, False) == tr.chain            # the output-order reckoning only


def test_the_first_gop_after_a_seek_is_exempt_from_the_decode_order_taint():
    tr = DamageTracker(by_pts=True, after_seek=True)
    feed(tr, [(100, True), (104, False)])
    tr.refused(26, 104, covered=25, lag=0, reason="x")
    feed(tr, [(108, False)])
    assert 108 not in tr.tainted and tr.taint is None
    tr2 = DamageTracker(by_pts=True, after_seek=True)   # a GOP later it counts
    feed(tr2, [(100, True), (104, False), (120, True), (124, False)])
    tr2.refused(31, 124, covered=30, lag=0, reason="x")
    feed(tr2, [(128, False)])
    assert tr2.tainted.get(128)


def test_frame_threads_taint_the_packets_fed_just_before_the_refused_one():
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (1, False), (2, False), (3, False), (4, False)])
    tr.refused(4, 4, covered=1, lag=2, reason="late")
    # the two packets fed before the one reported (a keyframe would not be)
    assert set(tr.tainted) == {2, 3}
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (1, False), (2, False)])
    tr.refused(2, 2, covered=1, lag=0, reason="x")
    assert not tr.tainted                              # one thread: no look-back


def test_an_error_for_a_frame_already_covered_is_not_held():
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (1, False)])
    tr.refused(1, 1, covered=5, lag=0, reason="x")
    assert not tr.damaged and tr.chain is None


def test_a_corrupt_frame_taints_the_packets_fed_after_it_and_those_to_come():
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (3, False), (1, False), (2, False)])
    tr.corrupt(3, 3)
    assert set(tr.tainted) == {1, 2} and tr.taint is not None
    feed(tr, [(6, False), (9, True), (7, False)])
    assert tr.verdict(6, False) and tr.verdict(1, False)
    tr = DamageTracker(by_pts=True)                    # a keyframe fed since: it ends there
    feed(tr, [(0, True), (3, False), (1, False), (6, True), (4, False)])
    tr.corrupt(3, 3)
    assert set(tr.tainted) == {1} and tr.taint is None


def test_nearby_is_the_oldest_held_error():
    tr = DamageTracker(by_pts=True)
    feed(tr, [(0, True), (1, False), (2, False)])
    tr.refused(1, 1, covered=0, lag=0, reason="first")
    tr.refused(2, 2, covered=0, lag=0, reason="second")
    assert "first" in tr.nearby()
    assert tr.take_error(7) is None
