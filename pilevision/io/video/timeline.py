"""A video's timeline: which frame index and which time a decoded frame's pts stands for.

A frame's index is its pts's position among the packets' pts in presentation order (the
``table``, from a scan of the packets), so that a variable frame rate loses no frame and
gives no duplicate index; where the packets carry no pts the frames are counted as they
come out. Times are ``(pts - t0) * time_base`` from the first frame's pts, ``index / fps``
when the caller gives a rate, or ``index / rate`` for counted frames.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence


class Timeline:
    """Frame indices and times of one decode of frames ``lo, lo + 1, ...``.

    Parameters
    ----------
    table : sequence of int or None
        The pts of frames ``lo, lo + 1, ...`` in presentation order (sorted; equal pts
        allowed), or None when the packets carry none (frames are counted).
    lo : int
        Index of the table's first frame.
    t0 : int, optional
        The pts of frame 0 (the video's first frame); for counted frames with a time base
        and no rate, the first pts seen.
    time_base : Fraction, optional
        Seconds per pts unit.
    rate : Fraction or float, optional
        Frames per second of counted frames (or of a stream whose pts are not times).
    table_times : bool
        The pts are times (False for a raw stream whose demuxer invents them).
    fps : float, optional
        The caller's rate: ``time_s = index / fps``, whatever the pts.
    slow : float
        Capture time per playback time (slow-motion video; 1 otherwise).

    Attributes
    ----------
    counter : int
        The index the next frame gets when it cannot be placed by its pts.
    covered : int
        Every index below this has been accounted for (a row given, or known to be none).
    dropped : int
        Frames missing from the file (gaps in the packets' decode slots, counted frames
        only) not yet reported.
    resets : Resets
        Where the timestamps restart, the offsets that continue them (none by default).
    """

    def __init__(self, table: Sequence[int] | None, *, lo: int = 0, t0=None,
                 time_base=None, rate=None, table_times: bool = True,
                 fps: float | None = None, slow: float = 1.0) -> None:
        self.table = list(table) if table is not None else None
        self.n_table = len(self.table) if self.table is not None else 0
        self.lo = lo
        self.t0 = t0
        self.time_base = time_base
        self.rate = rate
        self.table_times = table_times
        self.fps = fps
        self.slow = slow
        self.counter = lo
        self.covered = lo
        self.dropped = 0
        self._last_dts = None
        self.resets = Resets()

    def index_of(self, p) -> int:
        """The frame index of pts ``p``.

        Frames sharing one pts (a careless muxer) take the first of their indices not yet
        covered; a pts before the table's first is ``lo - 1`` (a frame before this run,
        after a seek), one after its last ``lo + len(table)``; a pts not in the table (or
        none, or no table) is the next in order (``counter``).
        """
        table, n = self.table, self.n_table
        if p is None or table is None:
            return self.counter
        i = bisect.bisect_left(table, p)
        if i < n and table[i] == p:
            while i + 1 < n and table[i + 1] == p and self.lo + i < self.covered:
                i += 1
            return self.lo + i
        if i == 0:
            return self.lo - 1
        if i == n:
            return self.lo + n
        return self.counter

    def pts_of(self, index: int):
        """The pts of frame ``index`` from the table (None outside it or with no table)."""
        j = index - self.lo
        return self.table[j] if self.table is not None and 0 <= j < self.n_table else None

    def time_s(self, index: int, p) -> float:
        """The time of frame ``index`` whose pts is ``p`` (None if not known), in seconds
        of capture time."""
        if self.fps:
            t = index / self.fps
        elif self.table_times and self.table is not None and p is not None \
                and self.time_base is not None:
            t = float((p - self.t0) * self.time_base)
        elif self.rate:                   # frames counted: a constant rate
            t = index / float(self.rate)
        elif self.table_times and p is not None and self.time_base is not None:
            self.t0 = p if self.t0 is None else self.t0
            t = float((p - self.t0) * self.time_base)
        else:
            t = float(index)
        return t * self.slow

    def slot(self, dts) -> None:
        """A packet's decode slot, for counted frames: a gap in the slots is a frame missing
        from the file (a capture's drop), added to ``dropped``."""
        if self.table is not None or dts is None:
            return
        if self._last_dts is not None and dts - self._last_dts > 1:
            self.dropped += int(dts - self._last_dts - 1)
        self._last_dts = dts


def reset_offsets(runs: Sequence[Sequence[int]], default_interval: int = 1) -> list[int]:
    """The pts offsets that make each run of a stream whose timestamps restart (two
    recordings joined with ``cat``) continue the one before it: a run's first frame (its
    smallest pts) comes one frame interval after the latest frame before it. The interval
    is the median spacing of the runs before (``default_interval`` if they tell none).

    Returns one offset a run, ``[]`` for a single run.
    """
    if len(runs) < 2:
        return []
    offsets = [0]
    end = max(runs[0]) if runs[0] else 0
    steps: list[int] = []
    for before, run in zip(runs[:-1], runs[1:]):
        ordered = sorted(before)
        steps += [b - a for a, b in zip(ordered[:-1], ordered[1:]) if b > a]
        interval = sorted(steps)[len(steps) // 2] if steps else max(1, default_interval)
        offset = end + interval - min(run) if run else 0
        offsets.append(offset)
        if run:
            end = max(end, max(run) + offset)
    return offsets


class Resets:
    """Follows the runs of a stream whose timestamps restart (see :func:`reset_offsets`):
    in decode order a run begins where a packet's dts goes backwards; in output order where
    a frame's pts goes backwards, never ahead of the packets fed. ``offsets`` empty: no
    reset, pts pass unchanged."""

    def __init__(self, offsets: Sequence[int] = ()) -> None:
        self.offsets = list(offsets)
        self._fed = 0            # run of the last packet fed
        self._out = 0            # run of the last frame out
        self._last_dts = None
        self._last_pts = None

    @staticmethod
    def is_new_run(last_dts, dts) -> bool:
        """A packet's dts going backwards in decode order: the timestamps restart."""
        return last_dts is not None and dts is not None and dts < last_dts

    def packet(self, pts, dts, counted: bool = True):
        """The continued pts of a packet fed to the decoder (``counted``: a packet the scan
        counted, one with data and not discarded)."""
        if not self.offsets:
            return pts
        if counted and dts is not None:
            if self.is_new_run(self._last_dts, dts):
                self._fed = min(self._fed + 1, len(self.offsets) - 1)
            self._last_dts = dts
        return None if pts is None else pts + self.offsets[self._fed]

    def frame(self, pts):
        """The continued pts of a frame the decoder puts out."""
        if not self.offsets or pts is None:
            return pts
        if self._last_pts is not None and pts < self._last_pts and self._out < self._fed:
            self._out += 1
        self._last_pts = pts
        return pts + self.offsets[self._out]
