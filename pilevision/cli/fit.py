"""``pilevision fit IMAGE [IMAGE ...]``: fit the surface shape of photographs."""

from __future__ import annotations

import logging
import math
import sys
from pathlib import Path

import numpy as np

from .._atomic import atomic_savefig, atomic_write_text
from .._format import pm
from .._json import dumps, json_clean
from ..errors import OutputExistsError

log = logging.getLogger("pilevision")

#: keys of one ``--json`` object, in order
JSON_KEYS = ("source", "status", "message", "model", "material", "gamma_per_s", "h_m_cm",
             "x_peak_cm", "x_p_fit_cm", "angle_deg", "angle_err_deg", "angle_fixed",
             "wedge_angle_deg", "wedge_angle_err_deg", "model_misfit",
             "tail_length_cm", "tail_length_err_cm", "a_cm", "a_err_cm", "v_cm_s",
             "v_err_cm_s", "uncertainty", "h_m_err_cm", "H_cm", "H_err_cm", "funnel_outlet_cm",
             "funnel_outlet_assumed",
             "rms_residual_cm", "n_points", "has_tail", "delta_aic_tail", "px_per_cm",
             "calibration_method", "corners_px", "corners_err_px", "corners_inferred",
             "flags", "pilevision_version")


def add_parser(sub) -> None:
    from .app import add_common
    from .common import add_frame_options

    p = sub.add_parser(
        "fit", help="fit the surface shape of one or more photographs",
        description="Find the cell, extract the pile's surface in cm and fit a surface-shape "
                    "model (the angle of repose is fitted unless --angle fixes it; a "
                    "material preset's angle is only the starting value).")
    p.add_argument("images", nargs="+", metavar="IMAGE", help="photographs of the pile")
    add_frame_options(p)
    p.add_argument("--json", action="store_true",
                   help="one JSON object per image (JSON Lines) on stdout")
    p.add_argument("--plot", metavar="FILE.png",
                   help="the fit overlaid on the photo (with several images the image "
                        "name is appended to FILE)")
    p.add_argument("--profile-csv", metavar="FILE",
                   help="the extracted surface (x_cm, h_cm, quality, valid, on_floor); with "
                        "several images the image name is appended")
    add_common(p)
    p.set_defaults(func=run)


def _per_image(path: str | None, src: str, several: bool) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if several:
        p = p.with_name(f"{p.stem}_{Path(src).stem}{p.suffix}")
    return p


def result_json(res) -> dict:
    """The ``--json`` object of one FrameResult (NaN as null)."""
    row = res.to_row()
    fit = res.fit
    d = {"source": res.source, "status": res.status, "message": res.message,
         "model": res.model, "material": res.material, "gamma_per_s": res.gamma_per_s,
         **{k: row.get(k) for k in ("h_m_cm", "x_peak_cm", "x_p_fit_cm", "angle_deg",
                                    "angle_err_deg", "wedge_angle_deg",
                                    "wedge_angle_err_deg", "tail_length_cm",
                                    "tail_length_err_cm",
                                    "a_cm", "v_cm_s", "v_err_cm_s", "H_cm",
                                    "rms_residual_cm", "n_points", "has_tail",
                                    "px_per_cm")},
         "funnel_outlet_cm": res.funnel_outlet_cm,
         "funnel_outlet_assumed": res.funnel_outlet_assumed,
         "h_m_err_cm": getattr(res, "h_m_err_cm", math.nan),
         "H_err_cm": getattr(res, "H_err_cm", math.nan),
         "angle_fixed": res.options.get("angle_deg") is not None,
         "a_err_cm": getattr(fit, "a_err_cm", math.nan) if fit is not None else math.nan,
         "delta_aic_tail": getattr(fit, "delta_aic_tail", math.nan) if fit else math.nan,
         "uncertainty": getattr(fit, "uncertainty", None) if fit is not None else None,
         "calibration_method": res.calibration.method if res.calibration else None,
         "model_misfit": bool(fit is not None and "model_misfit" in fit.flags),
         "flags": list(res.flags)}
    cal = res.calibration
    if cal is not None:          # the corners (TL, TR, BR, BL), their 1-sigma, which inferred
        err = getattr(cal, "corners_err_px", None)
        d["corners_px"] = np.asarray(cal.corners_px).tolist()
        d["corners_err_px"] = None if err is None else np.asarray(err).tolist()
        d["corners_inferred"] = list(getattr(cal, "corners_inferred", ()))
    from .._version import __version__
    d["pilevision_version"] = __version__
    return {k: json_clean(d.get(k)) for k in JSON_KEYS}


def _table(res) -> str:
    r = res.to_row()
    angle_fixed = res.options.get("angle_deg") is not None
    fixed = "angle fixed" if angle_fixed else "angle fitted"

    gamma = res.gamma_per_s
    ah = res.model == "alonso-herrmann"      # a = l_e tan(theta), no v
    v_note = ("(alonso-herrmann has no rolling velocity: fit --model bcre for v)" if ah
              else "(a wedge has no tail, hence no v)" if res.model == "wedge"
              else f"(gamma = {gamma:g} /s assumed; v scales with it)" if math.isfinite(gamma)
              else "(gamma unknown: give --gamma" + (
                  f"; the {res.material} preset has none)" if res.material else
                  " or --material)"))
    h_note = ("(outlet assumed at the cell's top edge; set --funnel-outlet-cm)"
              if res.funnel_outlet_assumed else
              f"(outlet found in the image at {res.funnel_outlet_cm:.2f} cm)"
              if any(getattr(f, "code", None) == "outlet_measured" for f in res.flags) else
              f"(outlet at {res.funnel_outlet_cm:g} cm)")
    tail = r["has_tail"]
    tail_s = "n/a" if not isinstance(tail, bool) else ("yes" if tail else "no")
    dA = getattr(res.fit, "delta_aic_tail", math.nan)
    lines = [
        f"{res.source}  [{res.model}, {res.material or 'no material preset'}, {fixed}]",
        f"  peak h_m          {r['h_m_cm']:.3f} cm   at x = {r['x_peak_cm']:.2f} cm"
        " (from the profile)",
        f"  angle of repose   {pm(r['angle_deg'], r['angle_err_deg'], 2, fixed=angle_fixed)} deg",
        *([f"  wedge's angle     {pm(r['wedge_angle_deg'], r['wedge_angle_err_deg'], 2)} deg"
           " (a straight flank on the same points)"]
          if res.model != "wedge" and math.isfinite(r["wedge_angle_deg"]) else []),
        *([f"  model misfit      {res.fit.message}"]
          if res.fit is not None and "model_misfit" in res.fit.flags else []),
        f"  tail length l_e   {pm(r['tail_length_cm'], r['tail_length_err_cm'], 3)} cm",
        (f"  a = l_e tan(th)   {r['a_cm']:.3f} cm" if ah else
         f"  a = (v-u)/gamma   {r['a_cm']:.3f} cm" if res.model == "bcre-growth" else
         f"  a = v/gamma       {r['a_cm']:.3f} cm"),
        f"  v                 {pm(r['v_cm_s'], r['v_err_cm_s'], 2)} cm/s  {v_note}",
        *([f"  uncertainties     moving-block bootstrap, {res.options['bootstrap']} refits"]
          if getattr(res.fit, "uncertainty", "") == "bootstrap" else []),
        f"  H                 {r['H_cm']:.2f} cm  {h_note}",
        f"  rms residual      {r['rms_residual_cm'] * 10:.3f} mm over {r['n_points']} points",
        f"  curved tail       {tail_s}" + (f"  (AIC of wedge - AIC with tail = {dA:.1f})"
                                           if math.isfinite(dA) else ""),
        f"  scale             {r['px_per_cm']:.2f} px/cm",
    ]
    shown = [f for f in res.flags                 # (the H line says where the outlet is)
             if getattr(f, "code", None) not in ("outlet_assumed", "outlet_measured")]
    if shown:
        lines.append(f"  flags             {', '.join(shown)}")
    return "\n".join(lines)


def run(args) -> int:
    from ..io.images import read_image
    from ..pipeline import analyze_image
    from .common import (
        PLOT_SUFFIXES,
        calibration_file_from_args,
        check_suffix,
        cli_words,
        frame_options_from_args,
    )

    options = frame_options_from_args(args)
    calibration = calibration_file_from_args(args)
    if args.plot:
        check_suffix(args.plot, PLOT_SUFFIXES)
    several = len(args.images) > 1
    outputs = []
    by_path: dict = {}
    for src in args.images:
        for opt in (args.plot, args.profile_csv):
            p = _per_image(opt, src, several)
            if p is not None:
                if p in by_path:
                    raise OutputExistsError(f"{by_path[p]} and {src} would both write {p}: "
                                            "give images with different names")
                by_path[p] = src
                outputs.append(p)
    if not args.force:
        for p in outputs:
            if p.exists():
                raise OutputExistsError(f"{p} exists: use --force to overwrite")
    from .._compile import prepare
    from .._startup import settle_gc
    prepare("fit")                  # a new install: say so and compile, in parallel
    n_failed = 0
    for src in args.images:
        res = analyze_image(src, options, calibration=calibration)
        settle_gc()                 # (the start-up's objects: made by the first frame)
        if not res.ok:
            n_failed += 1
            print(f"pilevision: error: {cli_words(res.message)}", file=sys.stderr)
        if args.json:
            print(dumps(result_json(res)), flush=True)
        elif res.ok:
            print(_table(res), flush=True)
        plot = _per_image(args.plot, src, several)
        if plot is not None and res.calibration is not None and res.profile is not None:
            from ..report.overlay import plot_fit_overlay
            fig = plot_fit_overlay(read_image(src), res)
            atomic_savefig(fig, plot, dpi=130)
            log.info("wrote %s", plot)
        pcsv = _per_image(args.profile_csv, src, several)
        if pcsv is not None and res.profile is not None:
            atomic_write_text(pcsv, res.profile.to_frame().to_csv(index=False,
                                                                   float_format="%.6g"))
            log.info("wrote %s", pcsv)
    return 1 if n_failed else 0
