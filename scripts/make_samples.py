"""Regenerate data/samples/ exactly (renders are seeded and deterministic).

    python scripts/make_samples.py [--out data/samples]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from pilevision.synth.scenes import Camera, GrowthLaw, Scene, render, render_growth

STILLS = {
    # the paper's sugar pile: theta_c 45 deg, gamma 23/s, v 11.5 cm/s (a = 0.5 cm)
    "sugar": (Scene(material="sugar", model="bcre", angle_deg=45.0, gamma_per_s=23.0,
                    v_cm_s=11.5, h_m_cm=15.0, x_p_cm=4.0),
              Camera(width=1920, height=1080, rotation_deg=1.5, keystone=(0.03, 0.015))),
    # sand: theta_c 39 deg, gamma 20/s; v = 9 cm/s; with a glare streak
    "sand": (Scene(material="sand", model="bcre", angle_deg=39.0, gamma_per_s=20.0,
                   v_cm_s=9.0, h_m_cm=13.0, x_p_cm=5.0, glare=True),
             Camera(width=1920, height=1080, rotation_deg=-2.0, keystone=(-0.025, 0.01))),
    # spherical glass beads: theta_c 30 deg, no curved tail (a straight wedge)
    "glass": (Scene(material="glass", model="wedge", angle_deg=30.0, h_m_cm=11.0, x_p_cm=4.0),
              Camera(width=1920, height=1080, rotation_deg=0.8, keystone=(0.02, -0.01))),
}

VIDEO = dict(base=Scene(material="sand", model="bcre", angle_deg=39.0, gamma_per_s=20.0,
                        x_p_cm=4.0),
             camera=Camera(width=1280, height=720, rotation_deg=1.0, keystone=(0.02, 0.01)),
             law=GrowthLaw(c0_cm2_s2=32.0, g_eff_cm_s2=4.0, H_star_cm=9.0),
             h_m_start_cm=5.0, h_m_end_cm=15.5, n_frames=36, fps=6.0, seed=11, crf=20)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "data/samples"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for seed, (name, (scene, camera)) in enumerate(STILLS.items()):
        render(scene, camera, seed=seed).save(out / f"{name}.jpg")
    render_growth(out / "growing_sand.mp4", **VIDEO)
    total = sum(p.stat().st_size for p in out.iterdir())
    print(f"wrote {len(list(out.iterdir()))} files, {total / 1e6:.2f} MB, to {out}")


if __name__ == "__main__":
    main()
