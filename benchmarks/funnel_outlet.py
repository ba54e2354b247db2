"""The funnel's outlet found in the image: errors over shapes, heights, seeds and sizes.

    PYTHONPATH=. python benchmarks/funnel_outlet.py --seeds 3
"""

import argparse

import numpy as np

from pilevision.calibrate import find_cell
from pilevision.calibrate.funnel import find_outlet
from pilevision.synth import FUNNEL_SHAPES, Camera, Scene, render


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    cams = [Camera(width=1280, height=720), Camera(width=1920, height=1080, rotation_deg=-2.0)]
    errs, missed, n = [], 0, 0
    for shape in FUNNEL_SHAPES:
        for outlet in (17.0, 19.5, 21.0):
            for seed in range(args.seeds):
                cam = cams[seed % len(cams)]
                sc = Scene(funnel_shape=shape, funnel_outlet_h_cm=outlet, h_m_cm=12.0,
                           material="sand", angle_deg=36.0)
                r = render(sc, cam, seed=seed)
                cal = find_cell(r.image, response="srgb")
                o = find_outlet(r.image, cal, sc.h_m_cm, response="srgb")
                n += 1
                if o is None:
                    missed += 1
                    print(f"  {shape} {outlet} seed {seed}: not found")
                    continue
                errs.append(10 * (o.h_cm - outlet))
                print(f"  {shape} {outlet} seed {seed} {cam.width}x{cam.height}: "
                      f"{errs[-1]:+.2f} mm (stated {10 * o.h_err_cm:.2f})")
    a = np.abs(errs)
    print(f"outlet: {n - missed} of {n} found; |error| median {np.median(a):.2f} mm, "
          f"max {a.max():.2f} mm")


if __name__ == "__main__":
    main()
