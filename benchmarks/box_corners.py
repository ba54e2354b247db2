"""Transparent boxes: corner errors and the accuracy chain (h_m, angle, v) on renders.

Renders boxes (:func:`pilevision.synth.box.render_box`) on a lit panel, a grey wall and
the room over seeds, finds the cell (``find_cell`` -> ``find_box``) and runs the pipeline
(back-lit scenes with ``lighting="back"``, front-lit with ``"front"``); prints the corner
errors' median and p90 and the median/p90 of |v/v_true - 1|, |angle error| and |h_m
error| per background.

    PYTHONPATH=. python benchmarks/box_corners.py --seeds 4
"""

import argparse
import time

import numpy as np

from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, FrontLight, Scene
from pilevision.synth.box import Box, render_box

CASES = {
    "panel (back-lit)": (Scene(), Box(), "back"),
    "grey wall (front)": (Scene(lighting="front", front=FrontLight(background="grey wall",
                                                                   albedo=0.15)),
                          Box(line_level=0.3, line_width_cm=0.4), "front"),
    "room (front)": (Scene(lighting="front", front=FrontLight(background="room",
                                                              albedo=0.15)),
                     Box(line_level=2.5), "front"),
}


def q(a, p):
    return float(np.percentile(a, p)) if len(a) else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args()
    cams = [Camera(width=1280, height=720, fill=0.8),
            Camera(width=1920, height=1080, fill=0.8, rotation_deg=-2.0,
                   keystone=(-0.02, 0.01))]
    all_err = []
    for name, (scene, box, lighting) in CASES.items():
        errs, dv, da, dh, failed = [], [], [], [], 0
        for seed in range(args.seeds):
            cam = cams[seed % len(cams)]
            r = render_box(scene, cam, box, seed=seed)
            t = r.truth
            t0 = time.perf_counter()
            res = analyze_image(r.image, response="srgb", gamma_per_s=23.0,
                                lighting=lighting, source="box")
            dt = time.perf_counter() - t0
            if res.calibration is None:
                failed += 1
                print(f"  {name} seed {seed}: calibration failed: {res.message}")
                continue
            e = np.hypot(*(res.calibration.corners_px - t.corners_px).T)
            errs += list(e)
            if not res.ok:
                failed += 1
                print(f"  {name} seed {seed}: corners {np.round(e, 2)}; {res.message}")
                continue
            dv.append(abs(res.fit.v_cm_s / t.v_cm_s - 1))
            da.append(abs(res.fit.angle_deg - t.angle_deg))
            dh.append(abs(res.profile.h_m_cm - t.h_m_cm))
            print(f"  {name} seed {seed} ({cam.width}x{cam.height}, {dt:.1f} s): corners "
                  f"{np.round(e, 3).tolist()} px; v {dv[-1]:.1%}, angle {da[-1]:.3f} deg, "
                  f"h_m {10 * dh[-1]:.2f} mm")
        all_err += errs
        print(f"{name}: corners median {q(errs, 50):.3f} px, p90 {q(errs, 90):.3f} px; "
              f"v median {q(dv, 50):.1%} p90 {q(dv, 90):.1%}; angle median {q(da, 50):.3f} "
              f"deg; h_m p90 {10 * q(dh, 90):.2f} mm; {failed} failed")
    print(f"all: corners median {np.median(all_err):.3f} px over {len(all_err)}")


if __name__ == "__main__":
    main()
