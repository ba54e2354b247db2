"""``pilevision compile``: compile the kernels for this machine ahead of time.

numba compiles pilevision's kernels on their first use and caches the machine code (next
to the package, or under ``NUMBA_CACHE_DIR``); a command that finds them missing says so
and compiles them first. This command does it beforehand: after an install, in a container
image's build, or once on each node of a cluster whose workers share no cache.

Exit codes: 0 done, 1 a compiling process failed.
"""

from __future__ import annotations

import argparse
import sys
import time

from .app import add_common


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "compile", help="compile the kernels for this machine ahead of time",
        description="Compile pilevision's kernels for this machine ahead of time (numba "
                    "caches the machine code; commands that find it missing compile first).")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="processes compiling at once (default: the CPUs, at most 4)")
    add_common(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from .. import _compile, _numba

    if args.jobs is not None and args.jobs < 1:
        raise ValueError(f"--jobs: must be >= 1, got {args.jobs}")
    if _numba.engine() == "python":
        print("pilevision: the python engine (PILEVISION_ENGINE=python) compiles nothing",
              file=sys.stderr)
        return 0
    if args.force:
        _compile.clear_cache()
    todo = _compile.uncompiled()
    if not todo:
        if not args.quiet:
            print("pilevision: the kernels are compiled for this machine already "
                  "(--force compiles them again)", file=sys.stderr)
        return 0
    if not args.quiet:
        print("pilevision: " + _compile.NOTICE.format(
            s=_compile.compile_estimate_s(_compile.uncompiled_kernels(todo), args.jobs)),
            file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        _compile.compile_kernels(todo, jobs=args.jobs)
    except RuntimeError as exc:
        print(f"pilevision: error: {exc}", file=sys.stderr)
        return 1
    if not args.quiet:
        print(f"pilevision: {len(todo)} kernel modules compiled in "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0
