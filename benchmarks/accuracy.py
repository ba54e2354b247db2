"""Print the accuracy figures of stages 1-4 against synth truth (the tests assert them).

    python benchmarks/accuracy.py

For each render: the worst of the corners (px), the px/cm error (%), the profile's median
and 95th-percentile |h error| (px, over the valid flank points), the h_m and x_p errors
(mm), and the BCRE fit's v and angle errors against the truth.

    python benchmarks/accuracy.py --blur

adds the v error against the camera's blur on noise-free sugar renders, measured with the
true calibration (so that only the edge tracer and the fit are left), mean and spread over
seeds, with the median h error in bands of true height above the floor.
"""

from __future__ import annotations

import numpy as np

from pilevision.calibrate.calibration import find_cell
from pilevision.fit.flank import fit_profile
from pilevision.profile.surface import extract_profile
from pilevision.synth.scenes import Camera, Scene, render

CASES = {
    "720p sand grey rot -3": (Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0,
                                    v_cm_s=10.0),
                              Camera(width=1280, height=720, rotation_deg=-3.0,
                                     keystone=(0.05, 0.03), colour=False, gradient=0.5)),
    "1080p sugar JPEG q90": (Scene(), Camera()),
    "1080p sugar PNG noise-free": (Scene(), Camera(fmt="png", photons=0, noise=0.0,
                                                   response="linear")),
    "1080p sand 16-bit linear": (Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0,
                                       v_cm_s=9.0, h_m_cm=12.0),
                                 Camera(fmt="png", bit_depth=16, colour=False,
                                        response="linear", rotation_deg=2.5)),
    "4K sugar": (Scene(h_m_cm=13.0, x_p_cm=5.0), Camera(width=3840, height=2160,
                                                        rotation_deg=-1.0)),
}


def blur_study(blurs=(0.3, 1.0, 2.0), seeds=range(4)) -> None:
    from pilevision.calibrate.calibration import from_corners

    print("\nv error against blur (noise-free 1080p sugar PNG, true calibration)")
    bands = ((3, 10), (10, 50), (50, 200), (200, 1000))
    print(f"{'blur px':>7s} {'v % mean':>8s} {'sd':>6s}   median h err (px) at true h "
          + " ".join(f"{a}-{b}px" for a, b in bands))
    for blur in blurs:
        cam = Camera(fmt="png", photons=0, noise=0.0, response="linear", blur_px=blur)
        dv, errs = [], []
        for seed in seeds:
            r = render(Scene(), cam, seed=seed)
            t = r.truth
            cal = from_corners(t.corners_px, image_size=t.image_size)
            prof = extract_profile(r.image, cal, response=cam.response)
            fit = fit_profile(prof, model="bcre", gamma_per_s=Scene().gamma_per_s)
            dv.append((fit.v_cm_s / Scene().v_cm_s - 1) * 100)
            x, h = prof.flank("away")
            e, hp = (h - t.h_at(x)) * cal.px_per_cm_h, t.h_at(x) * cal.px_per_cm_h
            errs.append([np.median(e[(hp >= a) & (hp < b)]) for a, b in bands])
        print(f"{blur:7.1f} {np.mean(dv):+8.3f} {np.std(dv):6.3f}   "
              + " ".join(f"{v:+.3f}" for v in np.mean(errs, axis=0)))


def main() -> None:
    head = (f"{'render':28s} {'corner px':>9s} {'px/cm %':>8s} {'med px':>7s} {'p95 px':>7s} "
            f"{'h_m mm':>7s} {'x_p mm':>7s} {'v %':>6s} {'v z':>5s} {'angle deg':>9s}")
    print(head)
    for name, (scene, camera) in CASES.items():
        r = render(scene, camera, seed=11)
        t = r.truth
        resp = camera.response
        cal = find_cell(r.image, response=resp)
        prof = extract_profile(r.image, cal, response=resp)
        corner = np.hypot(*(cal.corners_px - t.corners_px).T).max()
        scale = (cal.px_per_cm - t.px_per_cm) / t.px_per_cm * 100
        x, h = prof.flank("away")
        xt, ht = prof.flank("toward")
        x, h = np.r_[x, xt], np.r_[h, ht]
        err = np.abs(h - t.h_at(x)) * t.px_per_cm
        fit = fit_profile(prof, model="bcre", gamma_per_s=scene.gamma_per_s)
        dv = (fit.v_cm_s - scene.v_cm_s) / scene.v_cm_s * 100
        z = (fit.v_cm_s - scene.v_cm_s) / fit.v_err_cm_s
        print(f"{name:28s} {corner:9.3f} {scale:8.3f} {np.median(err):7.3f} "
              f"{np.percentile(err, 95):7.3f} {(prof.h_m_cm - t.h_m_cm) * 10:7.3f} "
              f"{(prof.x_peak_cm - t.x_p_cm) * 10:7.3f} {dv:6.2f} {z:5.2f} "
              f"{fit.angle_deg - scene.angle_deg:9.4f}")


if __name__ == "__main__":
    import sys

    main()
    if "--blur" in sys.argv[1:]:
        blur_study()
