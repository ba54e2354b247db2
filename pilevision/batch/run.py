"""Whole experiments: frames in, ``frames.csv`` (+ ``profiles.csv``, ``run.json``) out.

The batch layer only iterates, parallelises, records progress and writes: the per-frame work
is a pure function ``frame_fn(grey_image, calibration, **options)`` (by default
``pilevision.pipeline.analyze_frame_row``) that knows nothing about frames, files or
workers. The rows: :data:`pilevision.tables.FRAME_COLUMNS` (the docs' output-tables page).

Executors: ``"serial"`` (in this process), ``"processes"`` (a local process pool, one
OpenCV thread per worker, a bounded number of frames in flight) and ``"dask"``
(``dask.distributed``: a scheduler address or a LocalCluster). All three call the same
task function on the same inputs, so they give the same rows.

Fault tolerance: a frame that cannot be decoded, calibrated or fitted becomes a row with
``status="failed"`` and ``error``; rows are appended to ``frames.csv`` and flushed as they
arrive (a kill loses at most the frames in flight); ``resume=True`` skips the frames
already there (those whose profile rows are all in ``profiles.csv``), after checking that
the inputs and settings are those of the rows written; the final, sorted tables replace
the working files atomically. The output folder is locked for the whole run
(:mod:`pilevision.batch.lock`); a run that ends early leaves ``run.json`` saying
``"interrupted"`` or ``"failed"``. The docs' guarantees page lists what holds when.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .. import tables
from .._json import dumps
from .._startup import settle_gc
from .._version import __version__
from ..errors import PilevisionError
from ..io.video import expand_inputs, iter_source
from ..options import FrameOptions
from . import profile_store
from .feed import RowWriter, RunStats, Selection, TaskFeed, expected_frames
from .lock import OutputLock
from .resume import (
    ROWS_INDEX,
    check_resume,
    expected_profile_rows,
    input_identity,
    normalized_options,
    prepare_out_dir,
    profile_rows_in,
    profile_rows_json,
    write_profile_rows,
)
from .sinks import (
    _jsonable,
    calibration_dict,
    csv_sorted,
    read_csv_rows,
    read_frames_table,
    sort_csv_blocks,
    status_counts,
    write_csv_atomic,
    write_json_atomic,
)
from .tasks import (
    EXECUTORS,
    PROFILE_POINTS,
    decimate_profile,
    one_line,
    process_frame,
    process_video_chunk,
    run_executor,
)

__all__ = [
    "BatchSummary",
    "run_batch",
    "process_frame",
    "process_video_chunk",
    "decimate_profile",
    "read_frames_table",
    "EXECUTORS",
    "PROFILE_POINTS",
]

log = logging.getLogger(__name__)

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
    """``find_cell`` with the run's cell size and camera response (picklable partial); for
    the pipeline's options, ``calibrate_frame``: the funnel's outlet too, looked for once
    for the source's frames (unless the options give it)."""
    kw = {k: options[k] for k in ("cell_size_cm", "response") if options.get(k) is not None}
    if "funnel_outlet_cm" in options and "lighting" in options:   # (FrameOptions' fields)
        from ..pipeline import calibrate_frame
        return functools.partial(calibrate_frame, lighting=options["lighting"],
                                 funnel_outlet_cm=options["funnel_outlet_cm"], **kw)
    from ..calibrate.calibration import find_cell
    return functools.partial(find_cell, **kw)


def _outlet_fn(calibration, options: dict):
    """For a calibration given without the funnel's outlet (``--corners``, ``--scale``, a
    ``--pick`` file) and the pipeline's options without ``funnel_outlet_cm``:
    :func:`pilevision.pipeline.outlet_once` with them (picklable partial), which a source's
    first frame runs; else None (each frame then looks, as a still does)."""
    from ..calibrate.calibration import Calibration

    if not isinstance(calibration, Calibration) or calibration.funnel_outlet is not None:
        return None
    if "lighting" not in options or options.get("funnel_outlet_cm", 0.0) is not None:
        return None
    from ..pipeline import outlet_once
    return functools.partial(outlet_once, options=options)


def _check_given_calibration(calibration, sources, options, sel: Selection) -> None:
    """A calibration given for the run must fit each input: checked on its first frame
    (the cell's edges where the corners put them), before anything is written."""
    from ..calibrate.calibration import Calibration

    if not isinstance(calibration, Calibration):
        return
    def first_ok(src, until, threads=True):
        items = iter_source(src, start=sel.start, stop=until, step=sel.step, threads=threads)
        try:
            return next((it for it in items if it.error is None), None)
        finally:
            items.close()

    one = (sel.start or 0) + 1
    for src in sources:
        # the first selected frame alone first, decoded on this thread: a video's decoder
        # then stops at it (about 35 ms less for 1080p H.264 than decoding on); failing
        # that, the first that reads
        first = first_ok(src, one if sel.stop is None else min(sel.stop, one), threads=False)
        if first is None:
            first = first_ok(src, sel.stop)
        if first is not None:
            calibration.fits_image(first.load(), options.get("response", "auto"),
                                   source=src.name)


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


def run_batch(inputs, out_dir, *, options: FrameOptions | dict | None = None,
              workers: int | None = None,
              executor: str = "processes", scheduler: str | None = None,
              resume: bool = False, force: bool = False, progress: bool = True,
              start: int | None = None, stop: int | None = None, step: int = 1,
              fps: float | None = None, calibration=None,
              frame_fn: Callable | None = None, calibrate_fn: Callable | None | bool = None,
              recheck_every: int = 50, moved_tol_px: float = 2.0,
              max_in_flight: int | None = None, split_videos: bool = True,
              report: bool = True, report_kw: dict | None = None,
              profiles_format: str = "parquet") -> BatchSummary:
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
        failed, with all their profile rows); a torn last line from a killed run is
        dropped. Refused when ``run.json`` is missing or unreadable, or records other
        inputs or settings.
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
        ``pilevision.calibrate.calibration.find_cell`` (for the pipeline's ``frame_fn``,
        ``pilevision.pipeline.calibrate_frame``, which also looks for the funnel's outlet
        once for the source's frames). ``False``: no calibration, ``frame_fn`` gets
        ``None``.
    recheck_every : int
        Every this many frames of a source, the worker runs ``calibrate_fn`` again and a
        warning is logged when a corner moved more than ``moved_tol_px``; 0 disables.
    max_in_flight : int, optional
        Tasks submitted but not yet written (default ``2 * workers + 2``): bounds memory.
    split_videos : bool
        Process executor: cut each video into chunks (at keyframes where possible,
        :func:`pilevision.io.video.split_video`) that the workers decode themselves, so
        decoding runs in parallel too and no frames are shipped between processes. A
        chunk's rows arrive together (a kill loses the chunks in flight). False:
        decode in this process and ship the grey frames.
    report : bool
        Afterwards call ``pilevision.report.build.build_report(out_dir, **report_kw)``
        (while the run still holds its folder).
    report_kw : dict, optional
        Keyword arguments of the report (``gap_cm``, ``bulk_density_g_cm3``, ...).
    profiles_format : {"parquet", "csv"}
        How the profiles are stored: the ``profiles.parquet/`` store (read it with
        :func:`pilevision.batch.read_profiles`) or ``profiles.csv``. Recorded in
        ``run.json``; a resumed run must use the run's.

    Returns
    -------
    BatchSummary

    Raises
    ------
    ValueError
        Invalid arguments (named).
    PilevisionError
        Inputs that do not exist, a non-empty ``out_dir`` without ``force``/``resume``,
        a resume that does not match, ``out_dir`` held by another live run
        (:class:`~pilevision.batch.lock.OutputBusyError`), a worker process that died
        (the rows so far are kept: resume).
    KeyboardInterrupt
        Ctrl-C (or SIGTERM, as the command line raises it): the workers are ended,
        ``run.json`` says ``"interrupted"``, the rows so far are kept.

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
    executor, workers, max_in_flight = _check_execution(
        executor, scheduler, workers, recheck_every, max_in_flight, fps)
    if executor == "processes":
        from . import _server

        _server.start()    # its fork server loads the stages while this checks, locks, ...
    sel = Selection(start, stop, step, fps)
    profile_store.check_format(profiles_format)
    options, record, calibration = _run_options(options, frame_fn, calibration)
    sources = expand_inputs(inputs)          # raises for missing inputs before any writing
    if calibration is not None:
        _check_given_calibration(calibration, sources, options, sel)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PilevisionError(f"{out}: exists and is not a folder")
    with OutputLock(out, command="pilevision batch"):   # one writer, before any write
        prepare_out_dir(out, resume=resume, force=force)
        fingerprint = _fingerprint(record, sel, frame_fn, calibration, sources)
        if resume:
            check_resume(out, fingerprint,
                         normalize=normalized_options if frame_fn is None else None)
            profile_store.check_resume_format(out, profiles_format)
        job = _Job(out=out, inputs=inputs, sources=sources, sel=sel, options=options,
                   record=record, calibration=calibration, fingerprint=fingerprint,
                   frame_fn=frame_fn if frame_fn is not None else _default_frame_fn(),
                   executor=executor, workers=workers, scheduler=scheduler,
                   max_in_flight=max_in_flight, resume=resume, progress=progress,
                   split_videos=split_videos, recheck_every=recheck_every,
                   moved_tol_px=moved_tol_px, profiles_format=profiles_format)
        if resume:          # the profile rows a finished run recorded: into the index
            write_profile_rows(out, expected_profile_rows(out))
        write_json_atomic(out / "run.json", {"status": "running", "run": fingerprint,
                                             "profiles_format": profiles_format,
                                             "pilevision_version": __version__})
        stats = RunStats()
        try:
            counts, n_rows, n_workers = _work(job, stats, calibrate_fn)
        except BaseException as exc:         # the rows so far stay, for --resume
            _record_early_end(out, fingerprint, stats, exc)
            raise
        settle_gc()     # (the command line's process: its start-up's objects, frozen)
        wall = time.perf_counter() - t_start
        n = stats.processed
        done_record = _run_record(
            fingerprint, inputs, sources, record, calibration, stats, counts, n_rows, wall,
            executor=executor, workers=n_workers, scheduler=scheduler, resume=resume,
            profiles_format=profiles_format)
        done_record["profile_rows"] = profile_rows_json(expected_profile_rows(out),
                                                        _frame_keys(out))
        write_json_atomic(out / "run.json", done_record)
        (out / ROWS_INDEX).unlink(missing_ok=True)     # (run.json holds the counts now)
        built = False
        if report:
            from ..report import build as _report
            t0 = time.perf_counter()
            _report.build_report(out, **(report_kw or {}))
            built = True
            log.info("report built in %.1f s", time.perf_counter() - t0)
    return BatchSummary(out_dir=out, counts=counts, n_processed=n, n_skipped=stats.skipped,
                        wall_s=wall, frames_per_s=n / wall if wall > 0 else math.nan,
                        executor=executor, workers=n_workers, report_built=built,
                        cell_moved=tuple(stats.moved))


@dataclass(frozen=True)
class _Job:
    """What a run does, once its arguments are checked and its folder is locked."""

    out: Path
    inputs: object
    sources: list
    sel: Selection
    options: dict
    record: dict
    calibration: object
    fingerprint: dict
    frame_fn: Callable
    executor: str
    workers: int
    scheduler: str | None
    max_in_flight: int
    resume: bool
    progress: bool
    split_videos: bool
    recheck_every: int
    moved_tol_px: float
    profiles_format: str = "parquet"


def _work(job: _Job, stats: RunStats, calibrate_fn) -> tuple[dict, int, int]:
    """Every frame through the executor into the working tables, then the sorted final
    tables: ``(rows by status, rows, workers used)``."""
    out, sel = job.out, job.sel
    calibrate_fn, need_cal = _calibrate_fn(calibrate_fn, job.calibration,
                                           job.recheck_every, job.options)
    done, profile_blocks = _working_files(out, job.resume)
    store, done = profile_store.open_for_run(out, job.profiles_format, job.resume, done)
    from tqdm.auto import tqdm
    total = _progress_total(job.sources, sel, done)
    bar = tqdm(total=total if job.progress else None,
               unit="frame", disable=not job.progress, dynamic_ncols=True,
               desc="pilevision batch")
    if job.executor != "dask" or job.scheduler is None:   # (a cluster's: pilevision compile)
        from .._compile import prepare
        prepare("batch", bar=bar, frames=total)
    writer = RowWriter(out / "frames.csv", out / "profiles.csv", stats, bar,
                       job.moved_tol_px, profile_blocks, store=store,
                       index_path=out / ROWS_INDEX if store is None else None)
    feed = TaskFeed(job.sources, sel, done=done, calibration=job.calibration,
                    calibrate_fn=calibrate_fn, need_cal=need_cal,
                    recheck_every=job.recheck_every, workers=job.workers,
                    lazy=job.executor != "dask",
                    split=job.split_videos and job.executor == "processes",
                    writer=writer, stats=stats,
                    outlet_fn=_outlet_fn(job.calibration, job.options))
    try:
        from contextlib import nullcontext

        from tqdm.contrib.logging import logging_redirect_tqdm
        with logging_redirect_tqdm() if job.progress else nullcontext():
            tasks = iter(feed)
            if store is not None and job.executor == "processes":
                tasks = _after_first(tasks, store.prefetch)
            n_workers = run_executor(
                job.executor, tasks, writer, job.frame_fn, calibrate_fn, job.options,
                workers=1 if job.executor == "serial" else job.workers,
                scheduler=job.scheduler, max_in_flight=job.max_in_flight)
    finally:
        bar.close()
        writer.close()
    counts, n_rows = _final_tables(out, job.sources, profile_blocks)
    return counts, n_rows, n_workers


# --------------------------------------------------------------------------- steps
def _after_first(tasks, fn: Callable):
    """``tasks``, calling ``fn()`` once the first is made (a source's cell found: then the
    run waits for its workers)."""
    for task in tasks:
        fn()
        yield task
        break
    yield from tasks


def _record_early_end(out: Path, fingerprint: dict, stats: RunStats,
                      exc: BaseException) -> None:
    """``run.json`` of a run that ended before its last frame: ``"interrupted"`` (Ctrl-C,
    SIGTERM) or ``"failed"``, and why (not written if the disk is full: it then still
    says ``"running"``, as true: the run did not finish)."""
    interrupted = isinstance(exc, KeyboardInterrupt)
    try:
        write_json_atomic(out / "run.json", {
            "status": "interrupted" if interrupted else "failed",
            "error": "interrupted" if interrupted else one_line(exc),
            "run": fingerprint, "pilevision_version": __version__,
            "ended_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "n_processed": stats.processed, "n_skipped": stats.skipped})
    except OSError as err:
        log.debug("%s: run.json not updated: %s", out, err)


def _run_record(fingerprint, inputs, sources, record, calibration, stats: RunStats,
                counts: dict, n_rows: int, wall: float, **execution) -> dict:
    """``run.json`` of a finished run (``execution``: executor, workers, scheduler,
    resume)."""
    n = stats.processed
    given = {"*": calibration_dict(calibration)} if calibration is not None else None
    return {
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
        "executor": execution["executor"], "workers": execution["workers"],
        "scheduler": execution["scheduler"],
        "resume": bool(execution["resume"]),
        "profiles_format": execution["profiles_format"],
        "calibration_given": calibration is not None,
        "calibration": given or {k: calibration_dict(v)
                                 for k, v in stats.calibrations.items()},
        "cell_moved": [{"source": s, "frame": f, "shift_px": d} for s, f, d in stats.moved],
        "counts": counts,
        "n_frames": n_rows,
        "n_processed": n,
        "n_skipped": stats.skipped,
        "timings": {"wall_s": wall, "frames_per_s": n / wall if wall > 0 else math.nan,
                    "decode_s": stats.decode_s, "frame_s_total": stats.fn_s,
                    "frame_s_mean": stats.fn_s / n if n else math.nan},
    }


def _check_execution(executor, scheduler, workers, recheck_every, max_in_flight, fps):
    """The executor, worker count and in-flight bound the arguments ask for (ValueError
    naming the argument for an invalid one)."""
    if scheduler:
        if executor == "serial":
            raise ValueError("executor: 'serial' cannot use a scheduler; use 'dask'")
        executor = "dask"
    if executor not in EXECUTORS:
        raise ValueError(f"executor: must be one of {tuple(EXECUTORS)}, got {executor!r}")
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
    return executor, workers, max_in_flight


def _fingerprint(record, sel: Selection, frame_fn, calibration, sources) -> dict:
    """What makes the rows what they are (a resume must match the run it continues), as
    strict JSON reads it back."""
    fn = frame_fn if frame_fn is not None else _default_frame_fn()
    return json.loads(dumps({
        "options": record,
        "selection": sel.to_dict(),
        "frame_fn": f"{getattr(fn, '__module__', '?')}."
                    f"{getattr(fn, '__qualname__', repr(fn))}",
        "calibration": calibration_dict(calibration) if calibration is not None else None,
        "inputs": {src.name: input_identity(src) for src in sources},
    }, default=_jsonable))


def _calibrate_fn(calibrate_fn, calibration, recheck_every, options):
    """``(the function that finds the cell or None, whether each source needs it)``."""
    if calibrate_fn is False:
        return None, False
    need_cal = calibration is None
    if calibrate_fn is None and (need_cal or recheck_every):
        try:
            calibrate_fn = _default_calibrate_fn(options)
        except PilevisionError:
            if need_cal:
                raise
            calibrate_fn = None     # a given calibration, nothing to recheck with
    return calibrate_fn, need_cal


def _working_files(out: Path, resume: bool) -> tuple[set, dict]:
    """``(frames done, their profile blocks)``: the rows a resumed run keeps (ok or
    failed, with every profile row the run wrote for them; a torn last line dropped),
    or none after removing the working tables. A frame whose profile rows are not all
    in profiles.csv (the file cut short or removed) is done again."""
    frames_path, profiles_path = out / "frames.csv", out / "profiles.csv"
    if not resume:
        for path in (frames_path, profiles_path, out / ROWS_INDEX):
            path.unlink(missing_ok=True)
        return set(), {}
    expected = expected_profile_rows(out)
    have = profile_rows_in(profiles_path) if any(expected.values()) else {}

    def whole(k) -> bool:
        n = expected.get(k)
        return n is None or have.get(k, 0) == n      # (None: a run of an earlier version)

    kept, redo = [], 0
    for r in read_csv_rows(frames_path, tables.FRAME_COLUMNS):
        if r[3] in _DONE_STATUSES:
            if whole((r[0], int(r[1]))):
                kept.append(r)
            else:
                redo += 1
    if redo:
        log.warning("%s: %d frames done again: their rows in profiles.csv are missing or "
                    "cut short", out, redo)
    done = {(r[0], int(r[1])) for r in kept}
    write_csv_atomic(frames_path, tables.FRAME_COLUMNS, kept)
    write_profile_rows(out, {k: n for k, n in expected.items() if k in done})
    blocks: dict = {}
    if profiles_path.exists():
        blocks = sort_csv_blocks(profiles_path, tables.PROFILE_COLUMNS, None,
                                 keep=lambda src, frame: (src, frame) in done)
    return done, blocks


def _frame_keys(out: Path) -> list:
    """``(source, frame)`` of every row of frames.csv, in its order."""
    return [(r[0], int(r[1])) for r in read_csv_rows(out / "frames.csv", tables.FRAME_COLUMNS)]


def _progress_total(sources, sel: Selection, done: set) -> int | None:
    expected = [expected_frames(s, sel) for s in sources]
    if not all(e is not None for e in expected):
        return None
    names = {s.name for s in sources}
    return sum(expected) - sum(1 for s, f in done if s in names)


def _final_tables(out: Path, sources, profile_blocks: dict) -> tuple[dict, int]:
    """Sort frames.csv and profiles.csv by source and frame (atomically; a frame written
    twice, as by a kill mid-resume, keeps its last rows); ``(rows by status, rows)``."""
    order = {s.name: i for i, s in enumerate(sources)}

    def key(r):
        return (order.get(r[0], len(order)), r[0], int(r[1]))

    frames_path, profiles_path = out / "frames.csv", out / "profiles.csv"
    # both streamed (a frame's row is one line, its block): memory holds the frames'
    # keys and byte ranges, not their rows
    if not csv_sorted(frames_path, lambda src, frame: key((src, frame))):
        sort_csv_blocks(frames_path, tables.FRAME_COLUMNS,
                        lambda src, frame: key((src, frame)))
    if profiles_path.exists():
        sort_csv_blocks(profiles_path, tables.PROFILE_COLUMNS,
                        lambda src, frame: key((src, frame)),
                        blocks=profile_blocks if profile_blocks else None)
    counts = status_counts(frames_path)
    return counts, sum(counts.values())
