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
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import tables
from ._batch_io import (
    CsvAppender,
    calibration_dict,
    fmt_cell,
    read_csv_rows,
    read_frames_table,
    write_csv_atomic,
    write_json_atomic,
)
from ._version import __version__
from .errors import PilevisionError
from .video import FrameItem, Source, expand_inputs, iter_source

__all__ = [
    "BatchSummary",
    "run_batch",
    "process_frame",
    "decimate_profile",
    "read_frames_table",
    "EXECUTORS",
    "PROFILE_POINTS",
]

log = logging.getLogger(__name__)

EXECUTORS = ("serial", "processes", "dask")
#: profiles are decimated to about this many points per frame before they are written
PROFILE_POINTS = 200
_OUTPUTS = ("frames.csv", "profiles.csv", "run.json")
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
        Whether ``pilevision.report.build_report`` ran.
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


# --------------------------------------------------------------------------- per frame
def decimate_profile(profile, n: int = PROFILE_POINTS) -> np.ndarray | None:
    """Profile points ``(x_cm, h_cm, h_fit_cm)`` as an ``(m, 3)`` float array, ``m <= n``.

    ``profile`` is an ``(k, 3)`` array-like, or a mapping / DataFrame with the columns
    ``x_cm``, ``h_cm``, ``h_fit_cm`` (the last one may be missing: NaN). Points are
    subsampled evenly (first and last kept), not averaged, so NaN gaps stay gaps.
    """
    if profile is None:
        return None
    if hasattr(profile, "keys") and "x_cm" in profile.keys():
        x = np.asarray(profile["x_cm"], float)
        h = np.asarray(profile["h_cm"], float)
        hf = (np.asarray(profile["h_fit_cm"], float) if "h_fit_cm" in profile.keys()
              else np.full_like(x, np.nan))
        arr = np.column_stack([x, h, hf])
    else:
        arr = np.asarray(profile, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"profile: expected shape (n, 3) (x_cm, h_cm, h_fit_cm), "
                             f"got {arr.shape}")
    if len(arr) > n:
        arr = arr[np.unique(np.linspace(0, len(arr) - 1, n).round().astype(int))]
    return arr


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".replace("\r", " ").replace("\n", " ")
    return text[:500]


def _split_result(out) -> tuple[dict, object]:
    """frame_fn's return value -> (row mapping, profile or None)."""
    if out is None:
        raise TypeError("frame_fn returned None; expected a row dict")
    if hasattr(out, "to_row") and not isinstance(out, dict):     # a FrameResult
        return dict(out.to_row()), getattr(out, "profile_points", None)
    if not isinstance(out, dict):
        raise TypeError(f"frame_fn returned {type(out).__name__}; expected a row dict")
    if "row" in out and isinstance(out["row"], dict):
        return dict(out["row"]), out.get("profile")
    return {k: v for k, v in out.items() if k != "profile"}, out.get("profile")


def _complete_row(source: str, frame: int, time_s: float, row: dict | None = None, *,
                  error: str | None = None) -> dict:
    """The full FRAME_COLUMNS row: missing keys None, batch keys from the batch layer."""
    full = dict.fromkeys(tables.FRAME_COLUMNS)
    if row:
        for k, v in row.items():
            if k in full:
                full[k] = v
    full["source"], full["frame"], full["time_s"] = source, int(frame), float(time_s)
    if error is not None:
        full["status"], full["error"] = tables.STATUS_FAILED, error
    elif not full["status"]:
        full["status"] = tables.STATUS_OK
    if full["status"] == tables.STATUS_FAILED and not full["error"]:
        full["error"] = "failed (no reason given)"
    return full


def _corners_of(cal) -> np.ndarray | None:
    """Pixel corners (4, 2) of a calibration, for the moved-cell check; None if unknown."""
    corners = getattr(cal, "corners_px", None)
    if corners is not None:
        return np.asarray(corners, float).reshape(-1, 2)
    H = getattr(cal, "H_cm2px", None)
    size = getattr(cal, "cell_size_cm", None)
    if size is None and hasattr(cal, "cell_w_cm"):
        size = (cal.cell_w_cm, cal.cell_h_cm)
    if H is None or size is None:
        return None
    w, h = (float(s) for s in size)
    pts = np.array([[0, h, 1], [w, h, 1], [w, 0, 1], [0, 0, 1]], float) @ np.asarray(H).T
    return pts[:, :2] / pts[:, 2:]


def _cell_shift_px(a, b) -> float:
    ca, cb = _corners_of(a), _corners_of(b)
    if ca is None or cb is None or ca.shape != cb.shape:
        return math.nan
    return float(np.max(np.hypot(*(ca - cb).T)))


def process_frame(task: dict, frame_fn: Callable, calibrate_fn: Callable | None,
                  options: dict) -> dict:
    """Run one frame: load, optionally recheck the cell, call ``frame_fn``, package.

    This is the one task function every executor calls. ``task`` holds ``source``,
    ``frame``, ``time_s``, ``calibration``, ``recheck`` (bool) and either ``image`` (grey
    array) or ``path`` (image file, read here). Never raises for a bad frame: the returned
    ``row`` has ``status="failed"`` and ``error``.

    Returns
    -------
    dict
        ``row`` (full FRAME_COLUMNS dict), ``profile`` ((m, 3) array or None),
        ``shift_px`` (cell movement found by the recheck, NaN if none was made) and
        ``elapsed_s`` (time in this function).
    """
    t0 = time.perf_counter()
    src, idx, t = task["source"], task["frame"], task["time_s"]
    out = {"row": None, "profile": None, "shift_px": math.nan, "elapsed_s": 0.0}
    image = task.get("image")
    try:
        if image is None:
            image = FrameItem(src, idx, t, path=task["path"]).load()
    except Exception as exc:
        out["row"] = _complete_row(src, idx, t, error=f"decode: {_one_line(exc)}")
    else:
        cal = task.get("calibration")
        if task.get("recheck") and calibrate_fn is not None and cal is not None:
            try:
                out["shift_px"] = _cell_shift_px(calibrate_fn(image), cal)
            except Exception as exc:  # a failed recheck is no evidence either way
                log.debug("%s frame %d: cell recheck failed: %s", src, idx, exc)
        try:
            row, profile = _split_result(frame_fn(image, cal, **options))
            out["profile"] = decimate_profile(profile)
            out["row"] = _complete_row(src, idx, t, row)
        except Exception as exc:
            out["row"] = _complete_row(src, idx, t, error=_one_line(exc))
            out["profile"] = None
    out["elapsed_s"] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------- workers
_WORKER: dict = {}


def _single_thread_opencv() -> None:
    if not _WORKER.get("cv2_single"):
        try:
            import cv2
            cv2.setNumThreads(1)
        except ImportError:  # pragma: no cover
            pass
        _WORKER["cv2_single"] = True


def _pool_init(frame_fn, calibrate_fn, options) -> None:
    _single_thread_opencv()
    _WORKER.update(frame_fn=frame_fn, calibrate_fn=calibrate_fn, options=options)


def _pool_task(task: dict) -> dict:
    return process_frame(task, _WORKER["frame_fn"], _WORKER["calibrate_fn"], _WORKER["options"])


def _dask_task(task, frame_fn, calibrate_fn, options) -> dict:
    _single_thread_opencv()
    return process_frame(task, frame_fn, calibrate_fn, options)


def _run_serial(tasks, handle, frame_fn, calibrate_fn, options, **_) -> int:
    for task in tasks:
        handle(process_frame(task, frame_fn, calibrate_fn, options))
    return 1


def _run_processes(tasks, handle, frame_fn, calibrate_fn, options, *, workers,
                   max_in_flight, **_) -> int:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    methods = mp.get_all_start_methods()
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload(["numpy", "cv2", "pilevision.batch"])
    pending: set = set()
    try:
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_init,
                                 initargs=(frame_fn, calibrate_fn, options)) as pool:
            try:
                for task in tasks:
                    pending.add(pool.submit(_pool_task, task))
                    while len(pending) >= max_in_flight:
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for f in done:
                            handle(f.result())
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        handle(f.result())
            except BaseException:
                for f in pending:
                    f.cancel()
                raise
    except BrokenProcessPool as exc:
        raise PilevisionError(f"a worker process died ({exc}); the rows written so far are "
                              "kept: run again with --resume") from None
    return workers


def _run_dask(tasks, handle, frame_fn, calibrate_fn, options, *, workers, scheduler,
              max_in_flight, **_) -> int:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise PilevisionError("the dask executor needs dask[distributed]: "
                              "pip install 'pilevision[dask]'") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        client = Client(cluster)
    try:
        n_workers = len(client.scheduler_info().get("workers", {})) or workers
        queue = as_completed()
        in_flight = 0
        for task in tasks:
            queue.add(client.submit(_dask_task, task, frame_fn, calibrate_fn, options,
                                    pure=False))
            in_flight += 1
            while in_flight >= max_in_flight:
                f = next(queue)
                handle(f.result())
                f.release()
                in_flight -= 1
        for f in queue:
            handle(f.result())
            f.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return n_workers


_EXECUTORS = {"serial": _run_serial, "processes": _run_processes, "dask": _run_dask}


# --------------------------------------------------------------------------- run
def _default_frame_fn():
    try:
        from .pipeline import analyze_frame_row
    except ImportError as exc:
        raise PilevisionError(f"no per-frame function: pilevision.pipeline is not "
                              f"available ({exc}); pass frame_fn=") from None
    return analyze_frame_row


def _default_calibrate_fn(options: dict):
    """``find_cell`` with the run's cell size and camera response (picklable partial)."""
    try:
        from .calibrate import find_cell
    except ImportError as exc:
        raise PilevisionError(f"no cell finder: pilevision.calibrate is not available "
                              f"({exc}); pass calibration= or calibrate_fn=") from None
    kw = {k: options[k] for k in ("cell_size_cm", "response") if options.get(k) is not None}
    return functools.partial(find_cell, **kw)


def _expected_frames(src: Source, start, stop, step) -> int | None:
    if src.kind == "images":
        n = len(src.paths)
    else:
        try:
            import av
            with av.open(src.paths[0]) as c:
                n = int(c.streams.video[0].frames or 0)
        except Exception:
            return None
        if n <= 0:
            return None
    return len(range(start or 0, min(n, stop) if stop is not None else n, step))


def _prepare_out_dir(out: Path, *, resume: bool, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise PilevisionError(f"{out}: exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not (resume or force):
        raise PilevisionError(f"{out}: output folder is not empty; use --force to overwrite "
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
              max_in_flight: int | None = None, report: bool = True) -> BatchSummary:
    """Process every frame of the inputs and write the tables into ``out_dir``.

    Parameters
    ----------
    inputs : str, path or list of them
        Video files, folders of images, image files, glob patterns (see
        :func:`pilevision.video.expand_inputs`).
    out_dir : str or path
        Output folder: ``frames.csv``, ``profiles.csv`` (if ``frame_fn`` returns
        profiles), ``run.json``, then whatever ``pilevision.report`` writes.
    options : dict, optional
        Keyword arguments for ``frame_fn`` (the ``pilevision fit`` options), recorded in
        ``run.json``. Must be picklable.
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
        A calibration (picklable, e.g. ``pilevision.calibrate.Calibration``) for every
        frame. Default: ``calibrate_fn`` on each source's first frame where it succeeds
        (frames before that are failed rows).
    frame_fn : callable, optional
        ``frame_fn(grey_image, calibration, **options)`` returning a row dict, or
        ``{"row": dict, "profile": (n, 3) array or None}``. Default
        ``pilevision.pipeline.analyze_frame_row``. Must be picklable for the process and
        Dask executors (a module-level function).
    calibrate_fn : callable or False, optional
        ``calibrate_fn(grey_image) -> calibration``; default
        ``pilevision.calibrate.find_cell``. ``False``: no calibration, ``frame_fn`` gets
        ``None``.
    recheck_every : int
        Every this many frames of a source, the worker runs ``calibrate_fn`` again and a
        warning is logged when a corner moved more than ``moved_tol_px``; 0 disables.
    max_in_flight : int, optional
        Frames submitted but not yet written (default ``2 * workers + 2``): bounds memory.
    report : bool
        Afterwards call ``pilevision.report.build_report(out_dir)`` if that module exists.

    Returns
    -------
    BatchSummary

    Raises
    ------
    ValueError
        Invalid arguments (named).
    PilevisionError
        Inputs that do not exist, a non-empty ``out_dir`` without ``force``/``resume``.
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
    if fps is not None and not fps > 0:
        raise ValueError(f"fps: must be positive, got {fps!r}")
    options = dict(options or {})
    # analyze_image-style options may carry the calibration: resolve it once, here
    given = options.pop("calibration", None)
    corners = options.pop("corners", None)
    if given is not None and corners is not None:
        raise ValueError("options: give 'calibration' or 'corners', not both")
    if calibration is None and given is not None:
        calibration = given
    if calibration is None and corners is not None:
        from .calibrate import from_corners
        calibration = from_corners(corners, tuple(options.get("cell_size_cm", (45.0, 22.0))))
    sources = expand_inputs(inputs)          # raises for missing inputs before any writing
    out = Path(out_dir)
    _prepare_out_dir(out, resume=resume, force=force)
    frame_fn = frame_fn if frame_fn is not None else _default_frame_fn()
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
    if resume:
        kept = [r for r in read_csv_rows(frames_path, tables.FRAME_COLUMNS)
                if r[3] in _DONE_STATUSES]
        done = {(r[0], int(r[1])) for r in kept}
        write_csv_atomic(frames_path, tables.FRAME_COLUMNS, kept)
        if profiles_path.exists():
            prof = [r for r in read_csv_rows(profiles_path, tables.PROFILE_COLUMNS)
                    if (r[0], int(r[1])) in done]
            write_csv_atomic(profiles_path, tables.PROFILE_COLUMNS, prof)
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
        row = res["row"]
        if res.get("profile") is not None and len(res["profile"]):
            if profiles_sink[0] is None:
                profiles_sink[0] = CsvAppender(profiles_path, tables.PROFILE_COLUMNS)
            profiles_sink[0].write(
                [row["source"], row["frame"], fmt_cell(x), fmt_cell(h), fmt_cell(hf)]
                for x, h, hf in res["profile"])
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
        handle({"row": _complete_row(item.source, item.frame, item.time_s, error=error)})

    # image files are read where the frame runs (in parallel), except on Dask, whose
    # workers may not see this machine's files: there the arrays are shipped
    lazy = executor != "dask"

    def tasks() -> Iterator[dict]:
        for src in sources:
            cal = calibration
            since_check = 0
            it = iter_source(src, start=start, stop=stop, step=step, fps=fps, lazy=lazy)
            while True:
                t0 = time.perf_counter()
                item = next(it, None)
                stats["decode_s"] += time.perf_counter() - t0
                if item is None:
                    break
                skip = (item.source, item.frame) in done
                if skip and not (need_cal and cal is None):
                    stats["skipped"] += 1
                    continue
                if item.error is not None:
                    if not skip:
                        failed(item, f"decode: {item.error}")
                    else:
                        stats["skipped"] += 1
                    continue
                image = item.image
                if need_cal and cal is None:
                    # the same frames as a fresh run, so a resumed run calibrates identically
                    try:
                        image = item.load()
                        cal = calibrate_fn(image)
                        calibrations[src.name] = cal
                        log.info("%s: cell found on frame %d", src.name, item.frame)
                    except Exception as exc:
                        if skip:
                            stats["skipped"] += 1
                        else:
                            failed(item, f"calibration: {_one_line(exc)}")
                        continue
                    if skip:
                        stats["skipped"] += 1
                        continue
                since_check += 1
                recheck = bool(recheck_every) and since_check >= recheck_every
                if recheck:
                    since_check = 0
                yield {"source": item.source, "frame": item.frame, "time_s": item.time_s,
                       "image": image, "path": item.path, "calibration": cal,
                       "recheck": recheck}
            if calibration is None and src.name not in calibrations and need_cal:
                log.warning("%s: the cell was not found on any frame", src.name)

    run = _EXECUTORS[executor]
    try:
        from contextlib import nullcontext

        from tqdm.contrib.logging import logging_redirect_tqdm
        with logging_redirect_tqdm() if progress else nullcontext():
            n_workers = run(tasks(), handle, frame_fn, calibrate_fn, options,
                            workers=1 if executor == "serial" else workers,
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
    if profiles_path.exists():
        prof = sorted(read_csv_rows(profiles_path, tables.PROFILE_COLUMNS), key=key)
        write_csv_atomic(profiles_path, tables.PROFILE_COLUMNS, prof)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r[3]] = counts.get(r[3], 0) + 1

    wall = time.perf_counter() - t_start
    n = stats["processed"]
    run_info = {
        "pilevision_version": __version__,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "inputs": [str(p) for p in ([inputs] if isinstance(inputs, (str, os.PathLike))
                                    else inputs)],
        "sources": [{"name": s.name, "kind": s.kind, "n_files": len(s.paths)}
                    for s in sources],
        "options": options,
        "selection": {"start": start, "stop": stop, "step": step, "fps": fps},
        "frame_fn": f"{getattr(frame_fn, '__module__', '?')}."
                    f"{getattr(frame_fn, '__qualname__', repr(frame_fn))}",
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
        try:
            from . import report as _report
        except ModuleNotFoundError as exc:
            if exc.name != "pilevision.report":
                raise
            log.info("pilevision.report is not available: no report built")
        else:
            t0 = time.perf_counter()
            _report.build_report(out)
            built = True
            log.info("report built in %.1f s", time.perf_counter() - t0)
    return BatchSummary(out_dir=out, counts=counts, n_processed=n, n_skipped=stats["skipped"],
                        wall_s=wall, frames_per_s=n / wall if wall > 0 else math.nan,
                        executor=executor, workers=n_workers, report_built=built,
                        cell_moved=tuple(moved))
