"""What each kernel costs to compile: every kernel's signatures compiled from nothing, in
one process with an empty numba cache (a fresh temporary ``NUMBA_CACHE_DIR``), timed
through numba's compile events.

Per kernel and signature: the CPU time (of the compiling thread: steady on a shared
machine) of its own compilation (``self``: its type inference,
lowering and LLVM optimisation, without the kernels it calls, which are timed as their own
rows) and with them (``total``). A kernel listed with several signatures compiles once per
argument type combination; ``inner`` kernels compile with every caller's types.

    python benchmarks/bench_compile_kernels.py [--top 10] [--command fit|batch]

``--command``: time the kernels a command compiles when it runs (``pilevision fit`` on
the sugar sample, the quick-start batch) with the compiling processes disabled, instead of
every stage's warm-up list. Also printed: the CPU seconds of the process and the load
average (the machine may be shared: the CPU time is the steadier figure).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data" / "samples"

SCRIPT = r"""
import json, os, resource, sys, time
from numba.core import event as ev

rows, stack = [], []

class L(ev.Listener):
    def on_start(self, event):
        stack.append([time.thread_time(), 0.0])
    def on_end(self, event):
        t0, inner = stack.pop()
        dt = time.thread_time() - t0
        if stack:
            stack[-1][1] += dt
        d = event.data["dispatcher"]
        rows.append({"kernel": d.py_func.__module__.replace("pilevision.", "") + "."
                     + d.py_func.__qualname__,
                     "name": d.py_func.__module__ + ":" + d.py_func.__name__,
                     "sig": ", ".join(str(a) for a in event.data["args"]),
                     "total": dt, "self": dt - inner})

ev.register("numba:compile", L())
t0 = time.perf_counter()
mode = sys.argv[1]
if mode == "warm":
    from pilevision import _numba
    _numba.warm()
else:
    import pilevision._compile as c
    c.prepare = lambda *a, **k: []          # compile in this process, as each stage runs
    from pilevision.cli.app import main
    try:
        main(sys.argv[2:])
    except SystemExit:
        pass
ru = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"rows": rows, "wall": time.perf_counter() - t0,
                  "cpu": ru.ru_utime + ru.ru_stime}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--command", choices=("fit", "batch"))
    ap.add_argument("--json", type=Path, help="also write the rows to this file")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(Path(tmp) / "c"))
        env.pop("PILEVISION_ENGINE", None)
        if args.command == "fit":
            cmd = ["cmd", "fit", str(SAMPLES / "sugar.jpg"), "--material", "sugar",
                   "--response", "srgb", "--json"]
        elif args.command == "batch":
            cmd = ["cmd", "batch", str(SAMPLES / "growing_sand.mp4"), "--out",
                   str(Path(tmp) / "out"), "--material", "sand", "--response", "srgb",
                   "--funnel-outlet-cm", "22", "--executor", "serial"]
        else:
            cmd = ["warm"]
        r = subprocess.run([sys.executable, "-c", SCRIPT, *cmd], env=env, cwd=tmp,
                           capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr[-2000:])
    res = json.loads(r.stdout.strip().splitlines()[-1])
    rows = res["rows"]
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    per: dict[str, list] = {}
    for row in rows:
        per.setdefault(row["kernel"], []).append(row)
    total_self = sum(r["self"] for r in rows)
    print(f"{len(per)} kernels, {len(rows)} signatures compiled: {total_self:.1f} s "
          f"compiling; process {res['wall']:.1f} s wall, {res['cpu']:.1f} s CPU "
          f"(load average {load:.1f} before, {os.getloadavg()[0]:.1f} after)")
    print(f"{'kernel':48s} {'sigs':>4s} {'self s':>7s} {'total s':>8s}  (CPU seconds)")
    ranked = sorted(per.items(), key=lambda kv: -sum(r["self"] for r in kv[1]))
    for name, rs in ranked[:args.top]:
        print(f"{name:48s} {len(rs):4d} {sum(r['self'] for r in rs):7.2f} "
              f"{max(r['total'] for r in rs):8.2f}")
    multi = [(n, rs) for n, rs in ranked if len(rs) > 1]
    if multi:
        print("kernels with several signatures:")
        for name, rs in multi:
            print(f"  {name}: " + " | ".join(f"({r['sig']}) {r['self']:.2f} s" for r in rs))
    return 0


if __name__ == "__main__":
    sys.exit(main())
