"""The first result after a fresh install: ``pilevision fit`` on a sample photograph and
the README's quick-start batch, each in a new, empty numba cache (``NUMBA_CACHE_DIR``
pointing to a fresh temporary folder), so that every kernel they need is compiled; then
the same commands again with that cache filled (the second run).

Runs a copy of the package (so that an edit to the checkout during the run changes
nothing). Printed per command: wall time, the CPU time of the command and its children
(the compiling processes; compiling is CPU bound: on a machine shared with other jobs the
CPU time is the steadier figure, and CPU / wall says how much of the two cores the run
had), the notice line the command wrote, and the load average before and after.

    python benchmarks/bench_first_run.py [--skip-batch | --skip-fit]

Targets (2-core machine): fit <= 15 s, quick-start batch <= 20 s, both cold.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data" / "samples"


def run(cmd: list[str], cache: Path, src: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache))
    env.pop("PILEVISION_ENGINE", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "pilevision", *cmd], env=env, cwd=src,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr[-500:]}")
    notice = [ln for ln in r.stderr.replace("\r", "\n").splitlines() if "compiling" in ln]
    return {"wall": wall, "cpu": cpu, "notice": notice[0].strip() if notice else "",
            "load": load, "load_after": os.getloadavg()[0]}


def show(name: str, cold: dict, warm: dict, target: float) -> None:
    ok = "ok" if cold["wall"] <= target else "over"
    print(f"{name}: cold {cold['wall']:.1f} s wall ({cold['cpu']:.1f} s CPU, CPU/wall "
          f"{cold['cpu'] / cold['wall']:.2f}, load {cold['load']:.1f} -> "
          f"{cold['load_after']:.1f}), target {target:.0f} s: {ok}; second run "
          f"{warm['wall']:.1f} s wall ({warm['cpu']:.1f} s CPU)")
    if cold["notice"]:
        print(f"  said: {cold['notice']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--skip-fit", action="store_true")
    args = ap.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "src"
        shutil.copytree(ROOT / "pilevision", src / "pilevision",
                        ignore=shutil.ignore_patterns("__pycache__"))
        fit = ["fit", str(SAMPLES / "sugar.jpg"), "--material", "sugar", "--response",
               "srgb", "--json"]
        if not args.skip_fit:
            cold = run(fit, tmp / "cache_fit", src)
            show("pilevision fit sugar.jpg", cold, run(fit, tmp / "cache_fit", src), 15.0)
        if not args.skip_batch:
            def batch(out):
                return ["batch", str(SAMPLES / "growing_sand.mp4"), "--out", str(out),
                        "--material", "sand", "--response", "srgb",
                        "--funnel-outlet-cm", "22"]
            cold = run(batch(tmp / "out1"), tmp / "cache_batch", src)
            warm = run(batch(tmp / "out2"), tmp / "cache_batch", src)
            show("quick-start batch", cold, warm, 20.0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
