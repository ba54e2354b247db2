"""Transparent boxes at every image size: corner errors and the time of ``find_box``.

Renders boxes (:func:`pilevision.synth.box.render_box`, the three backgrounds of
``benchmarks/box_corners.py``) at 640x360 to 1920x1080 over seeds, finds them with
:func:`pilevision.calibrate.find_cell` (which falls back to
:func:`pilevision.calibrate.thin.find_box`) and prints, per size, the refused renders,
the corner errors' median, p90 and maximum per background (px) and the median time of a
call (noisy on a loaded machine).

    PYTHONPATH=. python benchmarks/box_resolutions.py --seeds 3
"""

import argparse
import time

import numpy as np

from pilevision.calibrate import find_cell
from pilevision.errors import CalibrationError
from pilevision.synth import Camera, FrontLight, Scene
from pilevision.synth.box import Box, render_box

CASES = {
    "panel (back-lit)": (Scene(), Box()),
    "grey wall (front)": (Scene(lighting="front", front=FrontLight(background="grey wall",
                                                                   albedo=0.15)),
                          Box(line_level=0.3, line_width_cm=0.4)),
    "room (front)": (Scene(lighting="front", front=FrontLight(background="room",
                                                              albedo=0.15)),
                     Box(line_level=2.5)),
}
SIZES = ((640, 360), (800, 450), (960, 540), (1100, 620), (1280, 720), (1920, 1080))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES))
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    for w, h in sizes:
        times, refused, lines = [], [], []
        for name, (scene, box) in CASES.items():
            errs = []
            for seed in range(args.seeds):
                cam = (Camera(width=w, height=h, fill=0.8) if seed % 2 == 0 else
                       Camera(width=w, height=h, fill=0.8, rotation_deg=-2.0,
                              keystone=(-0.02, 0.01)))
                r = render_box(scene, cam, box, seed=seed)
                t0 = time.perf_counter()
                try:
                    cal = find_cell(r.image, response="srgb", source="box")
                except CalibrationError as exc:
                    refused.append(f"{name} seed {seed}: {exc}")
                    continue
                times.append(time.perf_counter() - t0)
                errs += list(np.hypot(*(cal.corners_px - r.truth.corners_px).T))
            e = np.array(errs) if errs else np.full(1, np.nan)
            lines.append(f"    {name:18s} corners median {np.median(e):.3f} px, p90 "
                         f"{np.percentile(e, 90):.3f} px, max {e.max():.3f} px")
        print(f"{w}x{h}: {len(refused)} of {len(CASES) * args.seeds} refused; find_cell "
              f"median {np.median(times) if times else np.nan:.3f} s")
        print("\n".join(lines))
        for line in refused:
            print("    refused:", line)


if __name__ == "__main__":
    main()
