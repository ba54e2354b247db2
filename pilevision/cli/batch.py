"""``pilevision batch``: whole experiments, frames in, frames.csv and the report out."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from .app import add_common
from .common import (
    _nonneg_int,
    _pos_int,
    _positive,
    add_frame_options,
    calibration_file_from_args,
    check_exclusions_fit,
    frame_options_from_args,
)

__all__ = ["add_parser", "run"]

log = logging.getLogger(__name__)

_EPILOG = """\
examples:
  pilevision batch growing.mp4 --out run1 --material sand --funnel-outlet-cm 20
  pilevision batch frames/ --fps 25 --out run2 --workers 4
  pilevision batch 'day*/cam.mkv' --out run3 --scheduler tcp://10.0.0.5:8786
  pilevision batch growing.mp4 --out run1 --material sand --funnel-outlet-cm 20 --resume
                                        # after a kill: the same options, then --resume

exit status: 0 all frames ok, 1 some frames failed (see the error column) or an error,
2 usage, 130 interrupted (Ctrl-C), 143 stopped by SIGTERM; either way --resume continues.
"""


def _function(text: str):
    mod, sep, name = str(text).partition(":")
    if not sep or not mod or not name:
        raise argparse.ArgumentTypeError(f"expected MODULE:FUNCTION, got {text!r}")
    try:
        return getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as exc:
        raise argparse.ArgumentTypeError(f"cannot import {text}: {exc}") from None


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``batch`` on the dispatcher's subparsers."""
    p = subparsers.add_parser(
        "batch", help="process every frame of videos / image folders into frames.csv",
        description="Fit every frame of one or more videos (mp4, avi, mov, mkv ...), image "
                    "folders or globs, in parallel; write frames.csv, the profiles, run.json "
                    "and the report into --out. Resumable.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="video file, folder of images, image files or a quoted glob")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder")
    r = p.add_argument_group("execution")
    r.add_argument("--workers", type=_pos_int, metavar="N",
                   help="worker processes (default: all cores)")
    # (checked by run_batch against its executors: the batch layer is imported only when
    # a batch runs)
    r.add_argument("--executor", default="processes", metavar="{serial,processes,dask}",
                   help="where frames run (default: processes)")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask.distributed scheduler address (implies --executor dask)")
    r.add_argument("--resume", action="store_true",
                   help="keep the frames already in DIR/frames.csv and do the rest")
    r.add_argument("--no-report", dest="report", action="store_false",
                   help="only frames.csv, profiles.csv and run.json: no v_vs_H.csv, "
                        "summary.json, figures or report.html ('pilevision report DIR' "
                        "makes them later)")
    r.add_argument("--profiles-format", choices=("parquet", "csv"), default="parquet",
                   dest="profiles_format",
                   help="how the surface profiles are stored: parquet (profiles.parquet/, "
                        "the default) or csv (profiles.csv)")
    r.add_argument("--frame-fn", type=_function, metavar="MODULE:FUNCTION",
                   help="per-frame function (default pilevision.pipeline.analyze_frame_row)")
    r.add_argument("--gap-cm", type=_positive, default=None, metavar="CM",
                   help="the cell's gap (cm): with --bulk-density-g-cm3, the report's mass "
                        "flow Q x gap x density")
    r.add_argument("--bulk-density-g-cm3", type=_positive, default=None, metavar="RHO",
                   help="bulk density of the pile (g/cm^3), see --gap-cm")
    s = p.add_argument_group("frames")
    s.add_argument("--fps", type=_positive, metavar="F",
                   help="frames per second: time_s = frame / F (overrides the container's "
                        "timestamps; image folders without it: time_s = frame)")
    s.add_argument("--start", type=_nonneg_int, metavar="I", help="first frame index")
    s.add_argument("--stop", type=_nonneg_int, metavar="I", help="stop before this frame")
    s.add_argument("--step", type=_pos_int, default=1, metavar="K", help="every K-th frame")
    s.add_argument("--recheck-every", type=_nonneg_int, default=50, metavar="K",
                   help="look for the cell again every K frames and warn if it moved "
                        "(0: never)")
    add_frame_options(p)
    add_common(p)
    p.set_defaults(func=run)
    return p


#: more worker processes than this many per core are refused unless --force (a typo such
#: as --workers 10000 would start thousands of processes)
MAX_WORKERS_PER_CORE = 4


def _check_workers(workers, force: bool) -> None:
    cores = os.cpu_count() or 1
    if workers is not None and workers > MAX_WORKERS_PER_CORE * cores and not force:
        raise ValueError(f"--workers {workers}: more than {MAX_WORKERS_PER_CORE} per core "
                         f"({cores} cores here); give --force to start that many")


def run(args: argparse.Namespace) -> int:
    """Run the batch; 0 all ok, 1 some frames failed, 2 bad arguments."""
    try:
        options = frame_options_from_args(args)
        check_exclusions_fit(options, args.inputs)
        _check_workers(args.workers, args.force)
        if args.executor == "processes" and not args.scheduler:
            from ..batch import _server
            _server.start()      # (its workers' stages load while this imports the rest)
        from ..batch.run import run_batch

        summary = run_batch(
            args.inputs, args.out, options=options,
            calibration=calibration_file_from_args(args), workers=args.workers,
            executor=args.executor, scheduler=args.scheduler, resume=args.resume,
            force=args.force, progress=not args.quiet, start=args.start, stop=args.stop,
            step=args.step, fps=args.fps, frame_fn=args.frame_fn,
            recheck_every=args.recheck_every,
            report=args.report, profiles_format=args.profiles_format,
            report_kw={"gap_cm": args.gap_cm, "bulk_density_g_cm3": args.bulk_density_g_cm3})
    except ValueError as exc:
        print(f"pilevision batch: error: {exc}", file=sys.stderr)
        return 2
    if not args.quiet:
        skipped = f", {summary.n_skipped} kept from before" if summary.n_skipped else ""
        print(f"{summary.out_dir}: {summary.n_frames} frames ({summary.n_ok} ok, "
              f"{summary.n_failed} failed{skipped}); {summary.n_processed} done in "
              f"{summary.wall_s:.1f} s ({summary.frames_per_s:.1f} frames/s, "
              f"{summary.executor} x{summary.workers})", file=sys.stderr)
    return 0 if summary.n_failed == 0 else 1
