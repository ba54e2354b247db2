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
