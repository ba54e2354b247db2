"""Fault campaign against ``pilevision batch`` as real processes (issue 20's figures).

Kinds: ``force`` (a second run with --force while one writes the folder), ``resume``
(two --resume runs started together after a kill -9), and ``SIGKILL`` / ``SIGTERM`` /
``SIGINT`` at a random moment of a run, then ``--resume``. Each try's tables are compared
with an uninterrupted run's, byte for byte; see ``tests/batch/faults.py`` for what each
try checks. Prints one line a try and a summary per kind.

    PYTHONPATH=$PWD python benchmarks/bench_faults.py --tries 20 [--kinds force,SIGINT]
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "batch"))
import faults  # noqa: E402

KINDS = ("force", "resume", "SIGKILL", "SIGTERM", "SIGINT")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tries", type=int, default=20)
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--seed", type=int, default=20)
    ap.add_argument("--max-delay", type=float, default=None,
                    help="latest moment of a signal, s (default: the reference run's time)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="pv-faults-") as tmp:
        tmp = Path(tmp)
        media = faults.make_media(tmp / "media")
        t0 = time.perf_counter()
        faults.reference(media, tmp / "ref")
        t_ref = time.perf_counter() - t0
        slow = faults.start(faults.batch_argv([media["imgs"], media["video"]], tmp / "t",
                                              "--force"))
        t0 = time.perf_counter()
        faults.finish(slow)
        t_run = time.perf_counter() - t0
        max_delay = args.max_delay or t_run
        print(f"reference run {t_ref:.1f} s; a run at {faults.N_FRAMES * 2} frames "
              f"takes {t_run:.1f} s: signals at 0-{max_delay:.1f} s", flush=True)
        results: dict = {}
        for kind in args.kinds.split(","):
            for i in range(args.tries):
                out = tmp / f"{kind}-{i}"
                t0 = time.perf_counter()
                if kind == "force":
                    o = faults.try_concurrent_force(media, out, tmp / "ref")
                elif kind == "resume":
                    o = faults.try_concurrent_resume(media, out, tmp / "ref", rng)
                else:
                    o = faults.try_kill_then_resume(
                        media, out, tmp / "ref", kind, rng.uniform(0, max_delay),
                        rng.choice(("processes", "processes", "serial")))
                results.setdefault(kind, []).append(o)
                print(f"{kind:8s} {i:2d} {'ok ' if o.ok else 'BAD'} "
                      f"{time.perf_counter() - t0:5.1f} s  {o.detail}", flush=True)
        print("\nsummary (tries with identical tables, second run refused / one line / "
              "documented exit / no process left):")
        bad = 0
        for kind, outs in results.items():
            c = Counter(o.ok for o in outs)
            bad += c[False]
            print(f"  {kind:8s} {c[True]:2d} of {len(outs)} ok")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
