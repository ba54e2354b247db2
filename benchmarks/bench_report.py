"""What building the report costs (all figures, the tables and ``report.html``) against
the number of frames.

A finished run of the bundled sample video (made here with ``pilevision batch`` unless
``--run DIR`` names one) is tiled to N frames (rows repeated with fresh frame numbers and
times, profiles with them), then ``pilevision.report.build.build_report`` is timed on each,
in a fresh process per size (imports included and printed apart), wall and CPU time.

    python benchmarks/bench_report.py [--frames 100 1000 4000] [--run DIR]

Target: under 1 s for 1000 frames (figures + report.html), and time per frame not
growing with N.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
w0, c0 = time.perf_counter(), time.process_time()
from pilevision.report import build
import matplotlib.pyplot, pandas, scipy.optimize   # (the report's imports, timed apart)
w1, c1 = time.perf_counter(), time.process_time()
build.build_report(sys.argv[1])
w2, c2 = time.perf_counter(), time.process_time()
print(json.dumps({"import_s": w1 - w0, "import_cpu_s": c1 - c0,
                  "build_s": w2 - w1, "build_cpu_s": c2 - c1}))
"""


def tile_run(src: Path, dst: Path, n: int) -> None:
    """``src``'s frames.csv and profiles repeated to ``n`` frames in ``dst``."""
    from pilevision.batch.profile_store import ProfileStore, read_profiles

    frames = pd.read_csv(src / "frames.csv", keep_default_na=False, na_values=[""])
    prof = read_profiles(src)
    m = len(frames)
    dt = float(np.nanmedian(np.diff(frames["time_s"].to_numpy(float)))) or 0.04
    reps = -(-n // m)
    big = pd.concat([frames] * reps, ignore_index=True).iloc[:n].copy()
    old = big["frame"].to_numpy()
    big["frame"] = np.arange(n)
    big["time_s"] = np.arange(n) * dt
    dst.mkdir(parents=True, exist_ok=True)
    big.to_csv(dst / "frames.csv", index=False)
    by_frame = {f: g[["x_cm", "h_cm", "h_fit_cm"]].to_numpy()
                for f, g in prof.groupby("frame")}
    store = ProfileStore(dst)                 # (as the batch writes it: the Parquet store)
    src_name = str(big["source"].iloc[0])
    for new, f in zip(range(n), old):
        store.add(src_name, new, by_frame.get(f))
    store.close()
    run = json.loads((src / "run.json").read_text())
    run["n_frames"] = n
    (dst / "run.json").write_text(json.dumps(run))


def make_run(tmp: Path) -> Path:
    out = tmp / "sample_run"
    subprocess.run([sys.executable, "-m", "pilevision", "batch",
                    str(ROOT / "data/samples/growing_sand.mp4"), "--out", str(out),
                    "--material", "sand", "--response", "srgb", "--funnel-outlet-cm", "22",
                    "--quiet"], check=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 1000, 4000])
    ap.add_argument("--run", type=Path, help="a finished batch run to tile")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = args.run or make_run(tmp)
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        print(f"{'frames':>7s} {'build s':>8s} {'cpu s':>7s} {'ms/frame':>9s} "
              f"{'import s':>9s}")
        for n in args.frames:
            d = tmp / f"run_{n}"
            tile_run(src, d, n)
            r = subprocess.run([sys.executable, "-c", CHILD, str(d)], env=env,
                               capture_output=True, text=True, check=True)
            res = json.loads(r.stdout.strip().splitlines()[-1])
            print(f"{n:7d} {res['build_s']:8.2f} {res['build_cpu_s']:7.2f} "
                  f"{1e3 * res['build_s'] / n:9.3f} {res['import_s']:9.2f}", flush=True)
        print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
