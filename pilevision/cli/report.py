"""``pilevision report DIR``: rebuild the figures, v_vs_H.csv, summary.json and report.html
of a batch run from its frames.csv (+ profiles.csv, run.json), without the video.

Exit codes: 0 done, 1 user error (DIR or frames.csv missing or malformed, or a batch run
writing DIR now), 2 bad usage.
The report's files are derived from frames.csv and always rebuilt (``--force`` is
accepted for uniformity with the other commands and changes nothing).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .app import add_common
from .common import _nonneg_int, _positive

log = logging.getLogger("pilevision")


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "report", help="rebuild figures, tables and report.html of a batch run",
        description=__doc__.split("\n\n")[0])
    p.add_argument("dir", metavar="DIR", type=Path, help="output folder of a batch run")
    p.add_argument("--stages", type=_nonneg_int, default=5,
                   help="growth stages in the profile figure (default 5)")
    p.add_argument("--overlay", type=_nonneg_int, default=10,
                   help="frames in the contour overlay (default 10)")
    p.add_argument("--u-window", type=_nonneg_int, default=5, dest="u_window",
                   help="frames in the local regression of the front velocity (default 5)")
    p.add_argument("--h-ref", type=float, default=None, dest="h_ref_cm", metavar="CM",
                   help="fixed reference height (cm) for the front position "
                        "(default: half the lowest peak height in each window)")
    p.add_argument("--gap-cm", type=_positive, default=None, metavar="CM",
                   help="the cell's gap (cm): with --bulk-density-g-cm3, the mass flow "
                        "Q x gap x density (default: the folder's last report's)")
    p.add_argument("--bulk-density-g-cm3", type=_positive, default=None, metavar="RHO",
                   help="bulk density of the pile (g/cm^3), see --gap-cm")
    add_common(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..batch.lock import OutputLock
    from ..errors import PilevisionError

    if args.u_window < 2:
        print("pilevision report: error: --u-window must be >= 2", file=sys.stderr)
        return 2
    if args.h_ref_cm is not None and not args.h_ref_cm > 0:
        print("pilevision report: error: --h-ref must be > 0", file=sys.stderr)
        return 2
    if args.dir.is_file():
        raise PilevisionError(f"{args.dir}: a file; give the run's folder (the one holding "
                              "frames.csv)")
    if not args.dir.is_dir():
        raise PilevisionError(f"{args.dir}: no such folder")
    with OutputLock(args.dir, command="pilevision report"):   # not while a batch writes
        from ..report.build import REQUIRED_FRAME_COLUMNS, build_report, read_frames
        if read_frames(args.dir / "frames.csv",             # (the check reads few columns)
                       (*REQUIRED_FRAME_COLUMNS, "source", "error", "flags")).empty:
            raise PilevisionError(f"{args.dir / 'frames.csv'}: no rows: nothing to report")
        summary = build_report(args.dir, stages=args.stages, overlay=args.overlay,
                               window=args.u_window, min_frames=min(3, args.u_window),
                               h_ref_cm=args.h_ref_cm, gap_cm=args.gap_cm,
                               bulk_density_g_cm3=args.bulk_density_g_cm3)
    ef = summary["energy_fit"]
    if not args.quiet:
        if ef["success"]:
            print(f"{args.dir}: {ef['message']}; slope {ef['slope_cm_s2']:.4g} ± "
                  f"{ef['slope_err_cm_s2'] or float('nan'):.2g} cm/s^2 "
                  f"({ef['n_points']} frames) -> {args.dir / 'report.html'}")
        else:
            print(f"{args.dir}: v^2/2 against H not fitted ({ef['message']}) -> "
                  f"{args.dir / 'report.html'}")
    return 0
