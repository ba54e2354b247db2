"""Accuracy with overlays: labels stuck across the surface of growing-pile renders
(1280x720, every other one letterboxed), measured with and without their exclusion.

Prints per case the errors of v, the angle and h_m with the exclusion, whether the frame
is broken without it (failed, or v off by 3 %, the angle by 0.3 deg or h_m by 1 mm:
today's accuracy on these renders), and the totals.

Run: ``python benchmarks/accuracy_overlays.py`` (about a minute).
"""

from __future__ import annotations

import numpy as np

from pilevision.pipeline import analyze_image
from pilevision.synth import Camera, Scene, render
from pilevision.synth.overlays import label, letterbox


def accurate(res, sc) -> bool:
    return bool(res.ok and abs(res.fit.v_cm_s / sc.v_cm_s - 1) < 0.03
                and abs(res.fit.angle_deg - sc.angle_deg) < 0.3
                and abs(res.profile.h_m_cm - sc.h_m_cm) < 0.1)


def main() -> None:
    rng = np.random.default_rng(0)
    n = n_ok = n_broken = 0
    for seed in range(3):
        sc = Scene(material=["sand", "sugar", "glass"][seed],
                   angle_deg=float(rng.uniform(30, 45)), gamma_per_s=20,
                   v_cm_s=float(rng.uniform(5, 12)), h_m_cm=float(rng.uniform(9, 15)),
                   x_p_cm=4)
        r = render(sc, Camera(width=1280, height=720), seed=seed)
        for k in range(4):
            x0, w, tall = (float(rng.uniform(6, 22)), float(rng.uniform(2, 6)),
                           float(rng.uniform(1, 3)))
            hs = float(np.interp(x0 + w / 2, r.truth.profile_x_cm, r.truth.profile_h_cm))
            o = label(r, x0, max(0.2, hs - tall / 2), w, tall)
            if k % 2:
                o = letterbox(o, 50)
            res = analyze_image(o.image, response="srgb", gamma_per_s=20, exclude=o.exclude)
            bad = analyze_image(o.image, response="srgb", gamma_per_s=20)
            n += 1
            n_ok += accurate(res, sc)
            broken = not accurate(bad, sc)
            n_broken += broken
            errs = (f"dv {100 * (res.fit.v_cm_s / sc.v_cm_s - 1):+.2f} %, dangle "
                    f"{res.fit.angle_deg - sc.angle_deg:+.3f} deg, dh_m "
                    f"{10 * (res.profile.h_m_cm - sc.h_m_cm):+.2f} mm" if res.ok
                    else res.message)
            print(f"render {seed} label {k}: with the exclusion {errs}; without it "
                  f"{'broken' if broken else 'fine'}")
    print(f"{n_ok}/{n} within today's accuracy with the exclusion, {n_broken}/{n} broken "
          "without it")


if __name__ == "__main__":
    main()
