"""Per-frame batch throughput with the across-frames columns of issue 23, and their cost.

The area, Q, R_m and the avalanches are computed across frames by the report; the
per-frame path only writes ten more (empty) cells per row of ``frames.csv``. Measured in
one run, all printed:

1. ``run_batch`` (serial executor, no report) over an intermittent render, with
   ``tables.FRAME_COLUMNS`` as it is and with the ten ``RATE_COLUMNS`` taken out, in
   alternating rounds; frames/s of each and their ratio (medians over the rounds);
2. the time to format one row's cells with and without them (20000 rows), against a
   frame's time from 1.;
3. the across-frames work on that run (``report.avalanches.analyse``: areas from
   profiles.csv, Q, u's error, R_m, the avalanches) in ms per frame.

Run: ``python benchmarks/bench_avalanches.py`` (``--frames 300 --rounds 6``). On a shared
2-core host the rounds scatter by several per cent: read the ratio against that scatter.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--size", default="640x360")
    args = ap.parse_args()

    from pilevision import tables
    from pilevision.batch.run import run_batch
    from pilevision.report import avalanches as aval
    from pilevision.report.build import read_frames
    from pilevision.synth import Camera, Scene
    from pilevision.synth.intermittent import StickSlip, render_intermittent

    w, h = (int(v) for v in args.size.split("x"))
    tmp = Path(tempfile.mkdtemp(prefix="bench_aval_"))
    video = tmp / "ss.mp4"
    render_intermittent(video, Scene(material="sand", angle_deg=33.0, gamma_per_s=20.0,
                                     v_cm_s=10.0), Camera(width=w, height=h),
                        StickSlip(flux_cm2_s=3.0), n_frames=args.frames, fps=12.0, seed=3)
    full = tables.FRAME_COLUMNS
    old = tuple(c for c in full if c not in tables.RATE_COLUMNS)
    rates = {"with": [], "without": []}
    run_batch(video, tmp / "warm", executor="serial", progress=False, report=False,
              options={"material": "sand"}, stop=5)
    for r in range(args.rounds):
        for name, cols in (("with", full), ("without", old))[::1 if r % 2 == 0 else -1]:
            tables.FRAME_COLUMNS = cols
            out = tmp / f"{name}{r}"
            t0 = time.perf_counter()
            s = run_batch(video, out, executor="serial", progress=False, report=False,
                          options={"material": "sand"})
            rates[name].append(s.n_frames / (time.perf_counter() - t0))
            print(f"round {r}: {name:7s} rate columns: {rates[name][-1]:.2f} frames/s")
    tables.FRAME_COLUMNS = full
    a, b = statistics.median(rates["with"]), statistics.median(rates["without"])
    paired = [x / y for x, y in zip(rates["with"], rates["without"])]
    print(f"median: with {a:.2f}, without {b:.2f} frames/s; ratio of medians {a / b:.3f}; "
          f"per-round ratios {', '.join(f'{p:.3f}' for p in paired)}, median "
          f"{statistics.median(paired):.3f} (load average {os.getloadavg()[0]:.2f})")
    # the per-row cost itself, without the scatter of whole runs: formatting a row's cells
    from pilevision.batch.sinks import fmt_cell
    from pilevision.pipeline import ROW_COLUMNS
    row = {c: float("nan") for c in full}
    row.update(source="x", frame=1, time_s=0.5, status="ok")
    cost = {}
    for name, cols in (("with", full), ("without", old)):
        t0 = time.perf_counter()
        for _ in range(20000):
            [fmt_cell(row[c]) for c in cols]
        cost[name] = (time.perf_counter() - t0) / 20000
    per_frame = 1.0 / statistics.median(rates["without"])
    extra = cost["with"] - cost["without"]
    print(f"formatting a frames.csv row: {1e6 * cost['with']:.1f} us with, "
          f"{1e6 * cost['without']:.1f} us without the rate columns: +{1e6 * extra:.1f} us, "
          f"{100 * extra / per_frame:.3f} % of a frame's {1e3 * per_frame:.1f} ms "
          f"({len(ROW_COLUMNS)} columns in a pipeline row)")
    out = tmp / "with0"
    frames = read_frames(out / "frames.csv")
    t0 = time.perf_counter()
    rep = aval.analyse(out, frames, {"options": {"cell_size_cm": [45.0, 22.0]}})
    dt = time.perf_counter() - t0
    print(f"across frames (areas, Q, R_m, {len(rep.events)} avalanches): "
          f"{1e3 * dt / len(frames):.2f} ms/frame over {len(frames)} frames")


if __name__ == "__main__":
    main()
