"""``pilevision synth``: render a still or a growing-pile video, with its truth."""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

from ..errors import OutputExistsError, PilevisionError

log = logging.getLogger("pilevision")


def add_parser(sub) -> None:
    from .app import add_common
    from .common import (
        _angle,
        _finite,
        _image_size,
        _nonneg,
        _pos_int,
        _positive,
        parse_cell_size,
        parse_response,
    )

    p = sub.add_parser(
        "synth", help="render a synthetic backlit pile (still or video) with its truth",
        description="Render what a camera in front of the backlit cell sees, from physical "
                    "parameters, and write the image (or video) with its ground truth "
                    "(JSON / CSV) beside it. Use it to check whether your camera resolves "
                    "the tail.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("out", help="output image (.jpg/.png) or, with --video, .mp4 file")
    g = p.add_argument_group("pile")
    g.add_argument("--material", default="sugar",
                   help="grain look and default angle/gamma: sugar, sand, glass, "
                        "glass-nonspherical, pmma")
    g.add_argument("--model", default="bcre",
                   choices=["wedge", "alonso-herrmann", "bcre", "bcre-growth"])
    g.add_argument("--angle", type=_angle, default=None, help="angle of repose (deg); "
                   "default: the material's")
    g.add_argument("--gamma", type=_positive, default=None, help="gamma (1/s); default: the "
                   "material's, else 20")
    g.add_argument("--v", type=_finite, default=11.5, help="rolling velocity v (cm/s)")
    g.add_argument("--u", type=_finite, default=0.0, help="front velocity u (cm/s)")
    g.add_argument("--l-e", type=_finite, default=0.5, help="Alonso-Herrmann length (cm)")
    g.add_argument("--h-m", type=_finite, default=15.0, help="peak height (cm)")
    g.add_argument("--x-p", type=_finite, default=4.0, help="peak position (cm)")
    g.add_argument("--cell-size", type=parse_cell_size, default=(45.0, 22.0), metavar="WxH",
                   help="inner cell size WxH (cm)")
    g.add_argument("--funnel-outlet-cm", type=_positive, default=None,
                   help="outlet height above the floor (cm); default the cell's top edge")
    g.add_argument("--no-stream", action="store_true", help="no falling stream")
    g.add_argument("--glare", action="store_true", help="add a faint glare streak")
    c = p.add_argument_group("camera")
    c.add_argument("--size", type=_image_size, default=(1920, 1080), metavar="WxH",
                   help="image size WxH (px)")
    c.add_argument("--rotation", type=_finite, default=1.5, help="in-plane rotation (deg)")
    c.add_argument("--keystone", type=_finite, default=0.03, help="horizontal keystone")
    c.add_argument("--blur", type=_nonneg, default=1.0, help="optics blur sigma (px)")
    c.add_argument("--noise", type=_finite, default=0.004, help="read noise (fraction)")
    c.add_argument("--photons", type=_finite, default=3000.0, help="electrons at full scale")
    c.add_argument("--response", type=parse_response, default="srgb",
                   help="linear, srgb or a gamma value")
    c.add_argument("--quality", type=int, default=90, help="JPEG quality")
    c.add_argument("--grey", action="store_true", help="grey instead of colour")
    c.add_argument("--bit-depth", type=int, default=8, choices=[8, 16])
    c.add_argument("--seed", type=int, default=0)
    v = p.add_argument_group("video (growing pile, constant flux)")
    v.add_argument("--video", action="store_true", help="write an H.264 MP4 of a growing pile")
    v.add_argument("--frames", type=_pos_int, default=30, help="number of frames")
    v.add_argument("--fps", type=_positive, default=5.0)
    v.add_argument("--h-m-start", type=_finite, default=5.0)
    v.add_argument("--h-m-end", type=_finite, default=15.0)
    v.add_argument("--law", default="32,4,9",
                   help="c0,g_eff,H_star of v^2/2 = c0 + g_eff max(H - H_star, 0) (default: "
                        "it levels off at H* = 9 cm, inside the H the default growth spans, "
                        "as the bundled sample)")
    v.add_argument("--frames-dir", default=None, help="also write the frames as JPEGs here")
    v.add_argument("--intermittent", action="store_true",
                   help="with --video: intermittent (stick-slip) growth, avalanches between "
                        "--theta-max and --theta-r; writes <stem>_events.csv too")
    v.add_argument("--theta-max", type=_angle, default=35.5,
                   help="mean maximum angle of stability (deg), --intermittent")
    v.add_argument("--theta-r", type=_angle, default=33.0,
                   help="mean angle after an avalanche (deg), --intermittent")
    v.add_argument("--flux-cm2-s", type=_positive, default=6.0,
                   help="poured flux: the area's growth rate (cm^2/s), --intermittent")
    add_common(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..fit.materials import get_material
    from ..synth import scenes as synth
    from .common import check_suffix

    out = Path(args.out)
    check_suffix(out, (".mp4", ".mkv", ".avi", ".mov") if args.video
                 else (".png", ".jpg", ".jpeg"), option="output")
    if not args.video and args.bit_depth == 16 and out.suffix.lower() != ".png":
        raise ValueError(f"{out}: --bit-depth 16 is written as PNG: name it .png")
    targets = [out]
    if args.intermittent and not args.video:
        raise ValueError("--intermittent needs --video")
    if args.video:
        stem = out.with_suffix("")
        targets += [Path(f"{stem}_truth.csv"), Path(f"{stem}_truth.json")]
        if args.intermittent:
            targets.append(Path(f"{stem}_events.csv"))
    else:
        targets.append(out.with_suffix(".json"))
    if not args.force:
        for t in targets:
            if t.exists():
                raise OutputExistsError(f"{t} exists: use --force to overwrite")
    w_cm, h_cm = args.cell_size
    w_px, h_px = args.size
    try:
        mat = get_material(args.material)    # the preset's angle and gamma are defaults
        angle = mat.angle_deg if args.angle is None else args.angle
        gamma = args.gamma
        if gamma is None:
            gamma = mat.gamma_per_s if math.isfinite(mat.gamma_per_s) else 20.0
        scene = synth.Scene(material=args.material.lower(), model=args.model, angle_deg=angle,
                            gamma_per_s=gamma, v_cm_s=args.v, u_cm_s=args.u, l_e_cm=args.l_e,
                            h_m_cm=args.h_m, x_p_cm=args.x_p, cell_w_cm=w_cm, cell_h_cm=h_cm,
                            funnel_outlet_h_cm=args.funnel_outlet_cm,
                            stream=not args.no_stream, glare=args.glare)
        fmt = "png" if out.suffix.lower() == ".png" or args.bit_depth == 16 else "jpeg"
        camera = synth.Camera(width=int(w_px), height=int(h_px), rotation_deg=args.rotation,
                              keystone=(args.keystone, 0.0), blur_px=args.blur,
                              noise=args.noise, photons=args.photons,
                              response=args.response, fmt=fmt,
                              jpeg_quality=args.quality, bit_depth=args.bit_depth,
                              colour=not args.grey)
        if args.video and args.intermittent:
            from ..synth.intermittent import StickSlip, render_intermittent
            cycle = StickSlip(theta_r_deg=args.theta_r, theta_max_deg=args.theta_max,
                              flux_cm2_s=args.flux_cm2_s)
            rows, events = render_intermittent(out, scene, camera, cycle,
                                               h_m_start_cm=args.h_m_start,
                                               n_frames=args.frames, fps=args.fps,
                                               seed=args.seed, frames_dir=args.frames_dir)
            if not args.quiet:
                print(f"wrote {out} ({len(rows)} frames, {len(events)} avalanches), "
                      f"{targets[1]} and {targets[3]}")
        elif args.video:
            try:
                c0, g_eff, h_star = (float(t) for t in args.law.split(","))
            except ValueError:
                raise ValueError(f"--law {args.law}: give three numbers c0,g_eff,H_star "
                                 "(e.g. 32,4,6)") from None
            rows = synth.render_growth(out, scene, camera,
                                       synth.GrowthLaw(c0, g_eff, h_star),
                                       h_m_start_cm=args.h_m_start, h_m_end_cm=args.h_m_end,
                                       n_frames=args.frames, fps=args.fps, seed=args.seed,
                                       frames_dir=args.frames_dir)
            if not args.quiet:
                print(f"wrote {out} ({len(rows)} frames) and {targets[1]}")
        else:
            path = synth.render(scene, camera, seed=args.seed).save(out)
            if not args.quiet:
                print(f"wrote {path} and {path.with_suffix('.json')}")
    except ValueError as exc:
        raise PilevisionError(str(exc)) from None
    return 0
