"""Task functions and executors of the batch layer (private; see :mod:`pilevision.batch.run`).

Every executor calls the same task functions (:func:`process_frame`, and
:func:`process_video_chunk` for a run of video frames decoded by the worker itself), so the rows
are the same whichever ran them.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import time
from collections.abc import Callable

import numpy as np

from .. import tables
from ..errors import PilevisionError
from ..io.video import FrameItem, iter_chunk
from ._server import quiet_child
from .sinks import profile_csv_text

__all__ = ["PROFILE_POINTS", "EXECUTORS", "decimate_profile", "complete_row", "one_line",
           "process_frame", "process_video_chunk", "run_executor"]

log = logging.getLogger("pilevision.batch.run")

#: profiles are decimated to about this many points per frame before they are written
PROFILE_POINTS = 200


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
        # (more points than n: the rounded positions are at least 1 apart, so distinct)
        arr = arr[np.linspace(0, len(arr) - 1, n).round().astype(np.intp)]
    return arr


def one_line(exc: BaseException) -> str:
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


def complete_row(source: str, frame: int, time_s: float, row: dict | None = None, *,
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
    corners = getattr(cal, "corners_image_px", None)      # where the image shows them
    if corners is None:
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
        ``row`` (full FRAME_COLUMNS dict), ``profile_csv`` (the frame's profiles.csv lines,
        "" if none), ``profile`` (its decimated points as float32, when it has some),
        ``shift_px`` (cell movement found by the recheck, NaN if none was made) and
        ``elapsed_s`` (time in this function).
    """
    t0 = time.perf_counter()
    src, idx, t = task["source"], task["frame"], task["time_s"]
    out = {"row": None, "profile_csv": "", "shift_px": math.nan, "elapsed_s": 0.0}
    image = task.get("image")
    try:
        if image is None:
            image = FrameItem(src, idx, t, path=task["path"]).load()
    except Exception as exc:
        out["row"] = complete_row(src, idx, t, error=f"decode: {one_line(exc)}")
    else:
        cal = task.get("calibration")
        if task.get("recheck") and calibrate_fn is not None and cal is not None:
            try:
                out["shift_px"] = _cell_shift_px(calibrate_fn(image), cal)
            except Exception as exc:  # a failed recheck is no evidence either way
                log.debug("%s frame %d: cell recheck failed: %s", src, idx, exc)
        try:
            row, profile = _split_result(frame_fn(image, cal, **options))
            prof = decimate_profile(profile)
            out["row"] = complete_row(src, idx, t, row)
            if prof is not None and len(prof):   # formatted here, where frames run
                out["profile_csv"] = profile_csv_text(src, idx, prof)
                out["profile"] = prof.astype(np.float32)   # (for the Parquet store)
        except Exception as exc:
            out["row"] = complete_row(src, idx, t, error=one_line(exc))
            out["profile_csv"] = ""
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def process_video_chunk(task: dict, frame_fn: Callable, calibrate_fn: Callable | None,
                    options: dict) -> dict:
    """Decode a :class:`~pilevision.io.video.VideoChunk` here and run each of its frames.

    ``task`` holds ``video_chunk``, ``source``, ``start``, ``stop``, ``step``, ``fps``,
    ``skip`` (frame indices already done), ``calibration`` and ``recheck`` (recheck the
    cell on the chunk's first frame). A decoder failure part-way makes failed rows for
    the frames of the chunk that did not come out.

    Returns
    -------
    dict
        ``results`` (a :func:`process_frame` result per frame, in frame order) and
        ``skipped`` (frames of ``skip`` met).
    """
    seg, src = task["video_chunk"], task["source"]
    start, stop, step = task["start"], task["stop"], task["step"]
    skip, results, skipped, recheck = task["skip"], [], 0, task["recheck"]
    seen = set()
    try:
        for item in iter_chunk(seg, start=start, stop=stop, step=step, fps=task["fps"]):
            seen.add(item.frame)
            if item.frame in skip:
                skipped += 1
            elif item.error is not None:
                results.append({"row": complete_row(src, item.frame, item.time_s,
                                                    error=f"decode: {item.error}")})
            else:
                results.append(process_frame(
                    {"source": src, "frame": item.frame, "time_s": item.time_s,
                     "image": item.image, "calibration": task["calibration"],
                     "recheck": recheck}, frame_fn, calibrate_fn, options))
                recheck = False
    except Exception as exc:
        lo = max(seg.begin, start or 0)
        ends = [e for e in (seg.end, stop) if e is not None]
        if not ends:                     # open-ended: the frames that were lost are unknown
            log.warning("%s: decoding stopped after frame %s: %s", src,
                        max(seen, default=None), one_line(exc))
        for f in range(lo, min(ends) if ends else lo):
            if f not in seen and f not in skip and (f - (start or 0)) % step == 0:
                results.append({"row": complete_row(
                    src, f, math.nan, error=f"decode: {src}: frame {f}: {one_line(exc)}")})
    return {"results": results, "skipped": skipped}


# --------------------------------------------------------------------------- workers
_WORKER: dict = {}
#: image-file frames sent to a process worker together, at most (see :func:`_chunked`)
CHUNK_FRAMES = 16


def _single_thread_opencv() -> None:
    if not _WORKER.get("cv2_single"):
        try:
            import cv2
            cv2.setNumThreads(1)
        except ImportError:  # pragma: no cover
            pass
        _WORKER["cv2_single"] = True


#: glibc's mallopt parameters (malloc.h) and the values a worker sets
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
WORKER_MMAP_THRESHOLD = 32 << 20
WORKER_TRIM_THRESHOLD = 32 << 20


def _keep_freed_memory() -> bool:
    """In a worker process (glibc only): serve allocations up to 32 MiB from the heap and
    keep up to 32 MiB of freed memory at its top instead of returning it to the system
    (a worker's memory grows by up to that much). A frame's arrays (the 2 MB 1080p image
    first) are then reused from frame to frame; a fresh worker had them mapped anew and
    faulted in on every frame, 0.7 ms of 9.9 a 1080p JPEG frame (measured with one
    worker; 9.2 ms with this, the serial executor's 8.9). Returns whether it was set."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt   # the process's own C library
    except (OSError, AttributeError):        # not glibc (macOS, musl): left as it is
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, WORKER_MMAP_THRESHOLD)
                and mallopt(_M_TRIM_THRESHOLD, WORKER_TRIM_THRESHOLD))


def _pool_init(frame_fn, calibrate_fn, options, main_pid=None) -> None:
    quiet_child()
    _single_thread_opencv()
    _keep_freed_memory()
    _WORKER.update(frame_fn=frame_fn, calibrate_fn=calibrate_fn, options=options)
    if main_pid is not None:
        _watch_main(main_pid)


def _watch_main(pid: int, every_s: float = 1.0) -> None:
    """End this worker soon after the batch's main process is gone (killed with SIGKILL,
    it cannot tell its workers), instead of fitting the frames still queued for nobody."""
    import threading

    def gone() -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:         # alive, another user's (cannot happen here)
            return False
        try:                            # Linux: a killed process not yet reaped (zombie)
            with open(f"/proc/{pid}/stat", "rb") as fh:
                return fh.read().rsplit(b")", 1)[-1].split()[0] in (b"Z", b"X")
        except OSError:
            return False

    def watch():
        while True:
            time.sleep(every_s)
            if gone():
                os._exit(1)

    threading.Thread(target=watch, name="pilevision-watch-main", daemon=True).start()


def _run_task(task: dict, frame_fn, calibrate_fn, options) -> dict:
    if "video_chunk" in task:
        return process_video_chunk(task, frame_fn, calibrate_fn, options)
    if "chunk" in task:
        return {"results": [process_frame(t, frame_fn, calibrate_fn, options)
                            for t in task["chunk"]], "skipped": 0}
    return process_frame(task, frame_fn, calibrate_fn, options)


def _chunked(tasks, size: int, workers: int = 1):
    """Consecutive image-file tasks grouped for a process pool, whose per-task cost falls
    on the main process (about 1 ms of its time a task, against 0.1-0.2 ms a frame:
    measured with 2 workers on 1080p JPEG, where it was 7 % of a core with 4 frames a task,
    the cores the workers need). ``size`` frames a task while more than ``4 * size *
    workers`` follow (read ahead), then fewer ("guided": about the remaining frames over
    ``2 * workers``, down to 1), so that the workers finish together rather than one
    finishing a whole last task alone. Video chunks and frames decoded here (arrays, whose
    shipping costs the same either way) pass one by one, in order."""
    ahead = 4 * size * workers
    buf: collections.deque = collections.deque()

    def take(n: int) -> dict:
        return {"chunk": [buf.popleft() for _ in range(n)]}

    def tail():                       # the remaining frames are all in buf
        while buf:
            yield take(max(1, min(size, -(-len(buf) // (2 * workers)))))

    for task in tasks:
        if "video_chunk" in task or task.get("image") is not None:
            yield from tail()
            yield task
            continue
        buf.append(task)
        if len(buf) > ahead:
            yield take(size)
    yield from tail()


def _pool_task(task: dict) -> dict:
    return _run_task(task, _WORKER["frame_fn"], _WORKER["calibrate_fn"], _WORKER["options"])


def _dask_task(task, frame_fn, calibrate_fn, options) -> dict:
    _single_thread_opencv()
    return _run_task(task, frame_fn, calibrate_fn, options)


def _run_serial(tasks, handle, frame_fn, calibrate_fn, options, **_) -> int:
    for task in tasks:
        handle(_run_task(task, frame_fn, calibrate_fn, options))
    return 1


def _run_processes(tasks, handle, frame_fn, calibrate_fn, options, *, workers,
                   max_in_flight, **_) -> int:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from . import _server

    pending: set = set()
    pool = None
    try:
        ctx = _server.start()       # (already running when the run started it early)
        with _server.signals_held():
            pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_init,
                                       initargs=(frame_fn, calibrate_fn, options,
                                                 os.getpid()))
        with pool:
            try:
                for task in _chunked(tasks, CHUNK_FRAMES, workers):
                    pending.add(pool.submit(_pool_task, task))
                    while len(pending) >= max_in_flight:
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for f in done:
                            handle(f.result())
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        handle(f.result())
            except BaseException as exc:
                for f in pending:
                    f.cancel()
                if not isinstance(exc, Exception):     # Ctrl-C, SIGTERM: stop at once
                    _end_workers(pool, ctx)
                raise
    except BrokenProcessPool as exc:
        raise PilevisionError(f"a worker process died ({exc}); the rows written so far are "
                              "kept: run again with --resume") from None
    return workers


def _end_workers(pool, ctx) -> None:
    """Kill the pool's workers (they ignore SIGINT and SIGTERM) and the fork server if it
    is still loading, so that nothing is left running when the run stops."""
    for p in list(getattr(pool, "_processes", {}).values()):
        try:
            p.kill()
        except (OSError, ValueError, AttributeError):
            pass
    pool.shutdown(wait=True, cancel_futures=True)
    if ctx.get_start_method() == "forkserver":
        from . import _server
        _server.stop()                          # restarted by the next run that needs it


def _run_dask(tasks, handle, frame_fn, calibrate_fn, options, *, workers, scheduler,
              max_in_flight, **_) -> int:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise PilevisionError("the dask executor needs dask[distributed]: "
                              "pip install 'pilevision[dask]'") from None
    cluster = client = None
    # dask's own INFO lines (nannies starting, the dashboard's address) would interleave
    # with the progress bar: only its warnings, unless pilevision logs at DEBUG (-vv)
    dlog = logging.getLogger("distributed")
    dlog_level = dlog.level
    if not logging.getLogger("pilevision").isEnabledFor(logging.DEBUG):
        dlog.setLevel(logging.WARNING)
    try:
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0")
            client = Client(cluster)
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
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        dlog.setLevel(dlog_level)
    return n_workers


EXECUTORS = {"serial": _run_serial, "processes": _run_processes, "dask": _run_dask}


def run_executor(name: str, tasks, handle, frame_fn, calibrate_fn, options, *, workers: int,
                 scheduler: str | None, max_in_flight: int) -> int:
    """Run ``tasks`` on executor ``name``, calling ``handle(result)`` in this process as
    results arrive; returns the number of workers used."""
    return EXECUTORS[name](tasks, handle, frame_fn, calibrate_fn, options, workers=workers,
                           scheduler=scheduler, max_in_flight=max_in_flight)
