"""The funnel outlet's cost per frame: looked for on every frame, or once with the
calibration (``Calibration.funnel_outlet``, :func:`pilevision.pipeline.calibrate_frame`).

Renders a 1080p frame with a visible funnel and prints the median wall and CPU time of
:func:`pilevision.calibrate.funnel.find_outlet` and of a frame's
:func:`pilevision.pipeline.analyze_image` with a calibration that has not looked for the
outlet (each frame looks) and with one that has (noisy on a shared machine: compare the
two in one run).

    PYTHONPATH=. python benchmarks/bench_outlet.py --repeat 7
"""

import argparse
import dataclasses
import time

import numpy as np

from pilevision.calibrate.funnel import find_outlet
from pilevision.pipeline import analyze_image, calibrate_frame
from pilevision.synth import Camera, Scene, render


def timed(fn, repeat):
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * np.median(wall), 1e3 * np.median(cpu)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    r = render(Scene(funnel_shape="cone", funnel_outlet_h_cm=20.5, h_m_cm=12.0),
               Camera(width=1920, height=1080), seed=2)
    once = calibrate_frame(r.image, response="srgb")
    each = dataclasses.replace(once, H_cm2px=once.H_cm2px, funnel_outlet=None)
    kw = dict(response="srgb", material="sugar")
    rows = [("find_outlet", lambda: find_outlet(r.image, once, 12.0, response="srgb")),
            ("frame, outlet looked for on it", lambda: analyze_image(r.image, calibration=each,
                                                                     **kw)),
            ("frame, outlet of the calibration", lambda: analyze_image(r.image,
                                                                       calibration=once, **kw))]
    for name, fn in rows:
        w, c = timed(fn, args.repeat)
        print(f"1920x1080 {name}: {w:.1f} ms wall, {c:.1f} ms CPU")


if __name__ == "__main__":
    main()
