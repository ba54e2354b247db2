"""Accuracy of the avalanches, Q and R_m against the renderer's truth (issue 23's figures).

Renders (or reuses, in ``--work``) the scenes of ``tests/growth/test_avalanches.py``, runs
``pilevision batch`` on them and prints:

1. intermittent render (640x360 unless ``--size``, 12 frames/s, 220 frames): recall and
   precision of the events with a drop >= 3 per-frame errors, the largest start/end frame
   offsets, the median |error| of the angles before/after and of the area moved
   (relative);
2. the truth's angles with Gaussian noise of 0.03 deg (drops of 2-20 errors, 3 x 450
   frames at 15 frames/s): recall and precision;
3. steady growth (640x360, 10 frames/s, 40 frames): Q's median against the truth over
   the centred windows, and the share of R_m within 1 and 2 stated errors where
   u >= 0.05 v.

Run: ``python benchmarks/accuracy_avalanches.py --work /tmp/aval_acc`` (``--size 1280x720``
for 720p).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "growth"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="/tmp/aval_acc")
    ap.add_argument("--size", default="640x360", help="render size WxH (both scenes)")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    import test_avalanches as T

    from pilevision.cli.app import main as cli
    from pilevision.growth.analysis import front_velocity
    from pilevision.growth.avalanches import find_avalanches
    from pilevision.synth import Camera, GrowthLaw, Scene, render_growth
    from pilevision.synth.intermittent import StickSlip, render_intermittent, stick_slip_states

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    if not (work / "ss_events.csv").is_file():
        render_intermittent(work / "ss.mp4", T.BASE, Camera(width=w, height=h),
                            StickSlip(), h_m_start_cm=8.5, n_frames=220, fps=12.0, seed=4)
    if not (work / "run" / "avalanches.csv").is_file():
        cli(["batch", str(work / "ss.mp4"), "--out", str(work / "run"), "--material",
             "sand", "--workers", "2", "-q", "--force"])
    frames = pd.read_csv(work / "run" / "frames.csv")
    rows = pd.read_csv(work / "ss_truth.csv")
    truth = pd.read_csv(work / "ss_events.csv")
    truth = truth[truth.end_frame <= rows.frame.max()]
    found = pd.read_csv(work / "run" / "avalanches.csv")
    sigma = float(np.median(frames.angle_err_deg))
    recall, precision, pairs = T._matched_stats(found, truth, sigma)
    f = found.loc[[i for i, _ in pairs]].reset_index(drop=True)
    t = truth.loc[[j for _, j in pairs]].reset_index(drop=True)
    print(f"1. intermittent render: {len(truth)} events (drops {truth.drop_deg.min():.2f}-"
          f"{truth.drop_deg.max():.2f} deg; per-frame error {sigma:.3f} deg), {len(found)} "
          f"found: recall {recall:.3f}, precision {precision:.3f}; start/end offsets max "
          f"{(f.start_frame - t.start_frame).abs().max()}/"
          f"{(f.end_frame - t.end_frame).abs().max()} frames; median |angle error| "
          f"before {(f.angle_before_deg - t.angle_before_deg).abs().median():.4f}, after "
          f"{(f.angle_after_deg - t.angle_after_deg).abs().median():.4f} deg; area moved "
          f"median |rel error| "
          f"{((f.area_moved_cm2 - t.area_moved_cm2) / t.area_moved_cm2).abs().median():.3f}"
          f" (max {((f.area_moved_cm2 - t.area_moved_cm2) / t.area_moved_cm2).abs().max():.3f})")

    cyc = StickSlip(theta_r_deg=33.0, theta_r_sd_deg=0.1, theta_max_deg=33.35,
                    theta_max_sd_deg=0.15, min_drop_deg=0.06, flux_cm2_s=2.0)
    hits = n_big = n_found = n_pairs = 0
    for seed in range(3):
        r, ev = stick_slip_states(T.BASE, cyc, h_m_start_cm=8.5, n_frames=450, fps=15.0,
                                  seed=seed)
        r, ev = pd.DataFrame(r), pd.DataFrame(ev)
        ev = ev[ev.end_frame <= r.frame.max()]
        rng = np.random.default_rng(seed + 10)
        fd = find_avalanches(T._table(r.angle_deg + rng.normal(0, 0.03, len(r)), 0.03,
                                      r.time_s)).table
        _, _, pr = T._matched_stats(fd, ev, 0.03)
        big = ev[ev.drop_deg >= 0.09]
        n_big += len(big)
        hits += len({j for _, j in pr} & set(big.index))
        n_found += len(fd)
        n_pairs += len(pr)
    print(f"2. noisy truth angles: {n_big} events >= 3 errors, recall {hits / n_big:.3f}; "
          f"{n_found} found, precision {n_pairs / n_found:.3f}")

    base = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, x_p_cm=4.0)
    if not (work / "g_truth.csv").is_file():
        render_growth(work / "g.mp4", base, Camera(width=w, height=h), GrowthLaw(),
                      h_m_start_cm=6.0, h_m_end_cm=14.0, n_frames=40, fps=10.0, seed=2)
    if not (work / "grun" / "frames.csv").is_file():
        cli(["batch", str(work / "g.mp4"), "--out", str(work / "grun"), "--material",
             "sand", "--workers", "2", "-q", "--force"])
    fr = pd.read_csv(work / "grun" / "frames.csv")
    tr = pd.read_csv(work / "g_truth.csv")
    q_true = (tr.area_cm2.iloc[-1] - tr.area_cm2.iloc[0]) / tr.time_s.iloc[-1]
    q = np.median(fr.Q_cm2_s.to_numpy()[3:-3])
    tt = fr.copy()
    tt["x_p_fit_cm"], tt["h_m_cm"] = tr.x_p_cm, tr.h_m_cm
    tt["angle_deg"], tt["a_cm"] = tr.angle_deg, tr.a_cm
    u_true = front_velocity(tt).to_numpy()
    r_true = tr.h_m_cm.to_numpy() * u_true / (tr.v_cm_s.to_numpy() - u_true)
    m = np.isfinite(fr.R_m_cm) & (u_true >= 0.05 * tr.v_cm_s.to_numpy())
    z = ((fr.R_m_cm - r_true).abs() / fr.R_m_err_cm)[m]
    print(f"3. steady growth: Q {q:.4f} against {q_true:.4f} cm^2/s "
          f"({100 * (q / q_true - 1):+.2f} %); R_m ({m.sum()} frames, median "
          f"{np.median(fr.R_m_cm[m]):.3g} cm, median error {np.median(fr.R_m_err_cm[m]):.2g}"
          f" cm): {np.mean(z <= 1):.2f} within 1 error, {np.mean(z <= 2):.2f} within 2")


if __name__ == "__main__":
    main()
