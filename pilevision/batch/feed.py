"""The batch layer's two loops (private): tasks out to the executor, rows back to the sinks.

:class:`TaskFeed` turns the sources into tasks (single frames decoded here, or video
chunks the workers decode themselves), skipping the frames a resumed run already has
and calibrating each source on its first frame where the cell is found. :class:`RowWriter`
takes each result, appends its row to ``frames.csv`` (and its profile to
``profiles.csv``), logs failures and cell moves, and counts.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .. import tables
from ..io.video import FrameItem, Source, iter_source, split_video
from .sinks import CsvAppender, fmt_cell
from .tasks import complete_row, one_line

__all__ = ["CHUNK_MAX_FRAMES", "Selection", "RunStats", "RowWriter", "TaskFeed",
           "expected_frames"]

log = logging.getLogger("pilevision.batch.run")

#: a video chunk's rows arrive when the worker has done all of it: keep chunks short
#: (cut at the first keyframe after this many frames), so that a kill loses little, a
#: worker holds few rows and the cell is rechecked on time
CHUNK_MAX_FRAMES = 100


@dataclass(frozen=True)
class Selection:
    """The frames taken of each source (slice semantics on the frame index) and the frame
    rate that gives their times (None: the container's timestamps)."""

    start: int | None = None
    stop: int | None = None
    step: int = 1
    fps: float | None = None

    def to_dict(self) -> dict:
        return {"start": self.start, "stop": self.stop, "step": self.step, "fps": self.fps}


@dataclass
class RunStats:
    """What a run did, counted as it goes."""

    processed: int = 0
    skipped: int = 0
    fn_s: float = 0.0
    decode_s: float = 0.0
    calibrations: dict = field(default_factory=dict)   # source -> calibration found
    moved: list = field(default_factory=list)          # (source, frame, shift_px)


def expected_frames(src: Source, sel: Selection) -> int | None:
    """Frames ``sel`` takes of ``src`` (None when a video does not say how many it has)."""
    if src.kind == "images":
        n = len(src.paths)
    else:
        try:
            import av

            from ..io.video import video_stream
            with av.open(src.paths[0]) as c:
                n = int(video_stream(c).frames or 0)
        except Exception:
            return None
        if n <= 0:
            return None
    stop = min(n, sel.stop) if sel.stop is not None else n
    return len(range(sel.start or 0, stop, sel.step))


class RowWriter:
    """Receives every result (a frame's, or a chunk's bundle of them) and writes it.

    ``store``: a :class:`~pilevision.batch.profile_store.ProfileStore` that takes every
    frame's profile (then ``profiles.csv`` is not written). ``profile_blocks`` maps
    ``(source, frame)`` to the byte range of its rows in ``profiles.csv`` (its last block
    when a frame is written again), for sorting at the end without reading the file
    again.
    """

    def __init__(self, frames_path: Path, profiles_path: Path, stats: RunStats, bar,
                 moved_tol_px: float, profile_blocks: dict, store=None,
                 index_path: Path | None = None):
        from .resume import ROWS_COLUMNS
        self.frames = CsvAppender(frames_path, tables.FRAME_COLUMNS)
        # each frame's profile rows, written after them and before its frames.csv row
        self.index = CsvAppender(index_path, ROWS_COLUMNS) if index_path else None
        self.profiles_path = profiles_path
        self.profiles = (CsvAppender(profiles_path, tables.PROFILE_COLUMNS)
                         if profiles_path.exists() else None)
        self.stats, self.bar, self.moved_tol_px = stats, bar, moved_tol_px
        self.profile_blocks = profile_blocks
        self.store = store           # a ProfileStore: profiles go there, not to the CSV

    def __call__(self, res: dict) -> None:
        if "results" in res:                 # a video chunk decoded by the worker
            self.stats.skipped += res["skipped"]
            for r in res["results"]:
                self(r)
            return
        row = res["row"]
        text = res.get("profile_csv")
        k = (str(row["source"]), int(row["frame"]))
        if self.store is not None:                 # the Parquet store, for every frame
            self.store.add(k[0], k[1], res.get("profile"))
        elif text:
            if self.profiles is None:
                self.profiles = CsvAppender(self.profiles_path, tables.PROFILE_COLUMNS)
            self.profile_blocks.pop(k, None)     # a frame written again: its last block
            self.profile_blocks[k] = self.profiles.write_text(text)
        if self.index is not None:
            self.index.write([[k[0], k[1], text.count("\n") if text else 0]])
        self.frames.write([[fmt_cell(row[c]) for c in tables.FRAME_COLUMNS]])
        if row["status"] == tables.STATUS_FAILED:
            log.warning("%s frame %d failed: %s", row["source"], row["frame"], row["error"])
        shift = res.get("shift_px", math.nan)
        if shift > self.moved_tol_px:
            self.stats.moved.append((row["source"], row["frame"], shift))
            log.warning("%s frame %d: the cell moved by %.1f px since it was calibrated",
                        row["source"], row["frame"], shift)
        self.stats.processed += 1
        self.stats.fn_s += res.get("elapsed_s", 0.0)
        self.bar.update(1)

    def failed(self, item: FrameItem, error: str) -> None:
        """A failed row for a frame that never reached a worker."""
        self({"row": complete_row(item.source, item.frame, item.time_s, error=error)})

    def close(self) -> None:
        self.frames.close()
        if self.store is not None:
            self.store.close()
        if self.index is not None:
            self.index.close()
        if self.profiles is not None:
            self.profiles.close()


class TaskFeed:
    """The tasks of a run, source after source (an iterator: ``iter(feed)``).

    Image files are read where the frame runs (in parallel), except on Dask, whose
    workers may not see this machine's files (``lazy=False``: the arrays are shipped).
    With ``split``, videos are cut into chunks that the process workers decode
    themselves; a source still to be calibrated is first read here, frame by frame, up
    to the frame where the cell is found.
    """

    def __init__(self, sources, sel: Selection, *, done: set, calibration,
                 calibrate_fn: Callable | None, need_cal: bool, recheck_every: int,
                 workers: int, lazy: bool, split: bool, writer: RowWriter, stats: RunStats,
                 outlet_fn: Callable | None = None):
        self.sources, self.sel, self.done = sources, sel, done
        self.calibration, self.calibrate_fn, self.need_cal = calibration, calibrate_fn, need_cal
        self.outlet_fn = outlet_fn
        self.recheck_every, self.workers = recheck_every, workers
        self.lazy, self.split = lazy, split
        self.writer, self.stats = writer, stats

    def __iter__(self) -> Iterator[dict]:
        sel = self.sel
        for src in self.sources:
            state = {"cal": self.calibration, "since": 0, "outlet": self.outlet_fn is not None}
            count = [0]
            items = _counted(iter_source(src, start=sel.start, stop=sel.stop, step=sel.step,
                                         fps=sel.fps, lazy=self.lazy), count)
            segs = self._video_chunks(src) if self.split and src.kind == "video" else []
            if len(segs) < 2:   # one keyframe (or images): decode here, ship the frames
                yield from self._frame_tasks(src, items, state, False)
            else:
                begin = sel.start or 0
                if self.need_cal or state["outlet"]:
                    found_at = yield from self._frame_tasks(src, items, state, True)
                    begin = None if found_at is None else found_at + 1
                items.close()
                if begin is not None:
                    yield from self._chunk_tasks(src, state, segs, begin)
            if not segs and count[0] == 0:
                self._no_frames(src)
            elif self.need_cal and state["cal"] is None:
                log.warning("%s: the cell was not found on any frame", src.name)

    def _recheck(self, state: dict, n: int) -> bool:
        """Count ``n`` more frames; True when the cell is due to be looked for again."""
        state["since"] += n
        recheck = bool(self.recheck_every) and state["since"] >= self.recheck_every
        if recheck:
            state["since"] = 0
        return recheck

    def _timed(self, items):
        while True:
            t0 = time.perf_counter()
            item = next(items, None)
            self.stats.decode_s += time.perf_counter() - t0
            if item is None:
                return
            yield item

    def _calibrate(self, src: Source, item: FrameItem, state: dict, skip: bool):
        """The frame's image with the source calibrated on it; None when the cell is not
        found there (a failed row, or a skip when a resumed run has the frame)."""
        # the same frames as a fresh run, so a resumed run calibrates identically
        try:
            image = item.load()
            state["cal"] = self.calibrate_fn(image)
        except Exception as exc:
            if skip:
                self.stats.skipped += 1
            else:
                self.writer.failed(item, f"calibration: {one_line(exc)}")
            return None
        self.stats.calibrations[src.name] = state["cal"]
        log.info("%s: cell found on frame %d", src.name, item.frame)
        self._outlet_words(src, item, state)
        return image

    def _find_outlet(self, src: Source, item: FrameItem, state: dict):
        """The frame's image, with the funnel's outlet looked for on it once for the
        source's frames (a calibration given without one: ``outlet_fn``)."""
        state["outlet"] = False
        image = item.load()
        try:
            state["cal"] = self.outlet_fn(image, state["cal"], source=src.name)
        except Exception as exc:       # the frames then look for it each (as without)
            log.debug("%s: outlet not looked for on frame %d: %s", src.name, item.frame,
                      one_line(exc))
            return image
        self._outlet_words(src, item, state)
        return image

    @staticmethod
    def _outlet_words(src: Source, item: FrameItem, state: dict) -> None:
        outlet = getattr(state["cal"], "funnel_outlet", None)
        if outlet is not None and outlet[1] != outlet[1]:     # looked for there, not seen
            log.warning("%s: H = funnel outlet - h_m with the outlet assumed at the cell's "
                        "top edge (%g cm above the floor): not seen on frame %d, give "
                        "--funnel-outlet-cm", src.name, state["cal"].cell_h_cm, item.frame)

    def _frame_tasks(self, src: Source, items, state: dict, until_calibrated: bool):
        """Tasks of single frames; with ``until_calibrated``, stop after the frame where
        the cell was found and return its index (None: never found)."""
        for item in self._timed(items):
            skip = (item.source, item.frame) in self.done
            uncalibrated = self.need_cal and state["cal"] is None
            pending = uncalibrated or state["outlet"]
            if skip and not pending:
                self.stats.skipped += 1
                continue
            if item.error is not None:
                if skip:
                    self.stats.skipped += 1
                else:
                    self.writer.failed(item, f"decode: {item.error}")
                continue
            image = item.image
            if uncalibrated:
                image = self._calibrate(src, item, state, skip)
                if image is None:
                    continue
            elif state["outlet"]:
                image = self._find_outlet(src, item, state)
            if skip:
                self.stats.skipped += 1
            else:
                yield {"source": item.source, "frame": item.frame, "time_s": item.time_s,
                       "image": image, "path": item.path, "calibration": state["cal"],
                       "recheck": self._recheck(state, 1)}
            if pending and until_calibrated:
                return item.frame
        return None

    def _chunk_tasks(self, src: Source, state: dict, segs: list, begin: int):
        sel = self.sel
        mine = {f for s_, f in self.done if s_ == src.name}
        for seg in segs:
            if seg.end <= begin:
                continue
            if seg.begin < begin:        # same keyframe to seek to, later first frame
                seg = seg.starting_at(begin)
            frames = [f for f in range(max(seg.begin, sel.start or 0), seg.end)
                      if (f - (sel.start or 0)) % sel.step == 0]
            skip = frozenset(f for f in frames if f in mine)
            if len(skip) == len(frames):
                self.stats.skipped += len(skip)
                continue
            # recheck about every recheck_every frames
            yield {"video_chunk": seg, "source": src.name, "start": sel.start, "stop": sel.stop,
                   "step": sel.step, "fps": sel.fps, "skip": skip,
                   "calibration": state["cal"], "recheck": self._recheck(state, len(frames))}

    def _video_chunks(self, src: Source) -> list:
        try:
            return split_video(src.paths[0], begin=self.sel.start or 0, end=self.sel.stop,
                               n_parts=4 * self.workers, max_frames=CHUNK_MAX_FRAMES,
                               taper=True)
        except Exception as exc:            # unreadable here: the one-pass reader reports it
            log.debug("%s: cannot split (%s)", src.name, exc)
            return []

    def _no_frames(self, src: Source) -> None:
        """A source that gave no frame at all: one failed row says why."""
        start, stop = self.sel.start, self.sel.stop
        first = start or 0
        if (src.name, first) in self.done:
            self.stats.skipped += 1
            return
        n_all = expected_frames(src, Selection())
        if stop is not None and stop <= first:
            why = f"no frame selected: --stop {stop} is not after --start {first}"
        elif n_all and first >= n_all:
            why = f"no frame selected: --start {first} is past its last frame ({n_all} frames)"
        elif first > 0:
            why = (f"no frame at or after --start {first} (the file is shorter, or its "
                   "frames cannot be decoded)")
        else:
            why = "no frame could be decoded (the file holds none, or is cut short)"
        self.writer.failed(FrameItem(src.name, first, math.nan), f"decode: {src.name}: {why}")


def _counted(items, count: list):
    for item in items:
        count[0] += 1
        yield item
