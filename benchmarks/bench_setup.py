"""What issue 18's set-up handling costs a frame: the wedge fitted beside the tail model
(``wedge_angle_deg``), and regions to ignore (``--exclude``) in the profile stage.

Prints, measured in this run on a 1280x720 render (CPU time of this process, best of
several repeats): the tail model's fit alone and with the wedge beside it, and the
profile stage without and with a label excluded, each with the ratio.

Run: ``python benchmarks/bench_setup.py``.
"""

from __future__ import annotations

import time

from pilevision.fit.flank import _fit_profile, _with_slope_error, fit_profile
from pilevision.profile.surface import extract_profile
from pilevision.synth import Camera, Scene, render
from pilevision.synth.overlays import label


def best(fn, repeat=7, number=5) -> float:
    """Best CPU time of one call (s) over ``repeat`` runs of ``number`` calls."""
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        for _ in range(number):
            fn()
        out.append((time.process_time() - t0) / number)
    return min(out)


def main() -> None:
    r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0, h_m_cm=12),
               Camera(width=1280, height=720, rotation_deg=-2.0), seed=21)
    o = label(r, 12.0, 0.5, 5.0, 2.5)
    from pilevision.calibrate.calibration import from_corners
    cal = from_corners(r.truth.corners_px, (45, 22), image_size=r.truth.image_size)
    prof = extract_profile(r.image, cal, response="srgb")
    for flank in ("away", "both"):
        alone = best(lambda f=flank: _with_slope_error(_fit_profile(prof, flank=f,
                                                                    gamma_per_s=20.0), prof))
        both = best(lambda f=flank: fit_profile(prof, flank=f, gamma_per_s=20.0))
        print(f"fit, flank={flank}: tail model alone {alone * 1e3:.2f} ms, with the wedge "
              f"beside it {both * 1e3:.2f} ms (x{both / alone:.2f})")
    plain = best(lambda: extract_profile(o.image, cal, response="srgb"))
    excl = best(lambda: extract_profile(o.image, cal.__class__(**{
        **{f: getattr(cal, f) for f in cal.__dataclass_fields__}, "exclusions": o.exclude}),
        response="srgb"))
    print(f"profile stage: {plain * 1e3:.1f} ms, with a label excluded {excl * 1e3:.1f} ms "
          f"(x{excl / plain:.2f}; includes building the calibration)")


if __name__ == "__main__":
    main()
