"""Coverage of the stated 1-sigma errors of v, the angle, the tail and h_m on renders.

    python benchmarks/error_coverage.py [--seeds N] [--size 1280x720] [--only NAME ...]
                                        [--no-back] [--no-front] [--cases]

For each look of :data:`pilevision.synth.grains.TEXTURES` (backlit, grain by grain, the
scene of ``benchmarks/texture_bias.py``), the renderer's smooth silhouette ("smooth") and
each front-lit scene of ``benchmarks/accuracy_front.py`` (every background and grain kind
of its grid and its extra scenes), renders with seeds 0..N-1 are traced with the true
calibration and fitted (BCRE, true gamma). Per render the z-scores

    z = (measured - true) / stated 1-sigma error

of v, the angle, the tail length l_e = a / t_r (L) and h_m (its error from
:func:`pilevision.calibrate.funnel.height_errors` and the profile's ``h_m_err_cm``; H =
outlet - h_m shares h_m's with the outlet given) are computed. Printed per scene: the
median stated error of each (v %, deg, mm, mm), the RMS of z and the fraction of renders
with |z| < 2; then the fraction over all backlit looks, all front-lit scenes and all of
them (the target: at least 0.9 each, with the smooth renders' errors kept small).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from pilevision.calibrate import from_corners
from pilevision.calibrate.funnel import height_errors
from pilevision.errors import PilevisionError
from pilevision.fit import fit_profile
from pilevision.profile import extract_profile
from pilevision.synth import Camera, FrontLight, Scene, render
from pilevision.synth.front import BACKGROUNDS
from pilevision.synth.grains import TEXTURES

import accuracy_front as af
import texture_bias as tb

KEYS = ("v", "angle", "L", "h_m")
UNITS = ("%", "deg", "mm", "mm")


def h_m_error(prof, cal) -> float:
    """The stated 1-sigma of h_m (cm): the calibration's and edge tracer's
    (:func:`height_errors`) with the profile's own ``h_m_err_cm`` where it has one."""
    err, _ = height_errors(cal, float(prof.x_peak_cm), float(prof.h_m_cm))
    own = getattr(prof, "h_m_err_cm", math.nan)
    return math.hypot(err, own) if math.isfinite(own) else err


def measure(scene, camera, seed, lighting):
    """``(z[4], err[4])`` of one render (z and errors NaN where not measured)."""
    r = render(scene, camera, seed=seed)
    t = r.truth
    cal = from_corners(t.corners_px, image_size=t.image_size)
    nan4 = np.full(4, np.nan)
    try:
        p = extract_profile(r.image, cal, lighting=lighting)
        f = fit_profile(p, model="bcre", gamma_per_s=t.gamma_per_s)
    except PilevisionError:
        return nan4, nan4
    dv = f.v_cm_s - t.v_cm_s
    dang = f.angle_deg - t.angle_deg
    dL = f.tail_length_cm - t.tail_length_cm
    dh = p.h_m_cm - t.h_m_cm
    e = np.array([f.v_err_cm_s, f.angle_err_deg, f.tail_length_err_cm, h_m_error(p, cal)])
    d = np.array([dv, dang, dL, dh])
    with np.errstate(divide="ignore", invalid="ignore"):
        z = d / e
    scale = np.array([100.0 / t.v_cm_s, 1.0, 10.0, 10.0])
    return z, e * scale


def scenes(front=True, back=True):
    """``{name: (scene, lighting, group)}`` of the benchmark's scenes."""
    out = {}
    if back:
        for name, g in {"smooth": None, **TEXTURES}.items():
            out[name] = (dataclasses.replace(tb.SCENE, grains=g), "back", "back")
    if front:
        for bg in BACKGROUNDS:
            for kind, (albedo, colour, grain_mm) in af.GRAINS.items():
                level = 0.6 if (bg == "grey wall" and albedo < 0.2) else None
                fl = FrontLight(albedo=albedo, colour=colour, background=bg,
                                background_level=level, grain_mm=grain_mm)
                out[f"{bg} / {kind}"] = (Scene(lighting="front", front=fl, **af.SCENE),
                                         "front", "front")
        for name, sc in af.EXTRA.items():
            out[name] = (sc, "front", "front")
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--no-back", action="store_true")
    ap.add_argument("--no-front", action="store_true")
    ap.add_argument("--cases", action="store_true", help="every render's z")
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.split("x"))
    camera = Camera(width=w, height=h)
    todo = scenes(front=not a.no_front, back=not a.no_back)
    if a.only:
        todo = {k: v for k, v in todo.items() if k in a.only}
    print(f"{'scene':36s} " + " ".join(f"{k + ' ' + u:>9s}" for k, u in zip(KEYS, UNITS))
          + " | " + " ".join(f"{'rms z ' + k:>10s}" for k in KEYS)
          + " | " + " ".join(f"{'|z|<2 ' + k:>10s}" for k in KEYS) + "  s/render")
    groups = {"back": [], "front": [], "smooth": []}
    for name, (scene, lighting, group) in todo.items():
        t0 = time.perf_counter()
        res = [measure(scene, camera, s, lighting) for s in range(a.seeds)]
        dt = (time.perf_counter() - t0) / a.seeds
        Z = np.array([r[0] for r in res])
        E = np.array([r[1] for r in res])
        if a.cases:
            for s, z in enumerate(Z):
                print(f"   seed {s}: " + " ".join(f"{v:8.2f}" for v in z))
        groups["smooth" if name == "smooth" else group].append(Z)
        med = np.nanmedian(E, axis=0)
        with np.errstate(invalid="ignore"):
            rms = np.sqrt(np.nanmean(Z ** 2, axis=0))
            cov = np.nanmean(np.where(np.isfinite(Z), np.abs(Z) < 2, np.nan), axis=0)
        print(f"{name:36s} " + " ".join(f"{v:9.3f}" for v in med)
              + " | " + " ".join(f"{v:10.2f}" for v in rms)
              + " | " + " ".join(f"{v:10.2f}" for v in cov) + f"  {dt:6.1f}")
    print()
    for g, zs in groups.items():
        if not zs:
            continue
        Z = np.concatenate(zs)
        with np.errstate(invalid="ignore"):
            cov = np.nanmean(np.where(np.isfinite(Z), np.abs(Z) < 2, np.nan), axis=0)
        n = np.isfinite(Z).sum(axis=0)
        print(f"{'all ' + g:36s} |z|<2: " + " ".join(f"{k} {c:.2f} (n={m})"
                                                      for k, c, m in zip(KEYS, cov, n)))
    print("target: |z| < 2 in at least 0.90 of the renders of every group")


if __name__ == "__main__":
    main()
