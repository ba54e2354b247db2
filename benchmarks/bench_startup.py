"""Start-up to the first frame with warm caches (the kernels compiled, the files in the
page cache): what a command costs beyond its per-frame work.

Warm: ``pilevision compile`` has run and pilevision's bytecode is compiled (``compileall``,
as ``pip install`` does).

1. ``import pilevision`` and ``import pilevision.pipeline``: wall time (best of
   ``--rounds``) and which heavy libraries they load (none for ``import pilevision``;
   numpy, OpenCV and numba for the pipeline; matplotlib, dask, PyAV and pandas never
   before a figure, a cluster, a video or a table is needed);
2. ``pilevision fit IMAGE IMAGE`` (the same sample twice) in a fresh process: the
   process's wall (and CPU) time less twice the second frame's own time (read, profile,
   fit; on a shared machine the CPU time is the steadier figure),
   i.e. interpreter start, imports, loading the compiled kernels and whatever the first
   frame pays once;
3. ``pilevision batch IMAGE --no-report --workers 1`` the same way (the batch layer,
   its writer and the worker's start on top; one frame).

``python -X importtime -c "import pilevision.pipeline"`` shows the imports one by one.

    python benchmarks/bench_startup.py [--rounds 3]

Target: under 0.7 s to the first frame (2).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "samples" / "sugar.jpg"
HEAVY = ("numpy", "cv2", "numba", "scipy", "pandas", "matplotlib", "dask", "distributed",
         "av", "PIL", "pyarrow", "tqdm")

IMPORT = r"""
import sys, time, json
t = time.perf_counter()
import {mod}
dt = time.perf_counter() - t
print(json.dumps({{"s": dt, "heavy": sorted({{m.split(".")[0] for m in sys.modules}}
                                          & set({heavy!r}))}}))
"""

TIMED = r"""
import json, sys, time
import pilevision.pipeline as P
orig, spent = P.analyze_image, []
def timed(*a, **k):
    t, c = time.perf_counter(), time.process_time()
    r = orig(*a, **k)
    spent.append((time.perf_counter() - t, time.process_time() - c))
    return r
P.analyze_image = timed
from pilevision.cli.app import main
rc = main()       # (the command line's process: argv from sys.argv, as ``pilevision`` runs)
print(json.dumps({"rc": rc, "frames_s": spent}), file=sys.stderr)
"""


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def import_time(mod: str, rounds: int) -> dict:
    best = None
    for _ in range(rounds):
        r = subprocess.run([sys.executable, "-c", IMPORT.format(mod=mod, heavy=HEAVY)],
                           env=_env(), capture_output=True, text=True, check=True)
        res = json.loads(r.stdout)
        best = res if best is None or res["s"] < best["s"] else best
    return best


def _cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def fit_startup(rounds: int) -> dict:
    """The best round: start-up wall and CPU time, the process's, the second frame's."""
    best = None
    for _ in range(rounds):
        t0, c0 = time.perf_counter(), _cpu()
        r = subprocess.run([sys.executable, "-c", TIMED, "fit", str(SAMPLE), str(SAMPLE),
                            "--material", "sugar", "--response", "srgb", "--json"],
                           env=_env(), capture_output=True, text=True)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        res = json.loads(r.stderr.strip().splitlines()[-1])
        frame, frame_cpu = res["frames_s"][-1]
        cand = {"start": wall - 2 * frame, "start_cpu": cpu - 2 * frame_cpu, "wall": wall,
                "frame": frame, "frame_cpu": frame_cpu}
        best = cand if best is None or cand["start_cpu"] < best["start_cpu"] else best
    return best


def batch_startup(rounds: int, fit: dict) -> dict:
    best = None
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), _cpu()
            subprocess.run([sys.executable, "-m", "pilevision", "batch", str(SAMPLE),
                            "--out", str(Path(tmp) / "o"), "--material", "sugar",
                            "--response", "srgb", "--no-report", "--workers", "1", "-q"],
                           env=_env(), capture_output=True, text=True, check=True)
            wall, cpu = time.perf_counter() - t0, _cpu() - c0
        cand = {"start": wall - fit["frame"], "start_cpu": cpu - fit["frame_cpu"],
                "wall": wall}
        best = cand if best is None or cand["start_cpu"] < best["start_cpu"] else best
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    subprocess.run([sys.executable, "-m", "pilevision", "compile", "-q"], env=_env(),
                   check=True)
    # pilevision's bytecode, as ``pip install`` compiles it (a checkout run with
    # PYTHONDONTWRITEBYTECODE=1 would compile every module from source on every start)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "pilevision")],
                   env=_env(), check=True, stdout=subprocess.DEVNULL)
    for mod in ("pilevision", "pilevision.pipeline", "pilevision.cli.app"):
        res = import_time(mod, args.rounds)
        print(f"import {mod:22s} {res['s']:.3f} s  loads: {', '.join(res['heavy']) or '-'}")
    f = fit_startup(args.rounds)
    ok = "ok" if f["start"] <= 0.7 else "over"
    print(f"pilevision fit: start-up to the first frame {f['start']:.2f} s wall, "
          f"{f['start_cpu']:.2f} s CPU (target 0.7 s: {ok}); process {f['wall']:.2f} s, "
          f"one frame {f['frame']:.2f} s ({f['frame_cpu']:.2f} s CPU)")
    b = batch_startup(args.rounds, f)
    print(f"pilevision batch (1 image, --workers 1, no report): start-up {b['start']:.2f} s "
          f"wall, {b['start_cpu']:.2f} s CPU; process {b['wall']:.2f} s")
    print(f"(load average {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
