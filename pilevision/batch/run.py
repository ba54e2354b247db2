"""Whole experiments: frames in, ``frames.csv`` (+ ``profiles.csv``, ``run.json``) out.

The batch layer only iterates, parallelises, records progress and writes: the per-frame work
is a pure function ``frame_fn(grey_image, calibration, **options)`` (by default
``pilevision.pipeline.analyze_frame_row``) that knows nothing about frames, files or
workers. See "Batch layer" in ``docs/architecture.md`` for the row contract.

Executors: ``"serial"`` (in this process), ``"processes"`` (a local process pool, one
OpenCV thread per worker, a bounded number of frames in flight) and ``"dask"``
(``dask.distributed``: a scheduler address or a LocalCluster). All three call the same
task function on the same inputs, so they give the same rows.

Fault tolerance: a frame that cannot be decoded, calibrated or fitted becomes a row with
``status="failed"`` and ``error``; rows are appended to ``frames.csv`` and flushed as they
arrive (a kill loses at most the frames in flight); ``resume=True`` skips the frames
already there; the final, sorted tables replace the working files atomically.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .. import tables
from .._json import dumps
from .._version import __version__
from ..errors import OutputExistsError, PilevisionError
from ..io.video import FrameItem, Source, expand_inputs, iter_source, split_video
from ..options import FrameOptions
from .sinks import (
    CsvAppender,
    _jsonable,
    calibration_dict,
    fmt_cell,
    read_csv_rows,
    read_frames_table,
    sort_csv_blocks,
    write_csv_atomic,
    write_json_atomic,
)
from .tasks import (
    PROFILE_POINTS,
    complete_row,
    decimate_profile,
    one_line,
    process_frame,
    process_segment,
    run_executor,
)

__all__ = [
    "BatchSummary",
    "run_batch",
    "process_frame",
    "process_segment",
    "decimate_profile",
    "read_frames_table",
    "EXECUTORS",
    "PROFILE_POINTS",
]

log = logging.getLogger(__name__)

EXECUTORS = ("serial", "processes", "dask")
_OUTPUTS = ("frames.csv", "profiles.csv", "run.json")
#: a video segment's rows arrive when the worker has done all of it: keep segments short
#: (cut at the first keyframe after this many frames), so that a kill loses little, a
#: worker holds few rows and the cell is rechecked on time
SEGMENT_MAX_FRAMES = 100
_DONE_STATUSES = (tables.STATUS_OK, tables.STATUS_FAILED)


@dataclass(frozen=True)
class BatchSummary:
    """What a batch run did.

    Attributes
    ----------
    out_dir : Path
        The output folder.
    counts : dict
        Rows of the final ``frames.csv`` by status (including rows kept from a resumed run).
    n_processed : int
        Frames handled in this run (decoded and sent to ``frame_fn``, or failed before).
    n_skipped : int
        Frames skipped because a previous run had done them (``resume=True``).
    wall_s, frames_per_s : float
        Wall time of this run and frames handled per second.
    executor : str
        ``"serial"``, ``"processes"`` or ``"dask"``.
    workers : int
        Worker processes (1 for serial; the cluster's workers for Dask).
    report_built : bool
        Whether ``pilevision.report.build.build_report`` ran.
    cell_moved : tuple
        ``(source, frame, shift_px)`` for every recheck that found the cell moved.
    """

    out_dir: Path
    counts: dict
    n_processed: int
    n_skipped: int
    wall_s: float
    frames_per_s: float
    executor: str
    workers: int
    report_built: bool = False
    cell_moved: tuple = field(default=())

    @property
    def n_frames(self) -> int:
        """Rows in ``frames.csv``."""
        return int(sum(self.counts.values()))

    @property
    def n_ok(self) -> int:
        return int(self.counts.get(tables.STATUS_OK, 0))

    @property
    def n_failed(self) -> int:
        return int(self.counts.get(tables.STATUS_FAILED, 0))

    @property
    def all_ok(self) -> bool:
        """True when every row has status ok."""
        return self.n_failed == 0 and self.n_ok == self.n_frames


# --------------------------------------------------------------------------- run
def _default_frame_fn():
    from ..pipeline import analyze_frame_row
    return analyze_frame_row


def _default_calibrate_fn(options: dict):
    """``find_cell`` with the run's cell size and camera response (picklable partial)."""
    from ..calibrate.calibration import find_cell
    kw = {k: options[k] for k in ("cell_size_cm", "response") if options.get(k) is not None}
    return functools.partial(find_cell, **kw)


def _expected_frames(src: Source, start, stop, step) -> int | None:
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
    return len(range(start or 0, min(n, stop) if stop is not None else n, step))


def _check_given_calibration(calibration, sources, options, start, stop, step) -> None:
    """A calibration given for the run must fit each input: checked on its first frame
    (the cell's edges where the corners put them), before anything is written."""
    from ..calibrate.calibration import Calibration

    if not isinstance(calibration, Calibration):
        return
    def first_ok(src, until, threads=True):
        items = iter_source(src, start=start, stop=until, step=step, threads=threads)
        try:
            return next((it for it in items if it.error is None), None)
        finally:
            items.close()

    one = (start or 0) + 1
    for src in sources:
        # the first selected frame alone first, decoded on this thread: a video's decoder
        # then stops at it (about 35 ms less for 1080p H.264 than decoding on); failing
        # that, the first that reads
        first = first_ok(src, one if stop is None else min(stop, one), threads=False)
        if first is None:
            first = first_ok(src, stop)
        if first is not None:
            calibration.fits_image(first.load(), options.get("response", "auto"),
                                   source=src.name)


def _names_sha1(paths) -> str:
    return hashlib.sha1("\n".join(os.path.basename(p) for p in paths).encode()).hexdigest()


def _input_identity(src: Source) -> dict:
    """What tells an input from another of the same name, for ``--resume``: a video's
    size and the hash of its first MiB; an image sequence's count of files and the hash
    of their names in order (files appended since keep the earlier ones' frame numbers)."""
    if src.kind == "video":
        path = src.paths[0]
        try:
            with open(path, "rb") as fh:
                head = hashlib.sha1(fh.read(1 << 20)).hexdigest()
            size = os.path.getsize(path)
        except OSError:
            return {"kind": "video"}
        return {"kind": "video", "bytes": size, "head_sha1": head}
    return {"kind": "images", "files": len(src.paths), "names_sha1": _names_sha1(src.paths)}


def _changed_inputs(before, now, sources) -> list[str]:
    """The inputs a resumed run reads that are not those of the rows written (a video
    replaced by another take of the same name; image files renamed or inserted)."""
    if not (isinstance(before, dict) and isinstance(now, dict)):
        return []                # a run from before inputs were recorded
    paths = {s.name: s.paths for s in sources}
    out = []
    for name in sorted(before.keys() & now.keys()):
        a, b = before[name], now[name]
        if not (isinstance(a, dict) and isinstance(b, dict)) or a.get("kind") != b.get("kind"):
            continue
        if a["kind"] == "video":
            if "bytes" in a and "bytes" in b and a != b:
                out.append(f"input {name}: not the file of the rows written (its size or "
                           "contents differ)")
        else:
            n = int(a.get("files", 0))
            if b.get("files", 0) < n or _names_sha1(paths.get(name, ())[:n]) != \
                    a.get("names_sha1"):
                out.append(f"input {name}: its first {n} files are not those of the rows "
                           "written (renamed, removed or inserted)")
    return out


def _normalized_options(d):
    """Recorded pipeline options with every field (a record of an earlier version lacks
    those added since, which take their defaults); as they were if they do not read."""
    try:
        return FrameOptions.from_dict(d).to_dict()
    except (TypeError, ValueError):
        return d


def _check_resume(out: Path, fingerprint: dict, sources=(), normalize=None) -> None:
    """Refuse to resume a run with other options, frame selection or calibration than the
    rows already written (they would mix silently); another per-frame function is only
    warned about (a test's wrapper, a patched function). ``normalize``: applied to both
    runs' options before they are compared."""
    try:
        before = json.loads((out / "run.json").read_text()).get("run")
    except (OSError, ValueError):
        return                       # nothing recorded (a run from before this check)
    if not isinstance(before, dict) or before == fingerprint:
        return
    if before.get("frame_fn") != fingerprint.get("frame_fn"):
        log.warning("%s: resumed with another per-frame function (%s, was %s)", out,
                    fingerprint.get("frame_fn"), before.get("frame_fn"))
    diffs = _changed_inputs(before.get("inputs"), fingerprint.get("inputs"), sources)
    for part in ("options", "selection", "calibration"):
        a, b = before.get(part), fingerprint.get(part)
        if part == "options" and normalize is not None:
            a, b = normalize(a), normalize(b)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if a.get(k) != b.get(k):
                    diffs.append(f"{part} {k}: {a.get(k)!r} then, {b.get(k)!r} now")
        else:
            diffs.append(f"{part}: {a!r} then, {b!r} now")
    if not diffs:
        return
    raise OutputExistsError(f"{out}: cannot resume with other settings than the run it "
                            f"continues ({'; '.join(diffs[:4])}); run with the same "
                            "settings, or without --resume and with --force to start over")


def _run_options(options, frame_fn, calibration):
    """``(frame_fn's keyword arguments, the options as run.json records them, the run's
    calibration)``.

    The pipeline's options (a :class:`~pilevision.options.FrameOptions`, or a dict of its
    fields when ``frame_fn`` is the pipeline's) are validated here, before any work;
    their corners become the run's calibration. Another ``frame_fn`` gets a dict as it is.
    A dict may carry ``calibration`` or ``corners`` (as ``analyze_image`` takes them).
    """
    corners = None
    if isinstance(options, FrameOptions):
        fo = options
    else:
        d = dict(options or {})
        given = d.pop("calibration", None)
        corners = d.pop("corners", None)
        if given is not None and corners is not None:
            raise ValueError("options: give 'calibration' or 'corners', not both")
        if calibration is None:
            calibration = given
        fo = FrameOptions.from_dict(d) if frame_fn is None else None
        if fo is None:
            if calibration is None and corners is not None:
                calibration = _from_corners(corners, d.get("cell_size_cm"))
            return d, d, calibration
        if corners is not None:
            fo = fo.replace(corners=corners)
    if fo.corners is not None:
        if calibration is not None:
            raise ValueError("options: give a calibration or corners, not both")
        calibration = _from_corners(fo.corners, fo.cell_size_cm)
        fo = fo.replace(corners=None)        # recorded as the run's calibration
    return fo.as_kwargs(), fo.to_dict(), calibration


def _from_corners(corners, cell_size_cm):
    from ..calibrate.calibration import from_corners
    return from_corners(corners, tuple(cell_size_cm or (45.0, 22.0)))


def _prepare_out_dir(out: Path, *, resume: bool, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise PilevisionError(f"{out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not (resume or force):
        raise OutputExistsError(f"{out}: output folder is not empty; use --force to overwrite "
                              "or --resume to continue")
    out.mkdir(parents=True, exist_ok=True)
    if force and not resume:
        for name in _OUTPUTS:
            (out / name).unlink(missing_ok=True)


def run_batch(inputs, out_dir, *, options: dict | None = None, workers: int | None = None,
              executor: str = "processes", scheduler: str | None = None,
              resume: bool = False, force: bool = False, progress: bool = True,
              start: int | None = None, stop: int | None = None, step: int = 1,
              fps: float | None = None, calibration=None,
              frame_fn: Callable | None = None, calibrate_fn: Callable | None | bool = None,
              recheck_every: int = 50, moved_tol_px: float = 2.0,
              max_in_flight: int | None = None, split_videos: bool = True,
              report: bool = True) -> BatchSummary:
    """Process every frame of the inputs and write the tables into ``out_dir``.

    Parameters
    ----------
    inputs : str, path or list of them
        Video files, folders of images, image files, glob patterns (see
        :func:`pilevision.io.video.expand_inputs`).
    out_dir : str or path
        Output folder: ``frames.csv``, ``profiles.csv`` (if ``frame_fn`` returns
        profiles), ``run.json``, then whatever ``pilevision.report.build`` writes.
    options : FrameOptions or dict, optional
        The per-frame options (those of ``pilevision fit``), recorded in ``run.json``:
        a :class:`~pilevision.options.FrameOptions`, or a dict of its fields (checked
        before any work). With another ``frame_fn``: a dict of its keyword arguments.
        Must be picklable.
    workers : int, optional
        Worker processes (default: all cores). Ignored by ``"serial"``; for ``"dask"``
        without a scheduler, the LocalCluster's workers.
    executor : {"processes", "serial", "dask"}
        Where frames run. ``scheduler`` implies ``"dask"``.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (``tcp://host:8786``).
    resume : bool
        Keep the rows of an earlier run in ``out_dir`` and skip their frames (status ok or
        failed); a torn last line from a killed run is dropped.
    force : bool
        Write into a non-empty ``out_dir`` (the earlier tables are removed unless resuming).
    progress : bool
        Show a tqdm bar (frames, frames/s, ETA).
    start, stop, step : int
        Frame selection per source (slice semantics on the frame index).
    fps : float, optional
        Frames per second: ``time_s = frame / fps`` (overrides container timestamps; image
        sequences without it get ``time_s = frame``).
    calibration : optional
        A calibration (picklable, e.g. ``pilevision.calibrate.calibration.Calibration``) for every
        frame. Default: ``calibrate_fn`` on each source's first frame where it succeeds
        (frames before that are failed rows).
    frame_fn : callable, optional
        ``frame_fn(grey_image, calibration, **options)`` returning a row dict, or
        ``{"row": dict, "profile": (n, 3) array or None}``. Default
        ``pilevision.pipeline.analyze_frame_row``. Must be picklable for the process and
        Dask executors (a module-level function).
    calibrate_fn : callable or False, optional
        ``calibrate_fn(grey_image) -> calibration``; default
        ``pilevision.calibrate.calibration.find_cell``. ``False``: no calibration, ``frame_fn`` gets
        ``None``.
    recheck_every : int
        Every this many frames of a source, the worker runs ``calibrate_fn`` again and a
        warning is logged when a corner moved more than ``moved_tol_px``; 0 disables.
    max_in_flight : int, optional
        Tasks submitted but not yet written (default ``2 * workers + 2``): bounds memory.
    split_videos : bool
        Process executor: cut each video into segments (at keyframes where possible,
        :func:`pilevision.io.video.split_video`) that the workers decode themselves, so
        decoding runs in parallel too and no frames are shipped between processes. A
        segment's rows arrive together (a kill loses the segments in flight). False:
        decode in this process and ship the grey frames.
    report : bool
        Afterwards call ``pilevision.report.build.build_report(out_dir)``.

    Returns
    -------
    BatchSummary

    Raises
    ------
    ValueError
        Invalid arguments (named).
    PilevisionError
        Inputs that do not exist, a non-empty ``out_dir`` without ``force``/``resume``,
        a worker process that died (the rows so far are kept: resume).

    Notes
    -----
    The process executor starts its workers with ``forkserver`` (``spawn`` where that is
    missing): a script that calls ``run_batch`` must guard it with
    ``if __name__ == "__main__":``, as for any such pool, and ``frame_fn`` must be
    importable (not a lambda or a function defined under that guard).

    Examples
    --------
    >>> from pilevision.batch.run import run_batch
    >>> s = run_batch(["growing.mp4"], "run1", options={"material": "sand"},
    ...               workers=2)                                    # doctest: +SKIP
    >>> s.counts, s.frames_per_s                                    # doctest: +SKIP
    ({'ok': 36}, 7.5)
    """
    t_start = time.perf_counter()
    if scheduler:
        if executor == "serial":
            raise ValueError("executor: 'serial' cannot use a scheduler; use 'dask'")
        executor = "dask"
    if executor not in EXECUTORS:
        raise ValueError(f"executor: must be one of {EXECUTORS}, got {executor!r}")
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
            else (os.cpu_count() or 1)
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers: must be a positive integer, got {workers!r}")
    workers = int(workers)
    if int(recheck_every) != recheck_every or recheck_every < 0:
        raise ValueError(f"recheck_every: must be a non-negative integer, got {recheck_every!r}")
    if max_in_flight is None:
        max_in_flight = 2 * workers + 2
    if max_in_flight < 1:
        raise ValueError(f"max_in_flight: must be positive, got {max_in_flight!r}")
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps: must be a positive finite number, got {fps!r}")
    options, record, calibration = _run_options(options, frame_fn, calibration)
    outlet_assumed = frame_fn is None and options.get("funnel_outlet_cm") is None
    sources = expand_inputs(inputs)          # raises for missing inputs before any writing
    if calibration is not None:
        _check_given_calibration(calibration, sources, options, start, stop, step)
    out = Path(out_dir)
    _prepare_out_dir(out, resume=resume, force=force)
    frame_fn_is_default = frame_fn is None
    frame_fn = frame_fn if frame_fn is not None else _default_frame_fn()
    # what makes the rows what they are: a resume must match the run it continues
    fingerprint = json.loads(dumps({
        "options": record,
        "selection": {"start": start, "stop": stop, "step": step, "fps": fps},
        "frame_fn": f"{getattr(frame_fn, '__module__', '?')}."
                    f"{getattr(frame_fn, '__qualname__', repr(frame_fn))}",
        "calibration": calibration_dict(calibration) if calibration is not None else None,
        "inputs": {src.name: _input_identity(src) for src in sources},
    }, default=_jsonable))
    if resume:
        _check_resume(out, fingerprint, sources,
                      normalize=_normalized_options if frame_fn_is_default else None)
    if outlet_assumed:                       # (said once the run is sure to start)
        log.warning("H = funnel outlet - h_m with the outlet assumed at the cell's top "
                    "edge (%g cm above the floor): give --funnel-outlet-cm",
                    float(tuple(options.get("cell_size_cm", (45.0, 22.0)))[1]))
    write_json_atomic(out / "run.json", {"status": "running", "run": fingerprint,
                                         "pilevision_version": __version__})
    if calibrate_fn is False:
        calibrate_fn = None
        need_cal = False
    else:
        need_cal = calibration is None
        if calibrate_fn is None and (need_cal or recheck_every):
            try:
                calibrate_fn = _default_calibrate_fn(options)
            except PilevisionError:
                if need_cal:
                    raise
                calibrate_fn = None     # a given calibration, nothing to recheck with

    # ---- working files, resume state
    frames_path, profiles_path = out / "frames.csv", out / "profiles.csv"
    done: set[tuple[str, int]] = set()
    profile_blocks: dict = {}       # (source, frame) -> byte range in profiles.csv
    if resume:
        kept = [r for r in read_csv_rows(frames_path, tables.FRAME_COLUMNS)
                if r[3] in _DONE_STATUSES]
        done = {(r[0], int(r[1])) for r in kept}
        write_csv_atomic(frames_path, tables.FRAME_COLUMNS, kept)
        if profiles_path.exists():
            profile_blocks = sort_csv_blocks(profiles_path, tables.PROFILE_COLUMNS, None,
                                             keep=lambda src, frame: (src, frame) in done)
    else:
        for path in (frames_path, profiles_path):
            path.unlink(missing_ok=True)
    frames_sink = CsvAppender(frames_path, tables.FRAME_COLUMNS)
    profiles_sink: list = [CsvAppender(profiles_path, tables.PROFILE_COLUMNS)
                           if profiles_path.exists() else None]

    # ---- progress
    expected = [_expected_frames(s, start, stop, step) for s in sources] if progress else []
    total = None
    if progress and all(e is not None for e in expected):
        names = {s.name for s in sources}
        total = sum(expected) - sum(1 for s, f in done if s in names)
    from tqdm.auto import tqdm
    bar = tqdm(total=total, unit="frame", disable=not progress, dynamic_ncols=True,
               desc="pilevision batch")

    stats = {"processed": 0, "skipped": 0, "fn_s": 0.0, "decode_s": 0.0}
    calibrations: dict[str, object] = {}
    moved: list[tuple[str, int, float]] = []

    def handle(res: dict) -> None:
        if "results" in res:                 # a video segment decoded by the worker
            stats["skipped"] += res["skipped"]
            for r in res["results"]:
                handle(r)
            return
        row = res["row"]
        text = res.get("profile_csv")
        if text:
            if profiles_sink[0] is None:
                profiles_sink[0] = CsvAppender(profiles_path, tables.PROFILE_COLUMNS)
            k = (str(row["source"]), int(row["frame"]))
            profile_blocks.pop(k, None)          # a frame written again: its last block
            profile_blocks[k] = profiles_sink[0].write_text(text)
        frames_sink.write([[fmt_cell(row[c]) for c in tables.FRAME_COLUMNS]])
        if row["status"] == tables.STATUS_FAILED:
            log.warning("%s frame %d failed: %s", row["source"], row["frame"], row["error"])
        shift = res.get("shift_px", math.nan)
        if shift > moved_tol_px:
            moved.append((row["source"], row["frame"], shift))
            log.warning("%s frame %d: the cell moved by %.1f px since it was calibrated",
                        row["source"], row["frame"], shift)
        stats["processed"] += 1
        stats["fn_s"] += res.get("elapsed_s", 0.0)
        bar.update(1)

    def failed(item: FrameItem, error: str) -> None:
        handle({"row": complete_row(item.source, item.frame, item.time_s, error=error)})

    # image files are read where the frame runs (in parallel), except on Dask, whose
    # workers may not see this machine's files: there the arrays are shipped. Videos are
    # cut into segments that the process workers decode themselves (split_videos).
    lazy = executor != "dask"
    split = split_videos and executor == "processes"

    def timed(items):
        while True:
            t0 = time.perf_counter()
            item = next(items, None)
            stats["decode_s"] += time.perf_counter() - t0
            if item is None:
                return
            yield item

    def frame_tasks(src: Source, items, state: dict, until_calibrated: bool):
        """Tasks of single frames; with ``until_calibrated``, stop after the frame where
        the cell was found and return its index (None: never found)."""
        for item in timed(items):
            skip = (item.source, item.frame) in done
            if skip and not (need_cal and state["cal"] is None):
                stats["skipped"] += 1
                continue
            if item.error is not None:
                if skip:
                    stats["skipped"] += 1
                else:
                    failed(item, f"decode: {item.error}")
                continue
            image, found = item.image, False
            if need_cal and state["cal"] is None:
                # the same frames as a fresh run, so a resumed run calibrates identically
                try:
                    image = item.load()
                    state["cal"] = calibrate_fn(image)
                    calibrations[src.name] = state["cal"]
                    found = True
                    log.info("%s: cell found on frame %d", src.name, item.frame)
                except Exception as exc:
                    if skip:
                        stats["skipped"] += 1
                    else:
                        failed(item, f"calibration: {one_line(exc)}")
                    continue
            if skip:
                stats["skipped"] += 1
            else:
                state["since"] += 1
                recheck = bool(recheck_every) and state["since"] >= recheck_every
                if recheck:
                    state["since"] = 0
                yield {"source": item.source, "frame": item.frame, "time_s": item.time_s,
                       "image": image, "path": item.path, "calibration": state["cal"],
                       "recheck": recheck}
            if found and until_calibrated:
                return item.frame
        return None

    def segment_tasks(src: Source, state: dict, segs: list, begin: int):
        mine = {f for s_, f in done if s_ == src.name}
        for seg in segs:
            if seg.end <= begin:
                continue
            if seg.begin < begin:        # same keyframe to seek to, later first frame
                seg = seg.starting_at(begin)
            sel = [f for f in range(max(seg.begin, start or 0), seg.end)
                   if (f - (start or 0)) % step == 0]
            skip = frozenset(f for f in sel if f in mine)
            if len(skip) == len(sel):
                stats["skipped"] += len(skip)
                continue
            state["since"] += len(sel)          # recheck about every recheck_every frames
            recheck = bool(recheck_every) and state["since"] >= recheck_every
            if recheck:
                state["since"] = 0
            yield {"segment": seg, "source": src.name, "start": start, "stop": stop,
                   "step": step, "fps": fps, "skip": skip, "calibration": state["cal"],
                   "recheck": recheck}

    def video_segments(src: Source) -> list:
        try:
            return split_video(src.paths[0], begin=start or 0, end=stop, n_parts=4 * workers,
                               max_frames=SEGMENT_MAX_FRAMES, taper=True)
        except Exception as exc:            # unreadable here: the one-pass reader reports it
            log.debug("%s: cannot split (%s)", src.name, exc)
            return []

    def counted(items, count: list):
        for item in items:
            count[0] += 1
            yield item

    def no_frames(src: Source) -> None:
        """A source that gave no frame at all: one failed row says why."""
        first = start or 0
        if (src.name, first) in done:
            stats["skipped"] += 1
            return
        n_all = _expected_frames(src, None, None, 1)
        if stop is not None and stop <= first:
            why = f"no frame selected: --stop {stop} is not after --start {first}"
        elif n_all and first >= n_all:
            why = f"no frame selected: --start {first} is past its last frame ({n_all} frames)"
        elif first > 0:
            why = (f"no frame at or after --start {first} (the file is shorter, or its "
                   "frames cannot be decoded)")
        else:
            why = "no frame could be decoded (the file holds none, or is cut short)"
        failed(FrameItem(src.name, first, math.nan), f"decode: {src.name}: {why}")

    def tasks() -> Iterator[dict]:
        for src in sources:
            state = {"cal": calibration, "since": 0}
            count = [0]
            items = counted(iter_source(src, start=start, stop=stop, step=step, fps=fps,
                                        lazy=lazy), count)
            segs = video_segments(src) if split and src.kind == "video" else []
            if len(segs) < 2:   # one keyframe (or images): decode here, ship the frames
                yield from frame_tasks(src, items, state, False)
            else:
                begin = start or 0
                if need_cal:
                    found_at = yield from frame_tasks(src, items, state, True)
                    begin = None if found_at is None else found_at + 1
                items.close()
                if begin is not None:
                    yield from segment_tasks(src, state, segs, begin)
            if not segs and count[0] == 0:
                no_frames(src)
            elif need_cal and state["cal"] is None:
                log.warning("%s: the cell was not found on any frame", src.name)

    try:
        from contextlib import nullcontext

        from tqdm.contrib.logging import logging_redirect_tqdm
        with logging_redirect_tqdm() if progress else nullcontext():
            n_workers = run_executor(executor, tasks(), handle, frame_fn, calibrate_fn,
                                     options, workers=1 if executor == "serial" else workers,
                                     scheduler=scheduler, max_in_flight=max_in_flight)
    finally:
        bar.close()
        frames_sink.close()
        if profiles_sink[0] is not None:
            profiles_sink[0].close()

    # ---- final sorted tables (atomic)
    order = {s.name: i for i, s in enumerate(sources)}

    def key(r):
        return (order.get(r[0], len(order)), r[0], int(r[1]))

    rows = read_csv_rows(frames_path, tables.FRAME_COLUMNS)
    latest: dict = {}
    for r in rows:                  # a frame written twice (killed mid-resume): keep the last
        latest[(r[0], int(r[1]))] = r
    rows = sorted(latest.values(), key=key)
    write_csv_atomic(frames_path, tables.FRAME_COLUMNS, rows)
    if profiles_path.exists():  # streamed: memory does not grow with the frame count
        sort_csv_blocks(profiles_path, tables.PROFILE_COLUMNS,
                        lambda src, frame: key((src, frame)),
                        blocks=profile_blocks if profile_blocks else None)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r[3]] = counts.get(r[3], 0) + 1

    wall = time.perf_counter() - t_start
    n = stats["processed"]
    run_info = {
        "status": "done",
        "run": fingerprint,
        "pilevision_version": __version__,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "inputs": [str(p) for p in ([inputs] if isinstance(inputs, (str, os.PathLike))
                                    else inputs)],
        "sources": [{"name": s.name, "kind": s.kind, "n_files": len(s.paths)}
                    for s in sources],
        "options": record,
        "selection": fingerprint["selection"],
        "frame_fn": fingerprint["frame_fn"],
        "executor": executor, "workers": n_workers, "scheduler": scheduler,
        "resume": bool(resume),
        "calibration_given": calibration is not None,
        "calibration": ({"*": calibration_dict(calibration)} if calibration is not None
                        else {k: calibration_dict(v) for k, v in calibrations.items()}),
        "cell_moved": [{"source": s, "frame": f, "shift_px": d} for s, f, d in moved],
        "counts": counts,
        "n_frames": len(rows),
        "n_processed": n,
        "n_skipped": stats["skipped"],
        "timings": {"wall_s": wall, "frames_per_s": n / wall if wall > 0 else math.nan,
                    "decode_s": stats["decode_s"], "frame_s_total": stats["fn_s"],
                    "frame_s_mean": stats["fn_s"] / n if n else math.nan},
    }
    write_json_atomic(out / "run.json", run_info)

    built = False
    if report:
        from ..report import build as _report
        t0 = time.perf_counter()
        _report.build_report(out)
        built = True
        log.info("report built in %.1f s", time.perf_counter() - t0)
    return BatchSummary(out_dir=out, counts=counts, n_processed=n, n_skipped=stats["skipped"],
                        wall_s=wall, frames_per_s=n / wall if wall > 0 else math.nan,
                        executor=executor, workers=n_workers, report_built=built,
                        cell_moved=tuple(moved))
