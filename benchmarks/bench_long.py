"""Long experiments: the batch writer and ``pilevision report`` at 1k, 10k and 100k frames.

A long synthetic output folder is written as ``run_batch`` writes one, through its own
writers (:class:`pilevision.batch.feed.RowWriter` appending ``frames.csv`` and filling the
profile store, then the run's final sort of the tables), with rows of a growing pile
(v^2/2 = c0 + g max(H - H*, 0) with noise, a failed frame in 50) and 200-point BCRE
profiles on the 1e-6 cm grid as the pipeline makes them. Printed, for each size:

1. the writer: wall time, and the RSS of the writing process after the first 1000 frames,
   at the end and at its peak (``ru_maxrss``, which includes the final sort), so that its
   growth with the frame count shows;
2. ``pilevision report DIR`` in a fresh process: wall time and peak RSS (``/usr/bin/time
   -v``'s maximum resident set size), and the time per 1000 frames;
3. disk: the store (``profiles.parquet/``) and ``frames.csv`` per 1000 frames, against
   ``profiles.csv`` as ``--profiles-format csv`` writes it (measured on 1000 frames).

Run: ``python benchmarks/bench_long.py`` (``--sizes 1000 10000 100000``); ``--quick`` for
1000 and 5000 frames. On a shared 2-core host times are noisy (say so with the figures);
memory is not.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _profile(rng, i: int, n: int, source: str):
    """One frame's row and 200-point profile (x_cm, h_cm, h_fit_cm), on the 1e-6 grid."""
    from pilevision.fit.models import h_of_s

    t = 0.04 * i
    h_m = 1.0 + 14.0 * i / max(n - 1, 1)
    H = 21.0 - h_m
    v = np.sqrt(2 * (30.0 + 4.0 * max(H - 8.0, 0))) + rng.normal(0, 0.15)
    x = np.linspace(0.0, 45.0, 200)
    s = x - 3.0
    h_fit = np.where(s >= 0, h_of_s(np.clip(s, 0, None), h_m=h_m,
                                    t_r=np.tan(np.radians(39.0)), a=v / 20.0), h_m)
    h = h_fit + rng.normal(0, 0.03, x.size)
    h[h_fit < 0.05] = np.nan
    prof = np.round(np.column_stack([x, h, h_fit]), 6)
    row = {"h_m_cm": h_m, "x_peak_cm": 3.0, "x_p_fit_cm": 3.0, "direction": 1,
           "angle_deg": 39.0 + rng.normal(0, 0.2), "angle_err_deg": 0.2,
           "tail_length_cm": 1.0, "tail_length_err_cm": 0.1, "a_cm": v / 20.0,
           "v_cm_s": v, "v_err_cm_s": 0.15, "gamma_per_s": 20.0, "H_cm": H,
           "rms_residual_cm": 0.03, "n_points": 1200, "has_tail": True,
           "px_per_cm": 40.0, "flags": "", "flag_codes": ""}
    return t, row, prof


def write_run(out: Path, n: int, fmt: str = "parquet", seed: int = 0) -> dict:
    """Write an ``n``-frame run folder through the batch writers; the writer's figures."""
    from pilevision.batch import profile_store
    from pilevision.batch.feed import RowWriter, RunStats
    from pilevision.batch.run import _final_tables
    from pilevision.batch.sinks import profile_csv_text, write_json_atomic
    from pilevision.batch.tasks import complete_row

    class _Bar:
        def update(self, k):
            pass

    class _Src:
        name = "growth.mp4"

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    store, _ = profile_store.open_for_run(out, fmt, False, set())
    writer = RowWriter(out / "frames.csv", out / "profiles.csv", RunStats(), _Bar(), 2.0,
                       {}, store)
    t0 = time.perf_counter()
    rss_1k = None
    for i in range(n):
        t, row, prof = _profile(rng, i, n, _Src.name)
        if i % 50 == 17:
            res = {"row": complete_row(_Src.name, i, 0.04 * i,
                                       error="SegmentationError: no pile found")}
        else:
            res = {"row": complete_row(_Src.name, i, 0.04 * i, row),
                   "profile": prof.astype(np.float32)}
            if fmt == "csv":
                res["profile_csv"] = profile_csv_text(_Src.name, i, prof)
        writer(res)
        if i == 999:
            rss_1k = _rss_mb()
    writer.close()
    _final_tables(out, [_Src()], writer.profile_blocks)
    write_json_atomic(out / "run.json", {"status": "done", "profiles_format": fmt,
                                         "options": {"model": "bcre", "gamma_per_s": 20.0,
                                                     "funnel_outlet_cm": 22.0}})
    # (write_s includes making the rows and profiles, about 0.1 ms a frame)
    return {"write_s": time.perf_counter() - t0, "rss_1k_mb": rss_1k or _rss_mb(),
            "rss_end_mb": _rss_mb(),
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _child_write(out: str, n: int, fmt: str) -> None:
    import json
    print(json.dumps(write_run(Path(out), n, fmt)))


def _du(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def report(out: Path) -> tuple[float, float]:
    """``pilevision report DIR`` in a fresh process: (wall s, peak RSS MB)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-m", "pilevision", "report",
                        str(out), "--quiet"], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"report failed: {r.stderr[-2000:]}")
    peak = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", r.stderr).group(1))
    return wall, peak / 1024


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--quick", action="store_true", help="1000 and 5000 frames")
    ap.add_argument("--keep", type=Path, help="write the folders here (kept)")
    args = ap.parse_args(argv)
    sizes = [1000, 5000] if args.quick else args.sizes
    tmp = Path(tempfile.mkdtemp(prefix="pv_long_")) if args.keep is None else args.keep
    import json
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    try:
        print(f"{'frames':>8} {'write s':>8} {'w RSS@1k':>9} {'w RSS end':>9} "
              f"{'w peak':>7} {'report s':>9} {'s/1k fr':>8} {'rep peak':>9} "
              f"{'store/1k':>9} {'frames/1k':>9}")
        for n in sizes:
            out = tmp / f"run_{n}"
            shutil.rmtree(out, ignore_errors=True)
            code = (f"import sys; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); "
                    f"import bench_long; bench_long._child_write({str(out)!r}, {n}, "
                    "'parquet')")
            r = subprocess.run([sys.executable, "-c", code], capture_output=True,
                               text=True, env=env)
            if r.returncode != 0:
                raise SystemExit(r.stderr[-2000:])
            w = json.loads(r.stdout.strip().splitlines()[-1])
            wall, peak = report(out)
            store = _du(out / "profiles.parquet") / n * 1000 / 2**20
            frames = _du(out / "frames.csv") / n * 1000 / 2**20
            print(f"{n:>8} {w['write_s']:>8.1f} {w['rss_1k_mb']:>8.0f}M "
                  f"{w['rss_end_mb']:>8.0f}M {w['peak_mb']:>6.0f}M {wall:>9.2f} "
                  f"{wall / n * 1000:>8.3f} {peak:>8.0f}M {store:>8.2f}M {frames:>8.2f}M",
                  flush=True)
        out = tmp / "csv_1000"
        shutil.rmtree(out, ignore_errors=True)
        code = (f"import sys; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); "
                f"import bench_long; bench_long._child_write({str(out)!r}, 1000, 'csv')")
        subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                       env=env)
        csv_mb = _du(out / "profiles.csv") / 2**20
        pq_out = tmp / f"run_{sizes[0]}"
        pq_mb = _du(pq_out / "profiles.parquet") / sizes[0] * 1000 / 2**20
        print(f"disk per 1000 frames: profiles.csv {csv_mb:.2f} MB, profiles.parquet "
              f"{pq_mb:.2f} MB (ratio {csv_mb / pq_mb:.1f}x)")
        wall, peak = report(out)
        print(f"report on the 1000-frame CSV run: {wall:.2f} s, peak {peak:.0f} MB")
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
