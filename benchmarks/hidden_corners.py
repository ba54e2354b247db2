"""Coverage of the inferred corners' stated errors: piles over 60-100 % of the floor.

Renders floor-covering piles (:func:`pilevision.synth.floor_covering_scene`) over seeds
and camera keystones, runs the pipeline and prints, per floor share, the failed frames and
the share of |z| < 2 for the hidden corners' coordinates, the angle, v and the tail length
(z = (measured - true) / stated error).

    PYTHONPATH=. python benchmarks/hidden_corners.py --seeds 6
"""

import argparse

import numpy as np

from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, floor_covering_scene, render


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--width", type=int, default=1280)
    args = ap.parse_args()
    w = args.width
    cams = [Camera(width=w, height=w * 9 // 16),
            Camera(width=w, height=w * 9 // 16, keystone=(-0.04, 0.02), rotation_deg=-2.0),
            Camera(width=w, height=w * 9 // 16, keystone=(0.0, 0.0), rotation_deg=0.5),
            # the cell off the image's centre: the isocentre is not where the prior puts it
            Camera(width=w, height=w * 9 // 16, offset_px=(0.04 * w, -0.02 * w),
                   fill=0.85),
            Camera(width=w, height=w * 9 // 16, keystone=(0.05, 0.03), rotation_deg=3.0,
                   offset_px=(-0.05 * w, 0.01 * w), fill=0.85)]
    allz = []
    for frac in (0.6, 0.8, 1.0):
        zs, zh, failed, n = [], [], 0, 0
        for seed in range(args.seeds):
            cam = cams[seed % len(cams)]
            r = render(floor_covering_scene(frac), cam, seed=seed)
            t = r.truth
            res = analyze_image(r.image, response="srgb", gamma_per_s=20.0, source="x")
            n += 1
            if not res.ok:
                failed += 1
                print(f"  {frac:.0%} seed {seed}: FAILED {res.message}")
                continue
            cal, f = res.calibration, res.fit
            d = (cal.corners_px - t.corners_px)[2:].ravel()
            e = np.maximum(cal.corners_err_px[2:].ravel(), 1e-3)
            z = list(d / e) + [(f.angle_deg - t.angle_deg) / f.angle_err_deg,
                               (f.v_cm_s - t.v_cm_s) / f.v_err_cm_s,
                               (f.tail_length_cm - t.tail_length_cm) / f.tail_length_err_cm]
            zs += z
            zh.append((res.profile.h_m_cm - t.h_m_cm) / res.h_m_err_cm)
            print(f"  {frac:.0%} seed {seed}: inferred {any(cal.corners_inferred)}, "
                  f"bottom corners off {np.round(d, 2).tolist()} px, stated "
                  f"{np.round(e, 2).tolist()}; v {f.v_cm_s:.2f}+-{f.v_err_cm_s:.2f} "
                  f"(true {t.v_cm_s:g})")
        zz = np.abs(np.asarray(zs)).reshape(-1, 7)
        print("  share |z| < 2 per quantity (BR u, BR v, BL u, BL v, angle, v, L):",
              " ".join(f"{np.mean(c < 2):.0%}" for c in zz.T))
        print(f"  h_m: |z| < 2 for {np.mean(np.abs(zh) < 2):.0%} of {len(zh)} (h_m_err_cm "
              "from the calibration and the tracer's systematic only)")
        zs = np.abs(np.asarray(zs))
        allz += list(zs)
        print(f"{frac:.0%} of the floor: {failed} of {n} failed; |z| < 2 for "
              f"{np.mean(zs < 2):.0%} of {zs.size} (max |z| {zs.max():.2f})")
    allz = np.asarray(allz)
    print(f"all: |z| < 2 for {np.mean(allz < 2):.0%} of {allz.size}")


if __name__ == "__main__":
    main()
