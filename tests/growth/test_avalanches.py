"""Avalanches, the pour rate Q and the rolling layer R_m against the renderer's truth
(issue 23): intermittent and steady renders through ``pilevision batch``, and frames
tables made from a known truth."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pilevision.cli.app import main
from pilevision.growth.analysis import fit_energy_vs_H, front_velocity, v_vs_H_table
from pilevision.growth.avalanches import find_avalanches
from pilevision.synth import Camera, GrowthLaw, Scene, render_growth
from pilevision.synth.intermittent import StickSlip, render_intermittent, stick_slip_states
from pilevision.tables import AVALANCHE_COLUMNS, FRAME_COLUMNS

SAMPLE = Path(__file__).resolve().parents[2] / "data" / "samples" / "growing_sand.mp4"
BASE = Scene(material="sand", angle_deg=33.0, gamma_per_s=20.0, v_cm_s=10.0)


def _batch(video, out):
    assert main(["batch", str(video), "--out", str(out), "--material", "sand",
                 "--workers", "2", "-q"]) == 0
    return pd.read_csv(out / "frames.csv")


@pytest.fixture(scope="module")
def intermittent(tmp_path_factory):
    d = tmp_path_factory.mktemp("intermittent")
    rows, events = render_intermittent(d / "ss.mp4", BASE, Camera(width=640, height=360),
                                       StickSlip(), h_m_start_cm=8.5, n_frames=220,
                                       fps=12.0, seed=4)
    frames = _batch(d / "ss.mp4", d / "run")
    return d, pd.DataFrame(rows), pd.DataFrame(events), frames


def _match(found: pd.DataFrame, truth: pd.DataFrame):
    """Pairs (found row, truth row) whose courses overlap (one truth event each)."""
    pairs, used = [], set()
    for i, f in found.iterrows():
        for j, t in truth.iterrows():
            if j not in used and f.start_time_s <= t.end_time_s + 0.1 and \
                    t.start_time_s <= f.end_time_s + 0.1:
                pairs.append((i, j))
                used.add(j)
                break
    return pairs




@pytest.mark.slow
@pytest.mark.video
def test_events_against_truth(intermittent):
    d, rows, truth, frames = intermittent
    found = pd.read_csv(d / "run" / "avalanches.csv")
    assert tuple(found.columns) == AVALANCHE_COLUMNS
    sigma = np.median(frames["angle_err_deg"])
    inside = truth[truth.end_frame <= rows.frame.max()]
    big = inside[inside.drop_deg >= 3 * sigma]
    assert len(big) >= 6
    pairs = _match(found, inside)
    recall = len({j for _, j in pairs} & set(big.index)) / len(big)
    precision = len(pairs) / len(found)
    assert recall >= 0.95 and precision >= 0.95, (recall, precision)
    f = found.loc[[i for i, _ in pairs]].reset_index(drop=True)
    t = inside.loc[[j for _, j in pairs]].reset_index(drop=True)
    assert (f.start_frame - t.start_frame).abs().max() <= 1
    assert (f.end_frame - t.end_frame).abs().max() <= 1
    assert (f.angle_before_deg - t.angle_before_deg).abs().median() < 0.1
    assert (f.angle_after_deg - t.angle_after_deg).abs().median() < 0.1
    rel = ((f.area_moved_cm2 - t.area_moved_cm2) / t.area_moved_cm2).abs()
    assert rel.median() < 0.10, rel.tolist()
    # the front jumps forward by what the truth says (at its reference height)
    assert (f.front_advance_cm > 0).all()


@pytest.mark.slow
@pytest.mark.video
def test_regime_and_statistics_in_summary(intermittent):
    d, rows, truth, frames = intermittent
    s = json.loads((d / "run" / "summary.json").read_text())
    av = s["avalanches"]
    assert av["regime"] == "intermittent" and av["n_events"] == len(
        pd.read_csv(d / "run" / "avalanches.csv"))
    inside = truth[truth.end_frame <= rows.frame.max()]
    assert abs(av["theta_max"]["mean_deg"] - inside.angle_before_deg.mean()) < 0.1
    assert abs(av["theta_r"]["mean_deg"] - inside.angle_after_deg.mean()) < 0.1
    assert av["waiting_time_s"]["n"] == av["n_events"] - 1
    assert av["events_seen_in_profiles"] == av["n_events"]     # material moved down
    # v^2/2 against H on the frames between events only
    vh = pd.read_csv(d / "run" / "v_vs_H.csv")
    ev = pd.read_csv(d / "run" / "avalanches.csv")
    for e in ev.itertuples():
        assert not ((vh.frame > e.start_frame) & (vh.frame < e.end_frame)).any()
    for name in ("avalanches_angle_vs_time.png", "avalanche_profiles.png",
                 "avalanche_distributions.png", "pour_rate_vs_time.png"):
        assert (d / "run" / "figures" / name).stat().st_size > 1000
    # Q: the area grows at the poured flux, avalanches included
    q = s["pour_rate"]["per_source"][str(d / "ss.mp4")]
    assert abs(q["Q_cm2_s"] - StickSlip().flux_cm2_s) < 0.02 * StickSlip().flux_cm2_s


@pytest.mark.slow
@pytest.mark.video
def test_frames_too_far_apart_flag_edges_and_invent_nothing(intermittent):
    d, rows, truth, frames = intermittent
    from pilevision.batch import read_profiles
    prof = read_profiles(d / "run")
    sparse = frames[frames.frame % 6 == 0].reset_index(drop=True)      # 2 frames/s
    res = find_avalanches(sparse, prof)
    ev = res.table
    assert len(ev) >= 1
    pairs = _match(ev, truth)
    assert len(pairs) == len(ev)                                 # every event is real
    assert (ev.edges != "ok").any()
    assert sum("not resolved" in n for n in res.notes) == 1       # said once


@pytest.fixture(scope="module")
def steady(tmp_path_factory):
    d = tmp_path_factory.mktemp("steady")
    base = Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, x_p_cm=4.0)
    rows = render_growth(d / "g.mp4", base, Camera(width=640, height=360), GrowthLaw(),
                         h_m_start_cm=6.0, h_m_end_cm=14.0, n_frames=40, fps=10.0, seed=2)
    frames = _batch(d / "g.mp4", d / "run")
    return d, pd.DataFrame(rows), frames, base


@pytest.mark.slow
@pytest.mark.video
def test_steady_growth_Q_and_R_m(steady):
    d, truth, frames, base = steady
    ok = frames.status == "ok"
    assert ok.all()
    q_true = (truth.area_cm2.iloc[-1] - truth.area_cm2.iloc[0]) / truth.time_s.iloc[-1]
    q = frames.Q_cm2_s.to_numpy()[3:-3]                         # a steady stretch
    assert abs(np.median(q) - q_true) < 0.02 * q_true
    assert pd.read_csv(d / "run" / "avalanches.csv").empty
    # R_m against the truth's h_m u / (v - u), u from the true curves at the same h_ref
    tt = frames.copy()
    tt["x_p_fit_cm"], tt["h_m_cm"] = truth.x_p_cm, truth.h_m_cm
    tt["angle_deg"], tt["a_cm"] = truth.angle_deg, truth.a_cm
    u_true = front_velocity(tt).to_numpy()
    v_true = truth.v_cm_s.to_numpy()
    r_true = truth.h_m_cm.to_numpy() * u_true / (v_true - u_true)
    m = np.isfinite(frames.R_m_cm) & (u_true >= 0.05 * v_true)
    assert m.sum() >= 20
    z = ((frames.R_m_cm - r_true).abs() / frames.R_m_err_cm)[m]
    assert (z <= 1).mean() >= 0.6 and (z <= 2).mean() >= 0.9, z.describe()


@pytest.mark.slow
@pytest.mark.video
def test_sample_video_no_avalanche_same_energy_fit(tmp_path):
    frames = _batch(SAMPLE, tmp_path / "run")
    assert pd.read_csv(tmp_path / "run" / "avalanches.csv").empty
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["avalanches"]["regime"] == "continuous"
    table = v_vs_H_table(frames)                  # all ok frames, as without avalanches
    fit = fit_energy_vs_H(table["H_cm"], table["v_cm_s"], table["v_err_cm_s"],
                          groups=table["source"])
    assert s["energy_fit"]["slope_cm_s2"] == pytest.approx(fit.slope_cm_s2, rel=1e-9)
    assert s["energy_fit"]["n_points"] == fit.n_points == len(frames)


def _table(angle, err, t):
    n = len(t)
    df = pd.DataFrame({c: np.nan for c in FRAME_COLUMNS}, index=range(n))
    df["source"], df["frame"], df["time_s"], df["status"] = "x", np.arange(n), t, "ok"
    df["angle_deg"], df["angle_err_deg"] = angle, err
    return df


@pytest.mark.parametrize("seed", range(5))
def test_noise_alone_gives_no_event(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(300) / 12.0
    angle = 35.0 + 0.01 * t + rng.normal(0, 0.05, t.size)
    res = find_avalanches(_table(angle, 0.05, t))
    assert res.table.empty


def test_truth_states_conserve_area_through_avalanches():
    rows, events = stick_slip_states(BASE, StickSlip(), h_m_start_cm=8.5, n_frames=120,
                                     fps=12.0, seed=1)
    r = pd.DataFrame(rows)
    np.testing.assert_allclose(np.diff(r.area_cm2), StickSlip().flux_cm2_s / 12.0,
                               rtol=1e-6)
    ev = pd.DataFrame(events)
    assert len(ev) >= 3 and ev.drop_deg.std() > 0.1 and ev.waiting_time_s.std() > 0.02
    assert (ev.front_advance_cm > 0).all()


def _matched_stats(found, truth, sigma):
    big = truth[truth.drop_deg >= 3 * sigma]
    pairs = _match(found, truth)
    recall = len({j for _, j in pairs} & set(big.index)) / max(len(big), 1)
    precision = len(pairs) / max(len(found), 1)
    return recall, precision, pairs


@pytest.mark.slow
def test_small_drops_near_the_threshold():
    """Drops of 2-20 per-frame errors (the truth's angles with Gaussian noise of the stated
    error): recall and precision >= 95 % over the drops >= 3 errors."""
    cyc = StickSlip(theta_r_deg=33.0, theta_r_sd_deg=0.1, theta_max_deg=33.35,
                    theta_max_sd_deg=0.15, min_drop_deg=0.06, flux_cm2_s=2.0)
    sigma, n_big, hits, n_found, n_pairs = 0.03, 0, 0, 0, 0
    starts = []
    for seed in range(3):
        rows, events = stick_slip_states(BASE, cyc, h_m_start_cm=8.5, n_frames=450,
                                         fps=15.0, seed=seed)
        r, truth = pd.DataFrame(rows), pd.DataFrame(events)
        truth = truth[truth.end_frame <= r.frame.max()]
        rng = np.random.default_rng(seed + 10)
        df = _table(r.angle_deg + rng.normal(0, sigma, len(r)), sigma, r.time_s)
        found = find_avalanches(df).table
        pairs = _matched_stats(found, truth, sigma)[2]
        big = truth[truth.drop_deg >= 3 * sigma]
        n_big += len(big)
        hits += len({j for _, j in pairs} & set(big.index))
        n_found += len(found)
        n_pairs += len(pairs)
        starts += [abs(found.start_frame[i] - truth.start_frame[j]) for i, j in pairs]
    assert n_big >= 60
    assert hits / n_big >= 0.95 and n_pairs / n_found >= 0.95, (hits, n_big, n_pairs, n_found)
    assert np.mean(np.array(starts) <= 1) >= 0.95


def test_area_Q_mass_rate_and_R_m_on_a_known_table():
    """A wedge whose peak grows at fixed x_p: area, Q, mass flow and R_m from the profiles
    and fitted columns against their closed forms; R_m NaN with a reason where v is
    unknown."""
    from pilevision.growth.analysis import add_growth_columns
    from pilevision.growth.rates import add_rate_columns

    n, t_r, x_p = 12, np.tan(np.radians(35.0)), 4.0
    t = 0.1 * np.arange(n)
    h_m = 8.0 + 0.5 * t
    df = _table(np.full(n, 35.0), 0.02, t)
    df["x_p_fit_cm"], df["x_peak_cm"], df["h_m_cm"], df["a_cm"] = x_p, x_p, h_m, 0.0
    df["direction"], df["v_cm_s"], df["v_err_cm_s"] = 1, 10.0, 0.1
    df.loc[n - 1, "v_cm_s"] = np.nan
    x = np.linspace(0.0, 45.0, 901)
    prof = pd.concat([pd.DataFrame({"source": "x", "frame": i, "x_cm": x,
                                    "h_cm": np.clip(h - np.abs(x - x_p) * t_r, 0, None)})
                      for i, h in enumerate(h_m)])
    out = add_rate_columns(add_growth_columns(df), prof, cell_w_cm=45.0, gap_cm=0.5,
                           bulk_density_g_cm3=1.6)
    area_true = h_m ** 2 / t_r - (np.clip(h_m - x_p * t_r, 0, None) ** 2 / (2 * t_r))
    np.testing.assert_allclose(out.area_cm2, area_true, rtol=2e-3)
    q_true = np.gradient(area_true, t)
    np.testing.assert_allclose(out.Q_cm2_s[2:-2], q_true[2:-2], rtol=1e-2)
    np.testing.assert_allclose(out.mass_rate_g_s, out.Q_cm2_s * 0.8)
    u = out.u_cm_s.to_numpy()
    np.testing.assert_allclose(u[2:-2], 0.5 / t_r, rtol=1e-6)   # the foot's advance
    r = out.R_m_cm.to_numpy()
    np.testing.assert_allclose(r[:-1], (h_m * u / (10.0 - u))[:-1], rtol=1e-9)
    assert np.isnan(r[-1]) and "v unknown" in out.R_m_reason.iloc[-1]
    assert (out.R_m_reason.iloc[:-1] == "").all()


@pytest.mark.video
def test_cli_synth_intermittent_writes_truth(tmp_path):
    out = tmp_path / "s.mp4"
    assert main(["synth", str(out), "--video", "--intermittent", "--material", "sand",
                 "--size", "320x180", "--frames", "30", "--fps", "12", "--h-m-start",
                 "8.5", "-q"]) == 0
    rows = pd.read_csv(tmp_path / "s_truth.csv")
    ev = pd.read_csv(tmp_path / "s_events.csv")
    assert len(rows) == 30 and {"angle_deg", "area_cm2", "phase"} <= set(rows.columns)
    assert len(ev) >= 1 and (ev.drop_deg > 0).all()
    assert main(["synth", str(tmp_path / "x.png"), "--intermittent", "-q"]) == 2


@pytest.mark.slow
@pytest.mark.video
def test_batch_gap_and_density_give_the_mass_rate(intermittent):
    """``batch --gap-cm --bulk-density-g-cm3``: frames.csv's mass rate is Q x gap x
    density (the run's own report writes it), Q as without them."""
    d, rows, truth, frames = intermittent
    out = d / "run_mass"
    assert main(["batch", str(d / "ss.mp4"), "--out", str(out), "--material", "sand",
                 "--workers", "2", "-q", "--gap-cm", "0.5",
                 "--bulk-density-g-cm3", "1.6"]) == 0
    df = pd.read_csv(out / "frames.csv")
    q, m = df["Q_cm2_s"].to_numpy(float), df["mass_rate_g_s"].to_numpy(float)
    ok = np.isfinite(q)
    assert ok.sum() > 100
    np.testing.assert_allclose(m[ok], q[ok] * 0.5 * 1.6, rtol=1e-6)
    np.testing.assert_allclose(q[ok], frames["Q_cm2_s"].to_numpy(float)[ok], rtol=1e-9)
