"""The time of finding a transparent box (:func:`pilevision.calibrate.thin.find_box`).

Renders a back-lit box and a front-lit one before a room
(:func:`pilevision.synth.box.render_box`) at each size and prints the median wall and CPU
time of ``find_box`` over ``--repeat`` calls (the first call, which loads what it needs,
left out). On a shared machine the wall time is noisy: compare versions in one run.

    PYTHONPATH=. python benchmarks/bench_find_box.py --repeat 5
"""

import argparse
import itertools
import time

import numpy as np

from pilevision.calibrate.thin import find_box
from pilevision.synth import Camera, FrontLight, Scene
from pilevision.synth.box import Box, render_box

CASES = {
    "panel": (Scene(), Box()),
    "room": (Scene(lighting="front", front=FrontLight(background="room", albedo=0.15)),
             Box(line_level=2.5)),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    for (w, h), (name, (scene, box)) in itertools.product(
            ((640, 360), (1280, 720), (1920, 1080)), CASES.items()):
        r = render_box(scene, Camera(width=w, height=h, fill=0.8), box, seed=0)
        find_box(r.image, response="srgb")
        wall, cpu = [], []
        for _ in range(args.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            cal = find_box(r.image, response="srgb")
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        e = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
        print(f"{w}x{h} {name}: find_box {np.median(wall):.3f} s wall, {np.median(cpu):.3f} s CPU; "
              f"corners median {np.median(e):.3f} px")


if __name__ == "__main__":
    main()
