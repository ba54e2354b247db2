"""Signed bias of v, h_m and the angle over grain textures, backlit, at 1280x720.

    python benchmarks/texture_bias.py [--seeds N] [--find-cell] [--only NAME ...]

Renders the sand scene of the accuracy table (39 deg, gamma 20 /s, v 10 cm/s, a = 0.5 cm)
once as the renderer's smooth silhouette ("smooth") and once per look of
:data:`pilevision.synth.grains.TEXTURES` (size distribution, shape, colour, packing,
translucency, a rolling layer with loose grains at the apex), with seeds 0..N-1, and prints
per look the mean signed error of v (%), h_m (mm), x_p (mm) and the angle (deg) with the
standard error of each mean, then the worst |mean| over the looks. The calibration is the
true one (the cell's corners from the truth) unless ``--find-cell``: what is measured is
the profile stage's edge and peak and the fit on them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pilevision.calibrate.calibration import find_cell, from_corners
from pilevision.fit.flank import fit_profile
from pilevision.profile.surface import extract_profile
from pilevision.synth.grains import TEXTURES
from pilevision.synth.scenes import Camera, Scene, render

SCENE = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, v_cm_s=10.0)
CAMERA = Camera(width=1280, height=720)


def measure(grains, seed, find=False, scene=SCENE, camera=CAMERA):
    """``(dv %, dh_m mm, dx_p mm, dangle deg)`` of one render (NaN where the fit fails)."""
    import dataclasses

    r = render(dataclasses.replace(scene, grains=grains), camera, seed=seed)
    t = r.truth
    cal = (find_cell(r.image, response=camera.response) if find
           else from_corners(t.corners_px, image_size=t.image_size))
    prof = extract_profile(r.image, cal, response=camera.response)
    fit = fit_profile(prof, model="bcre", gamma_per_s=scene.gamma_per_s)
    return ((fit.v_cm_s / scene.v_cm_s - 1) * 100, (prof.h_m_cm - t.h_m_cm) * 10,
            (prof.x_peak_cm - t.x_p_cm) * 10, fit.angle_deg - scene.angle_deg)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--find-cell", action="store_true")
    ap.add_argument("--only", nargs="*", default=None)
    a = ap.parse_args(argv)
    looks = {"smooth": None, **TEXTURES}
    if a.only:
        looks = {k: v for k, v in looks.items() if k in a.only}
    print(f"{'look':22s} {'v %':>14s} {'h_m mm':>14s} {'x_p mm':>14s} {'angle deg':>16s}"
          f" {'s/render':>8s}")
    worst = np.zeros(4)
    for name, grains in looks.items():
        t0 = time.perf_counter()
        rows = np.array([measure(grains, s, a.find_cell) for s in range(a.seeds)])
        dt = (time.perf_counter() - t0) / a.seeds
        m = np.nanmean(rows, axis=0)
        se = np.nanstd(rows, axis=0, ddof=1) / np.sqrt(np.isfinite(rows).sum(axis=0)) \
            if a.seeds > 1 else np.zeros(4)
        worst = np.maximum(worst, np.abs(m))
        cells = [f"{mi:+7.3f}±{si:5.3f}" for mi, si in zip(m, se)]
        print(f"{name:22s} {cells[0]:>14s} {cells[1]:>14s} {cells[2]:>14s} {cells[3]:>16s}"
              f" {dt:8.1f}")
    print(f"{'worst |mean|':22s} {worst[0]:14.3f} {worst[1]:14.3f} {worst[2]:14.3f} "
          f"{worst[3]:16.4f}")


if __name__ == "__main__":
    main()
