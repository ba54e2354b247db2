"""What compiling the kernels costs, per stage, and what an edit to one stage recompiles.

Runs in a copy of the package with its own numba cache (nothing of the checkout's cache
is used or touched):

1. cold: every stage's kernels compiled from nothing (a fresh install);
2. warm: loaded from the cache (every later process);
3. after an edit to one stage's ``_kernels.py`` (``--edit``, default the profile's): which
   stages compile again, and how long that takes.

    python benchmarks/bench_compile.py [--edit profile]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, time
t0 = time.perf_counter()
from pilevision import _numba
t_import = time.perf_counter() - t0
out = {"import_s": t_import, "stages": {}}
for mod in _numba.KERNEL_MODULES:
    t = time.perf_counter()
    _numba.warm([mod])
    kernels = [k for m, k, _ in _numba.REGISTRY if m == mod]
    misses = sum(sum(k.stats.cache_misses.values()) for k in kernels)
    out["stages"][mod] = {"s": time.perf_counter() - t, "kernels": len(kernels),
                          "compiled": misses}
print(json.dumps(out))
"""


def run(src: Path, cache: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(cache))
    r = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                       text=True, check=True, cwd=src)
    return json.loads(r.stdout.strip().splitlines()[-1])


def show(title: str, res: dict) -> None:
    total = sum(s["s"] for s in res["stages"].values())
    print(f"{title}: {total:.1f} s for the kernels (+ {res['import_s']:.2f} s import)")
    for mod, s in res["stages"].items():
        print(f"  {mod:32s} {s['s']:6.2f} s  {s['kernels']:2d} kernels, "
              f"{s['compiled']:2d} signatures compiled")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--edit", default="profile",
                    help="the stage whose _kernels.py is edited (calibrate, profile, fit, "
                         "batch)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        src, cache = Path(tmp) / "src", Path(tmp) / "cache"
        shutil.copytree(ROOT / "pilevision", src / "pilevision",
                        ignore=shutil.ignore_patterns("__pycache__"))
        show("cold (empty cache)", run(src, cache))
        show("warm (cached)", run(src, cache))
        target = src / "pilevision" / args.edit / "_kernels.py"
        with open(target, "a") as f:
            f.write("\n# an edit\n")
        show(f"after an edit to {args.edit}/_kernels.py", run(src, cache))
    return 0


if __name__ == "__main__":
    sys.exit(main())
