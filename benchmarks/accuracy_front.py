"""Print the accuracy of front-lit profiles per background and grain kind, and the front
path's per-frame cost against the backlit path's (issue 18's targets).

    python benchmarks/accuracy_front.py [--seeds 1,2,3] [--size 1280x720] [--repeat 15]
                                        [--cases] [--no-accuracy]

For every background (:data:`pilevision.synth.front.BACKGROUNDS`) and grain kind (bright
white beads, tan sand of middle albedo, dark grains) a render per seed is traced with the
true calibration and ``lighting="front"``: the median |h error| (mm, valid points), the
h_m error (mm) and, through the BCRE fit with the true gamma, the angle (deg) and v (%)
errors. Per group the median and the 90th percentile over the seeds are printed, then the
same over all cases with the targets (v within 3 % median and 5 % p90, angle within
0.2 deg median, h_m within 1 mm p90, no failed frame). Then the scenes that are not of
that grid: the default front-lit sand scene (``Scene(material="sand",
lighting="front")``: white 0.3 mm grains, finer than the working grid, on a dark board)
tan 1 mm sand before a grey wall at its own grey level (told apart by colour only), and
white beads before a room with the laboratory behind the camera reflected by the front
plate (``FrontLight.reflection``).
``--cases`` prints every render's errors.

The cost: :func:`pilevision.profile.extract_profile` on a front-lit render and on a backlit
render of the same size and scene, timed alternately in one run (one core; the minimum over
``--repeat`` with the median in brackets), as the thread's CPU time (what a shared machine
disturbs least) and as wall time.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from pilevision.calibrate import from_corners
from pilevision.errors import PilevisionError
from pilevision.fit import fit_profile
from pilevision.profile import extract_profile
from pilevision.synth import Camera, FrontLight, Scene, render
from pilevision.synth.front import BACKGROUNDS

SCENE = {"material": "glass", "angle_deg": 38.0, "v_cm_s": 9.0}
#: grain kinds: (albedo, colour, grain size mm)
GRAINS = {
    "white beads": (0.8, (1.0, 1.0, 1.0), 3.0),
    "tan sand": (0.35, (1.0, 0.85, 0.6), 1.0),
    "dark grains": (0.1, (0.9, 0.8, 0.7), 2.0),
}


def measure(fl, camera, seed, scene=None):
    """(median |h err| mm, h_m err mm, angle err deg, v err %) of one render, or None."""
    scene = scene or Scene(lighting="front", front=fl, **SCENE)
    r = render(scene, camera, seed=seed)
    t = r.truth
    cal = from_corners(t.corners_px, image_size=t.image_size)
    try:
        p = extract_profile(r.image, cal, lighting="front")
        f = fit_profile(p, model="bcre", gamma_per_s=t.gamma_per_s)
    except PilevisionError:
        return None
    if not (p.valid.any() and np.isfinite(f.v_cm_s)):
        return None
    err = np.abs(p.h_cm[p.valid] - t.h_at(p.x_cm[p.valid]))
    return (float(np.median(err)) * 10, (p.h_m_cm - t.h_m_cm) * 10,
            f.angle_deg - t.angle_deg, (f.v_cm_s / t.v_cm_s - 1) * 100)


def _summary(label, rows, failed):
    a = np.abs(np.array(rows, float).reshape(-1, 4))
    if not len(a):
        print(f"{label:34s} all {failed} failed")
        return
    med, p90 = np.median(a, axis=0), np.percentile(a, 90, axis=0)
    print(f"{label:34s} {med[0]:6.2f} {p90[0]:6.2f} {med[1]:6.2f} {p90[1]:6.2f} "
          f"{med[2]:6.3f} {p90[2]:6.3f} {med[3]:6.2f} {p90[3]:6.2f} {failed:4d}")


#: tan sand's grey level (its albedo times the luma of its colour)
TAN_GREY = 0.35 * (0.2126 + 0.7152 * 0.85 + 0.0722 * 0.6)
#: the scenes beside the grid
EXTRA = {
    "sand scene (0.3 mm, dark board)": Scene(material="sand", lighting="front"),
    "tan sand / wall at its grey": Scene(lighting="front", front=FrontLight(
        albedo=0.35, colour=(1.0, 0.85, 0.6), background="grey wall",
        background_level=TAN_GREY, grain_mm=1.0), **SCENE),
    "white beads / room, lab reflected": Scene(lighting="front", front=FrontLight(
        albedo=0.8, background="room", grain_mm=3.0, reflection=0.06), **SCENE),
}


def _group(label, fl, camera, seeds, scene=None, cases=False):
    rows = [measure(fl, camera, s, scene) for s in seeds]
    if cases:
        for s, r in zip(seeds, rows):
            print(f"   seed {s}: " + ("failed" if r is None else
                                      " ".join(f"{x:8.3f}" for x in r)))
    failed = sum(r is None for r in rows)
    rows = [r for r in rows if r is not None]
    _summary(label, rows, failed)
    return rows, failed


def accuracy(camera, seeds, cases=False):
    print(f"{'group':34s} {'|h| mm':>13s} {'|h_m| mm':>13s} {'|angle| deg':>13s} "
          f"{'|v| %':>13s} {'fail':>4s}")
    print(f"{'':34s} " + " ".join(f"{'med':>6s} {'p90':>6s}" for _ in range(4)))
    every, n_failed = [], 0
    for bg in BACKGROUNDS:
        for kind, (albedo, colour, grain_mm) in GRAINS.items():
            level = 0.6 if (bg == "grey wall" and albedo < 0.2) else None
            fl = FrontLight(albedo=albedo, colour=colour, background=bg,
                            background_level=level, grain_mm=grain_mm)
            rows, failed = _group(f"{bg} / {kind}", fl, camera, seeds, cases=cases)
            every += rows
            n_failed += failed
    _summary("all", every, n_failed)
    for label, scene in EXTRA.items():
        _group(label, None, camera, seeds, scene, cases)
    print("targets: |v| med < 3 %, p90 < 5 %; |angle| med < 0.2 deg; |h_m| p90 < 1 mm; "
          "no failed frame")


def cost(camera, repeat):
    cv2.setNumThreads(1)
    front = render(Scene(lighting="front", front=FrontLight(albedo=0.8, grain_mm=3.0),
                         **SCENE), camera, seed=1)
    back = render(Scene(**SCENE), camera, seed=1)
    cases = []
    for r, lighting in ((back, "back"), (front, "front")):
        cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
        extract_profile(r.image, cal, lighting=lighting)          # warm
        cases.append((r.image, cal, lighting))
    ts = {(k, c): [] for k in ("back", "front") for c in ("wall", "cpu")}
    for _ in range(repeat):
        for img, cal, lighting in cases:
            t0, c0 = time.perf_counter(), time.thread_time()
            extract_profile(img, cal, lighting=lighting)
            ts[lighting, "cpu"].append((time.thread_time() - c0) * 1e3)
            ts[lighting, "wall"].append((time.perf_counter() - t0) * 1e3)
    print(f"\nextract_profile per frame at {camera.width}x{camera.height} (ms, min [median] "
          f"of {repeat}; one core):")
    for c in ("cpu", "wall"):
        b, f = (np.array(ts[k, c]) for k in ("back", "front"))
        print(f"  {c:4s} time: back {b.min():.2f} [{np.median(b):.2f}], front {f.min():.2f} "
              f"[{np.median(f):.2f}]; front / back {f.min() / b.min():.2f} "
              f"[{np.median(f) / np.median(b):.2f}] (target <= 1.5)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--no-accuracy", action="store_true")
    ap.add_argument("--cases", action="store_true", help="every render's errors")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    camera = Camera(width=w, height=h)
    if not args.no_accuracy:
        accuracy(camera, [int(s) for s in args.seeds.split(",")], args.cases)
    cost(camera, args.repeat)


if __name__ == "__main__":
    main()
