"""Transparent boxes at every image size: corner errors and the time of ``find_box``.

Renders boxes (:func:`pilevision.synth.box.render_box`, the three backgrounds of
``benchmarks/box_corners.py``) at 640x360 to 1920x1080 over seeds and lens vignettings
(``Camera.vignetting``: the relative drop of light at the image corners, 0.3 about half a
stop), finds them with :func:`pilevision.calibrate.find_cell` (which falls back to
:func:`pilevision.calibrate.thin.find_box`) and prints, per size and vignetting, the
refused renders, the corner errors' median, p90 and maximum per background, and those of
the bottom corners alone (px), and the median time of a call (noisy on a loaded machine).

    PYTHONPATH=. python benchmarks/box_resolutions.py --seeds 3 --vignetting 0,0.3,0.5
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


def _camera(w, h, seed, vignetting):
    """Square-on for even seeds, turned and keystoned for odd ones."""
    if seed % 2 == 0:
        return Camera(width=w, height=h, fill=0.8, vignetting=vignetting)
    return Camera(width=w, height=h, fill=0.8, rotation_deg=-2.0, keystone=(-0.02, 0.01),
                  vignetting=vignetting)


def _stats(e):
    e = np.asarray(e) if len(e) else np.full(1, np.nan)
    return f"median {np.median(e):.3f}, p90 {np.percentile(e, 90):.3f}, max {e.max():.3f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sizes", default=",".join(f"{w}x{h}" for w, h in SIZES))
    ap.add_argument("--vignetting", default="0.3",
                    help="comma-separated Camera.vignetting values (default 0.3)")
    args = ap.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    vigs = [float(v) for v in args.vignetting.split(",")]
    for w, h in sizes:
        for vig in vigs:
            times, refused, lines = [], [], []
            for name, (scene, box) in CASES.items():
                errs, bottom = [], []
                for seed in range(args.seeds):
                    r = render_box(scene, _camera(w, h, seed, vig), box, seed=seed)
                    t0 = time.perf_counter()
                    try:
                        cal = find_cell(r.image, response="srgb", source="box")
                    except CalibrationError as exc:
                        refused.append(f"{name} seed {seed}: {exc}")
                        continue
                    times.append(time.perf_counter() - t0)
                    e = np.hypot(*(cal.corners_px - r.truth.corners_px).T)
                    errs += list(e)
                    bottom += list(e[2:])
                lines.append(f"    {name:18s} corners {_stats(errs)} px; bottom "
                             f"{_stats(bottom)} px")
            print(f"{w}x{h} vignetting {vig:g}: {len(refused)} of "
                  f"{len(CASES) * args.seeds} refused; find_cell median "
                  f"{np.median(times) if times else np.nan:.3f} s")
            print("\n".join(lines))
            for line in refused:
                print("    refused:", line)


if __name__ == "__main__":
    main()
