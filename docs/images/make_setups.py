"""The README's "Your set-up" picture: one small render of each set-up, with what the
command line needs for it, each measured by the options it names (printed).

Run: ``python docs/images/make_setups.py`` (writes ``docs/images/setups.png``).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pilevision.pipeline import analyze_image  # noqa: E402
from pilevision.synth import Camera, FrontLight, Scene, floor_covering_scene, render  # noqa: E402
from pilevision.synth.box import render_box  # noqa: E402
from pilevision.synth.overlays import letterbox, timestamp  # noqa: E402

CAM = Camera(width=1280, height=720)


def cases():
    sand = dict(material="sand", gamma_per_s=20.0, v_cm_s=9.0, angle_deg=39.0)
    r = render(Scene(**sand), CAM, seed=1)
    yield "backlit cell in a dark frame", "as it is", r.image, r.truth, {}
    r = render(floor_covering_scene(1.0), CAM, seed=2)
    yield ("pile over the whole floor", "as it is (corners inferred)", r.image, r.truth,
           {})
    o = timestamp(letterbox(render(Scene(**sand), CAM, seed=3), 40))
    ex = [tuple(int(round(v)) for v in rect) for rect in o.exclude]
    yield ("timestamp, letterbox bands", "--exclude x0,y0,x1,y1 (each)", o.image, o.truth,
           {"exclude": ex})
    r = render_box(Scene(**sand), CAM, seed=4)
    yield "transparent box, lit panel", "as it is", r.image, r.truth, {}
    sc = Scene(**sand, lighting="front",
               front=FrontLight(albedo=0.25, background="grey wall"))
    r = render_box(sc, CAM, seed=5)
    yield ("front-lit box, grey wall", "--lighting front (or auto)", r.image, r.truth,
           {"lighting": "front"})
    sc = Scene(**sand, lighting="front", front=FrontLight(albedo=0.9, background="room"))
    r = render(sc, CAM, seed=1)
    yield ("front-lit beads, the room behind", "--lighting front --corners ... (or --pick)",
           r.image, r.truth, {"lighting": "front", "corners": r.truth.corners_px})


def main():
    fig, axes = plt.subplots(2, 3, figsize=(10.5, 4.4), layout="constrained")
    for ax, (title, need, img, truth, kw) in zip(axes.flat, cases()):
        res = analyze_image(img, material="sand", response="srgb", gamma_per_s=20.0, **kw)
        v = res.fit.v_cm_s if res.ok else np.nan
        print(f"{title:32s} {res.status:7s} v {v:7.3f} (truth {truth.scene['v_cm_s']:.3f}) "
              f"angle {res.fit.angle_deg if res.ok else np.nan:7.3f} "
              f"(truth {truth.scene['angle_deg']:.3f})  {res.message if not res.ok else ''}")
        ax.imshow(img if img.ndim == 3 else img, cmap="gray")
        ax.set_title(f"{title}\n{need}", fontsize=8.5)
        ax.set_axis_off()
    out = Path(__file__).with_name("setups.png")
    fig.savefig(out, dpi=80)
    print(out)


if __name__ == "__main__":
    main()
