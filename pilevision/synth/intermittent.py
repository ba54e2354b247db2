"""Intermittent (stick-slip) growth of a pile, with its truth: per frame and per avalanche.

At low pour rates a pile grows in avalanches (Jaeger, Liu & Nagel, Phys. Rev. Lett. 62, 40
(1989)). :func:`stick_slip_states` makes the states of such a pile and
:func:`render_intermittent` renders them with the scenes' renderer
(:func:`pilevision.synth.scenes.render`).

The pile is the base scene's shape (its model right of the peak, a straight slope left of
it, the peak at a fixed ``x_p``) at a time-varying angle and peak height. Its area (the
integral of the profile above the floor) grows at the poured flux ``Q`` all the time,
avalanches included (an avalanche moves material, it does not make any):

stick
    The front stays where the last avalanche left it (its height-``h_ref`` crossing is
    fixed) while the poured grains steepen the flank from the angle the last avalanche
    left, about theta_r, until it reaches this cycle's maximum angle of stability (drawn
    around theta_max).
slip
    An avalanche of a drawn duration: the angle falls linearly in time to a drawn angle
    about theta_r, material leaves the upper flank and arrives lower down, the front
    advances.

The thresholds, the relaxed angles and the durations are drawn independently per event,
so the waiting times and drops vary from event to event (not periodic).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from .._version import __version__
from ..fit.models import s_of_h
from .scenes import Camera, Scene, encode_video, pile_height

__all__ = ["StickSlip", "EVENT_TRUTH_COLUMNS", "stick_slip_states", "area_moved_cm2",
           "pile_area_cm2", "render_intermittent"]

#: columns of the event truth table (those of ``tables.AVALANCHE_COLUMNS`` it can give)
EVENT_TRUTH_COLUMNS = ("event_id", "start_frame", "end_frame", "start_time_s", "end_time_s",
                       "duration_s", "angle_before_deg", "angle_after_deg", "drop_deg",
                       "area_moved_cm2", "front_advance_cm", "waiting_time_s")


@dataclass(frozen=True)
class StickSlip:
    """The avalanche cycle of an intermittently growing pile.

    Parameters
    ----------
    theta_r_deg, theta_r_sd_deg : float
        Mean and spread of the angle an avalanche leaves (deg).
    theta_max_deg, theta_max_sd_deg : float
        Mean and spread of the maximum angle of stability, where an avalanche starts (deg).
    min_drop_deg : float
        Smallest drop drawn (a threshold is redrawn until it exceeds the angle by this).
    flux_cm2_s : float
        Poured flux Q: the area's growth rate (cm^2/s).
    duration_s, duration_sd_s : float
        Mean and spread of an avalanche's duration (s; at least 0.05 s).
    h_ref_cm : float
        Height at which the front's position is taken (cm).
    """

    theta_r_deg: float = 33.0
    theta_r_sd_deg: float = 0.4
    theta_max_deg: float = 35.5
    theta_max_sd_deg: float = 0.7
    min_drop_deg: float = 0.8
    flux_cm2_s: float = 6.0
    duration_s: float = 0.4
    duration_sd_s: float = 0.12
    h_ref_cm: float = 1.0

    def __post_init__(self):
        if not 0 < self.theta_r_deg < self.theta_max_deg < 80:
            raise ValueError(f"need 0 < theta_r_deg < theta_max_deg < 80, got "
                             f"{self.theta_r_deg}, {self.theta_max_deg}")
        if not self.flux_cm2_s > 0:
            raise ValueError(f"flux_cm2_s must be positive, got {self.flux_cm2_s}")
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be positive, got {self.duration_s}")
        if min(self.theta_r_sd_deg, self.theta_max_sd_deg, self.duration_sd_s,
               self.min_drop_deg) < 0:
            raise ValueError("spreads and min_drop_deg must be >= 0")


def _scene(base: Scene, h_m: float, angle: float) -> Scene:
    return dataclasses.replace(base, h_m_cm=float(h_m), angle_deg=float(angle))


def pile_area_cm2(scene: Scene, n: int = 9001) -> float:
    """Area (cm^2) between the scene's true surface and the floor, over the cell."""
    xs = np.linspace(0.0, scene.cell_w_cm, n)
    return float(np.trapezoid(pile_height(xs, scene), xs))


def area_moved_cm2(before: Scene, after: Scene, n: int = 9001) -> float:
    """Area (cm^2) the surface of ``after`` lies below that of ``before``: the material
    that left the upper flank (the definition ``avalanches.csv`` measures)."""
    xs = np.linspace(0.0, before.cell_w_cm, n)
    d = pile_height(xs, before) - pile_height(xs, after)
    return float(np.trapezoid(np.clip(d, 0.0, None), xs))


def _front(scene: Scene, h_ref: float) -> float:
    return scene.x_p_cm + float(s_of_h(h_ref, h_m=scene.h_m_cm, t_r=scene.t_r, a=scene.a_cm))


def _h_m_for_area(base, angle, area, hi):
    return brentq(lambda hm: pile_area_cm2(_scene(base, hm, angle)) - area, 0.3, hi,
                  xtol=1e-10)


def _h_m_for_front(base, angle, x_ref, h_ref, hi):
    return brentq(lambda hm: _front(_scene(base, hm, angle), h_ref) - x_ref,
                  h_ref * 1.0001, hi, xtol=1e-11)


def _stick_angle(base, area, x_ref, h_ref, lo, hi_angle, hi):
    """Angle (and h_m) of the pile of ``area`` whose front stays at ``x_ref``."""
    def f(angle):
        hm = _h_m_for_front(base, angle, x_ref, h_ref, hi)
        return pile_area_cm2(_scene(base, hm, angle)) - area
    ang = brentq(f, lo, hi_angle, xtol=1e-9)
    return ang, _h_m_for_front(base, ang, x_ref, h_ref, hi)


def _draw_events(cycle: StickSlip, rng, duration_total: float, base, area0, angle, h_ref,
                 hi):
    """The avalanches starting in [0, duration_total] of a pile of area ``area0`` at
    ``angle`` at t = 0: dicts of start/end times, angles, fronts and peak heights (stick
    phases in between, front fixed)."""
    events = []
    hm0 = _h_m_for_area(base, angle, area0, hi)
    x_ref = _front(_scene(base, hm0, angle), h_ref)
    Q = cycle.flux_cm2_s
    while True:
        thr = -math.inf
        while thr < angle + cycle.min_drop_deg:
            thr = cycle.theta_max_deg + cycle.theta_max_sd_deg * rng.standard_normal()
        hm = _h_m_for_front(base, thr, x_ref, h_ref, hi)
        t0 = (pile_area_cm2(_scene(base, hm, thr)) - area0) / Q
        after = math.inf
        while after > thr - cycle.min_drop_deg:
            after = cycle.theta_r_deg + cycle.theta_r_sd_deg * rng.standard_normal()
        dur = max(cycle.duration_s + cycle.duration_sd_s * rng.standard_normal(), 0.05)
        if t0 > duration_total:
            break
        t1 = t0 + dur
        hm1 = _h_m_for_area(base, after, area0 + Q * t1, hi)
        x1 = _front(_scene(base, hm1, after), h_ref)
        events.append({"t0": t0, "t1": t1, "a0": thr, "a1": after, "x_ref0": x_ref,
                       "x_ref1": x1, "hm0": hm, "hm1": hm1})
        angle, x_ref = after, x1
        if t1 > duration_total:
            break
    return events


def stick_slip_states(base: Scene, cycle: StickSlip, *, h_m_start_cm: float,
                      n_frames: int, fps: float, seed: int = 0) -> tuple[list, list]:
    """States of an intermittently growing pile, per frame, and its avalanches.

    Parameters
    ----------
    base : Scene
        The pile's look and shape model (its ``angle_deg`` and ``h_m_cm`` are replaced).
    cycle : StickSlip
    h_m_start_cm : float
        Peak height at t = 0, at the first relaxed angle (cm).
    n_frames, fps : int, float
    seed : int
        Seeds the thresholds, relaxed angles and durations.

    Returns
    -------
    rows : list of dict
        Per frame: frame, time_s, h_m_cm, angle_deg, area_cm2, x_ref_cm (front at
        ``h_ref_cm``), H_cm, v_cm_s, a_cm, gamma_per_s, x_p_cm, Q_cm2_s, phase ("stick"
        or "slip"), event_id (-1 in a stick phase).
    events : list of dict
        Per avalanche that starts within the video: :data:`EVENT_TRUTH_COLUMNS`.
        ``start_frame`` is the last frame at or before its start, ``end_frame`` the first
        at or after its end (beyond the last frame for an avalanche still running then);
        ``waiting_time_s`` the time since the previous avalanche ended (NaN for the first).
    """
    if n_frames < 1 or not fps > 0:
        raise ValueError(f"need n_frames >= 1 and fps > 0, got {n_frames}, {fps}")
    rng = np.random.default_rng(seed)
    h_ref = cycle.h_ref_cm
    hi = base.cell_h_cm - 0.05
    Q = cycle.flux_cm2_s
    times = np.arange(n_frames) / fps
    total = float(times[-1])
    a_start = cycle.theta_r_deg + cycle.theta_r_sd_deg * rng.standard_normal()
    area0 = pile_area_cm2(_scene(base, h_m_start_cm, a_start))
    try:
        events = _draw_events(cycle, rng, total, base, area0, a_start, h_ref, hi)
    except ValueError:
        events = None
    if events is None:
        raise ValueError(f"the pile outgrows the {base.cell_w_cm:g} x {base.cell_h_cm:g} cm "
                         f"cell within {total:g} s at {Q:g} cm^2/s: give fewer frames, a "
                         "lower flux or a lower start")
    try:
        return _states(base, cycle, events, times, area0, a_start, h_ref, hi, fps)
    except ValueError:
        raise ValueError(f"the pile outgrows the {base.cell_w_cm:g} x {base.cell_h_cm:g} cm "
                         f"cell within {total:g} s at {Q:g} cm^2/s: give fewer frames, a "
                         "lower flux or a lower start") from None


def _states(base, cycle, events, times, area0, a_start, h_ref, hi, fps):
    Q = cycle.flux_cm2_s
    rows = []
    for i, t in enumerate(times):
        area = area0 + Q * t
        k_prev = [k for k, e in enumerate(events) if e["t0"] <= t]
        if k_prev and t < events[k_prev[-1]]["t1"]:
            e = events[k_prev[-1]]
            ang = e["a0"] + (e["a1"] - e["a0"]) * (t - e["t0"]) / (e["t1"] - e["t0"])
            hm = _h_m_for_area(base, ang, area, hi)
            phase, eid = "slip", k_prev[-1]
        else:
            if not events:     # no avalanche at all: the first relaxed angle, growing
                ang = a_start
                hm = _h_m_for_area(base, ang, area, hi)
            else:
                k = k_prev[-1] if k_prev else -1
                x_ref, lo = ((events[k]["x_ref1"], events[k]["a1"]) if k >= 0
                             else (events[0]["x_ref0"], a_start))
                up = events[k + 1]["a0"] if k + 1 < len(events) else lo + 15.0
                ang, hm = _stick_angle(base, area, x_ref, h_ref, lo - 1e-6, up + 1e-6, hi)
            phase, eid = "stick", -1
        sc = _scene(base, hm, ang)
        rows.append({"frame": i, "time_s": float(t), "h_m_cm": sc.h_m_cm,
                     "angle_deg": sc.angle_deg, "area_cm2": pile_area_cm2(sc),
                     "x_ref_cm": _front(sc, h_ref), "H_cm": base.outlet_h_cm - sc.h_m_cm,
                     "v_cm_s": sc.v_cm_s, "a_cm": sc.a_cm, "gamma_per_s": sc.gamma_per_s,
                     "x_p_cm": sc.x_p_cm, "Q_cm2_s": Q, "phase": phase, "event_id": eid})
    out = []
    prev_end = math.nan
    for k, e in enumerate(events):
        before, after = _scene(base, e["hm0"], e["a0"]), _scene(base, e["hm1"], e["a1"])
        out.append({"event_id": k,
                    "start_frame": int(math.floor(e["t0"] * fps + 1e-9)),
                    "end_frame": int(math.ceil(e["t1"] * fps - 1e-9)),
                    "start_time_s": e["t0"], "end_time_s": e["t1"],
                    "duration_s": e["t1"] - e["t0"], "angle_before_deg": e["a0"],
                    "angle_after_deg": e["a1"], "drop_deg": e["a0"] - e["a1"],
                    "area_moved_cm2": area_moved_cm2(before, after),
                    "front_advance_cm": e["x_ref1"] - e["x_ref0"],
                    "waiting_time_s": e["t0"] - prev_end})
        prev_end = e["t1"]
    return rows, out


def render_intermittent(out_video, base: Scene | None = None, camera: Camera | None = None,
                        cycle: StickSlip | None = None, *, h_m_start_cm: float = 9.0,
                        n_frames: int = 200, fps: float = 12.0, seed: int = 0,
                        frames_dir=None, crf: int = 18) -> tuple[list, list]:
    """Render an intermittently growing pile as an H.264 MP4 (and optionally JPEGs).

    Writes ``out_video``, ``<stem>_truth.csv`` (per frame, see :func:`stick_slip_states`),
    ``<stem>_events.csv`` (per avalanche, :data:`EVENT_TRUTH_COLUMNS`) and
    ``<stem>_truth.json`` (scene, camera, cycle). Each frame passes through JPEG (q 90)
    before H.264, as :func:`pilevision.synth.scenes.render_growth` does.

    Returns
    -------
    rows, events : lists of dict
    """
    import pandas as pd

    base = base or Scene(material="sand", angle_deg=33.0, gamma_per_s=20.0, v_cm_s=10.0)
    camera = camera or Camera(width=640, height=360)
    cycle = cycle or StickSlip()
    if camera.width % 2 or camera.height % 2:
        raise ValueError("video width and height must be even")
    rows, events = stick_slip_states(base, cycle, h_m_start_cm=h_m_start_cm,
                                     n_frames=n_frames, fps=fps, seed=seed)
    out_video = Path(out_video)
    encode_video(out_video, camera,
                 ((r["frame"], _scene(base, r["h_m_cm"], r["angle_deg"])) for r in rows),
                 fps=fps, seed=seed, crf=crf, frames_dir=frames_dir)
    stem = out_video.with_suffix("")
    pd.DataFrame(rows).to_csv(f"{stem}_truth.csv", index=False, float_format="%.9g")
    pd.DataFrame(events, columns=list(EVENT_TRUTH_COLUMNS)).to_csv(
        f"{stem}_events.csv", index=False, float_format="%.9g")
    meta = {"scene": dataclasses.asdict(base), "camera": dataclasses.asdict(camera),
            "cycle": dataclasses.asdict(cycle), "fps": fps, "n_frames": n_frames,
            "seed": seed, "h_m_start_cm": h_m_start_cm, "n_events": len(events),
            "pilevision_version": __version__}
    Path(f"{stem}_truth.json").write_text(json.dumps(meta, indent=1))
    return rows, events
