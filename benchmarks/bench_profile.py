"""Time per stage of photograph -> profile on synthetic renders (one core).

Prints, per resolution, the decode time of the encoded file beside the times of the stages
that run on every frame once the calibration is known: the working image (crop, reduce,
linearise), the segmentation, and the sub-pixel profile. The calibration (find_cell, done
once per video) is timed separately. Figures are the minimum over repeats (the machine is
shared), with the median in brackets.

    python benchmarks/bench_profile.py [--repeat 30] [--sizes 1280x720,1920x1080]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from pilevision.calibrate.calibration import find_cell
from pilevision.profile.segment import _segment_working, working_crop, working_step
from pilevision.profile.surface import _profile_from, _working_image, extract_profile
from pilevision.synth.scenes import Camera, Scene, render


def _t(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    ts = np.array(ts) * 1e3
    return out, float(ts.min()), float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--sizes", default="1280x720,1920x1080,3840x2160")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    print(f"{'size':>10} {'decode':>14} {'find_cell':>14} {'working':>12} {'segment':>12} "
          f"{'profile':>12} {'stages 2-3':>14} {'extract_profile':>16}   (ms: min [median])")
    for s in args.sizes.split(","):
        w, h = (int(v) for v in s.split("x"))
        _bench_one(s, w, h, args.repeat)


def _bench_one(s, w, h, repeat):
    r = render(Scene(), Camera(width=w, height=h), seed=1)
    buf = np.frombuffer(r.encoded, np.uint8)

    def decode():
        return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    img, d0, d1 = _t(decode, max(3, repeat // 3))
    cal, c0, c1 = _t(lambda: find_cell(img, response="srgb"), 3)
    step = working_step(cal)
    u0, v0, u1, v1 = working_crop(cal, img.shape, step)
    small, w0, w1 = _t(lambda: _working_image(img[v0:v1, u0:u1], step, "srgb"), repeat)
    seg, s0, s1 = _t(lambda: _segment_working(small, cal, (u0, v0), step), repeat)
    _, p0, p1 = _t(lambda: _profile_from(img, cal, seg, "srgb", None, 9, 0.3), repeat)
    _, e0, e1 = _t(lambda: extract_profile(img, cal, response="srgb"), repeat)
    print(f"{s:>10} {d0:6.1f} [{d1:5.1f}] {c0:6.1f} [{c1:5.1f}] {w0:4.1f} [{w1:5.1f}] "
          f"{s0:4.1f} [{s1:5.1f}] {p0:4.1f} [{p1:5.1f}] {w0 + s0 + p0:6.1f}        "
          f"{e0:6.1f} [{e1:5.1f}]")

if __name__ == "__main__":
    main()
