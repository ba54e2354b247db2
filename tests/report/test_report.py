"""Tests of pilevision.report.build and ``pilevision report DIR`` on a synthetic run folder.

The run folder is what the batch layer writes: frames.csv (truth law v^2/2 = c0 + g_eff
max(H - H*, 0) with noise on v, a few failed rows), profiles.csv (BCRE curves, noisy
measured heights) and run.json.
"""

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest

import pilevision.cli.app
from pilevision.cli.app import main
from pilevision.fit.models import h_of_s
from pilevision.report.avalanches import FIGURES as AVALANCHE_FIGURES
from pilevision.report.build import FIGURE_NAMES, build_report, choose_stages
from pilevision.tables import FRAME_COLUMNS, PROFILE_COLUMNS, RATE_COLUMNS, V_VS_H_COLUMNS

C0, G_EFF, H_STAR, SIGMA_V, GAMMA = 30.0, 4.0, 8.0, 0.15, 20.0
FAILED = (4, 11)


def make_run(folder, *, n=24, seed=0, profiles=True, run_json=True, failed_frames=FAILED):
    """Write a synthetic batch-run folder; returns the frames DataFrame written."""
    rng = np.random.default_rng(seed)
    t = 2.0 + 0.8 * np.arange(n)
    h_m = 1.0 + 0.85 * t
    H = 21.0 - h_m
    v = np.sqrt(2 * (C0 + G_EFF * np.maximum(H - H_STAR, 0))) + rng.normal(0, SIGMA_V, n)
    x_p = np.full(n, 3.0)
    t_r = np.tan(np.radians(39.0))
    rows = []
    for i in range(n):
        failed = i in failed_frames
        r = {c: np.nan for c in FRAME_COLUMNS}
        r.update(source="growth.mp4", frame=i, time_s=t[i], status="ok", error="")
        if failed:
            r.update(status="failed", error="SegmentationError: no pile found in frame")
        else:
            r.update(h_m_cm=h_m[i], x_peak_cm=x_p[i], x_p_fit_cm=x_p[i], angle_deg=39.0,
                     angle_err_deg=0.2, tail_length_cm=1.0, tail_length_err_cm=0.1,
                     a_cm=v[i] / GAMMA, v_cm_s=v[i], v_err_cm_s=SIGMA_V, H_cm=H[i],
                     gamma_per_s=GAMMA,
                     rms_residual_cm=0.02, n_points=400, has_tail=True, px_per_cm=40.0)
        rows.append(r)
    frames = pd.DataFrame(rows, columns=list(FRAME_COLUMNS))
    frames.to_csv(folder / "frames.csv", index=False)
    if profiles:
        prof = []
        x = np.arange(0.0, 45.0, 0.25)
        for i in range(n):
            if i in failed_frames:
                continue
            s = x - x_p[i]
            h_true = np.where(s >= 0, h_of_s(np.clip(s, 0, None), h_m=h_m[i], t_r=t_r,
                                              a=v[i] / GAMMA), h_m[i])
            h_meas = h_true + rng.normal(0, 0.03, x.size)
            h_meas[h_true < 0.05] = np.nan
            h_fit = np.where(s >= 0, h_true, np.nan)
            prof.append(pd.DataFrame({"source": "growth.mp4", "frame": i, "x_cm": x,
                                      "h_cm": h_meas, "h_fit_cm": h_fit}))
        pd.concat(prof).to_csv(folder / "profiles.csv", index=False)
    if run_json:
        (folder / "run.json").write_text(json.dumps({
            "options": {"model": "bcre", "gamma_per_s": GAMMA, "workers": 2},
            "inputs": ["growth.mp4"],
            "calibration": {"px_per_cm": 40.0},
            "version": "0.1.0",
            "counts": {"ok": n - len(failed_frames), "failed": len(failed_frames)},
            "timings": {"total_s": 12.5},
        }))
    return frames


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A run folder reported once (figures are the slow part): (folder, frames.csv as
    written by the batch layer, summary)."""
    folder = tmp_path_factory.mktemp("run")
    make_run(folder)
    before = pd.read_csv(folder / "frames.csv", dtype=str, keep_default_na=False)
    return folder, before, build_report(folder)


@pytest.fixture
def run_dir(built, tmp_path):
    """A private copy of the reported run folder."""
    shutil.copytree(built[0], tmp_path, dirs_exist_ok=True)
    return tmp_path


def test_build_report_writes_every_file_with_the_right_columns(built):
    run_dir, before, summary = built
    for name in ("v_vs_H.csv", "summary.json", "report.html"):
        assert (run_dir / name).is_file(), name
    for name in FIGURE_NAMES.values():
        assert (run_dir / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    tab = pd.read_csv(run_dir / "v_vs_H.csv")
    assert tuple(tab.columns) == V_VS_H_COLUMNS
    assert len(tab) == 24 - len(FAILED) and not tab["frame"].isin(FAILED).any()
    # frames.csv: same columns and rows, u filled for ok rows, every other cell unchanged
    after = pd.read_csv(run_dir / "frames.csv", dtype=str, keep_default_na=False)
    assert tuple(after.columns) == FRAME_COLUMNS and len(after) == len(before)
    others = [c for c in FRAME_COLUMNS if c not in ("u_cm_s", "u_over_v", *RATE_COLUMNS)]
    pd.testing.assert_frame_equal(after[others], before[others])
    u = pd.to_numeric(after["u_cm_s"], errors="coerce")
    ok = after["status"] == "ok"
    assert u[ok].notna().all() and u[~ok].isna().all()
    # the pile grows at 0.85 cm/s at a fixed peak x: the flank advances at ~0.85/tan 39
    assert 0.9 < u[ok].median() < 1.3
    # summary: fit within tolerance of the truth, run.json merged, counts by status
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk == summary
    ef = summary["energy_fit"]
    assert ef["success"] and ef["levels_off"] and ef["model"] == "hinge"
    assert abs(ef["slope_cm_s2"] - G_EFF) < 4 * ef["slope_err_cm_s2"]
    assert abs(ef["H_star_cm"] - H_STAR) < 1.0
    assert summary["frame_counts"]["by_status"] == {"ok": 22, "failed": 2}
    assert summary["options"]["gamma_per_s"] == GAMMA and summary["timings"]["total_s"] == 12.5
    assert summary["inputs"] == ["growth.mp4"] and "pilevision_version" in summary
    fv = summary["front_velocity"]     # where u was taken is on record
    assert fv["h_ref_cm"] is None and fv["h_ref"].startswith("half the lowest peak")


def test_second_build_leaves_frames_csv_alone(run_dir):
    first = (run_dir / "frames.csv").read_bytes()
    mtime = (run_dir / "frames.csv").stat().st_mtime_ns
    build_report(run_dir)
    assert (run_dir / "frames.csv").read_bytes() == first
    assert (run_dir / "frames.csv").stat().st_mtime_ns == mtime
    assert not list(run_dir.glob(".*.tmp"))            # no temporary files left behind


def test_html_is_self_contained(built):
    run_dir = built[0]
    page = (run_dir / "report.html").read_text(encoding="utf-8")
    srcs = re.findall(r'src="([^"]*)"', page)
    n_aval = sum(f"figures/{n}" in built[2]["files"] for n in AVALANCHE_FIGURES.values())
    assert len(srcs) == len(FIGURE_NAMES) + n_aval
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r"<(script|link|iframe)\b", page, re.I)
    text = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", page)
    assert not re.search(r"(https?:|file:)?//[a-z]", text, re.I)
    assert not re.search(r"url\(", text, re.I)
    assert "<table>" in page and "Failed frames" in page
    assert "SegmentationError: no pile found in frame" in page


def test_failed_frames_are_mentioned_only_when_there_are_some(built, tmp_path):
    page = (built[0] / "report.html").read_text()
    assert "red ticks: failed frames" in page and "No failed frames" not in page
    make_run(tmp_path, failed_frames=())
    build_report(tmp_path)
    page = (tmp_path / "report.html").read_text()
    assert "red ticks" not in page and "No failed frames" in page


def test_missing_profiles_and_run_json_are_tolerated(tmp_path):
    make_run(tmp_path, profiles=False, run_json=False)
    summary = build_report(tmp_path)
    assert summary["energy_fit"]["success"]
    assert summary["figure_stages"] == []
    assert (tmp_path / "figures" / FIGURE_NAMES["profiles"]).is_file()  # says "no profiles"
    assert not (tmp_path / "figures" / FIGURE_NAMES["contours"]).exists()
    page = (tmp_path / "report.html").read_text()
    n_aval = sum(f"figures/{n}" in summary["files"] for n in AVALANCHE_FIGURES.values())
    assert page.count("data:image/png;base64,") == len(FIGURE_NAMES) - 1 + n_aval


def test_all_failed_frames_still_give_a_report(tmp_path):
    frames = make_run(tmp_path, profiles=False)
    frames["status"] = "failed"
    frames.to_csv(tmp_path / "frames.csv", index=False)
    summary = build_report(tmp_path)
    assert not summary["energy_fit"]["success"]
    assert "at least 3" in summary["energy_fit"]["message"]
    assert (tmp_path / "report.html").is_file()


def test_choose_stages_spans_the_growth(built):
    run_dir = built[0]
    frames = pd.read_csv(run_dir / "frames.csv")
    prof = pd.read_csv(run_dir / "profiles.csv")
    st = choose_stages(frames, prof, 5)
    assert len(st) == 5 and st[0] == ("growth.mp4", 0) and st[-1] == ("growth.mp4", 23)
    assert not {f for _, f in st} & set(FAILED)


# ------------------------------------------------------------------ command line

@pytest.fixture(autouse=True)
def only_report_command(monkeypatch):
    """Register only the report command: the dispatcher imports every _cli_*.py, and these
    tests must not depend on other commands (built in parallel)."""
    monkeypatch.setattr(pilevision.cli.app, "COMMANDS", ("report",))


@pytest.mark.slow
def test_cli_report_rebuilds(run_dir, capsys):
    (run_dir / "report.html").unlink()
    assert main(["report", str(run_dir), "--stages", "3"]) == 0
    assert (run_dir / "report.html").is_file()
    out = capsys.readouterr().out
    assert "report.html" in out and "slope" in out
    assert len(json.loads((run_dir / "summary.json").read_text())["figure_stages"]) == 3
    assert (run_dir / "figures" / "contours_overlay.png").exists()
    assert main(["report", str(run_dir), "--stages", "0", "--overlay", "0", "-q"]) == 0
    assert not (run_dir / "figures" / "contours_overlay.png").exists()   # no stale copy


def test_cli_missing_frames_csv_is_one_line_naming_the_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(tmp_path) in err and "frames.csv" in err
    assert main(["report", str(tmp_path / "nope")]) == 1
    assert "nope" in capsys.readouterr().err
    (tmp_path / "frames.csv").write_text("x")
    assert main(["report", str(tmp_path / "frames.csv")]) == 1
    assert "give the run's folder" in capsys.readouterr().err


@pytest.mark.parametrize("content", ["", "a,b\n1,2\n", "frame,time_s\n\"unclosed,1\n",
                                     ",".join(FRAME_COLUMNS) + "\n"])
def test_cli_malformed_frames_csv(tmp_path, capsys, content):
    (tmp_path / "frames.csv").write_text(content)
    assert main(["report", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "frames.csv" in err and "Traceback" not in err


def test_cli_usage_errors_exit_2(built, capsys):
    run_dir = built[0]
    assert main(["report"]) == 2
    assert main(["report", str(run_dir), "--stages", "-1"]) == 2
    assert main(["report", str(run_dir), "--u-window", "1"]) == 2
    capsys.readouterr()


def test_profiles_csv_columns_are_the_shared_set(built):
    run_dir = built[0]
    assert tuple(pd.read_csv(run_dir / "profiles.csv").columns) == PROFILE_COLUMNS


def _growth_run(folder):
    """A run folder made with --model bcre-growth; returns its frames.csv as written."""
    make_run(folder)
    run = json.loads((folder / "run.json").read_text())
    run["options"]["model"] = "bcre-growth"
    (folder / "run.json").write_text(json.dumps(run))
    return pd.read_csv(folder / "frames.csv")


def test_a_bcre_growth_run_adds_the_measured_u_to_v(tmp_path):
    """--model bcre-growth: the frames are fitted with u = 0 (v = gamma a); the steady-
    growth v is gamma a + u, with the u measured across frames. It was left at gamma a
    (22-25 % low on renders with u/v up to 0.29), u beside it unused."""
    before = _growth_run(tmp_path)
    build_report(tmp_path, stages=0, overlay=0)
    after = pd.read_csv(tmp_path / "frames.csv")
    ok = after["status"] == "ok"
    u = after["u_cm_s"][ok]
    assert 0.9 < u.median() < 1.3
    np.testing.assert_allclose(after["v_cm_s"][ok], GAMMA * before["a_cm"][ok] + u,
                               rtol=1e-12)
    np.testing.assert_allclose(after["v_cm_s"][ok], before["v_cm_s"][ok] + u, rtol=1e-12)
    np.testing.assert_allclose(after["u_over_v"][ok], u / after["v_cm_s"][ok], rtol=1e-12)
    assert after["v_cm_s"][~ok].isna().all()
    pd.testing.assert_series_equal(after["v_err_cm_s"], before["v_err_cm_s"])
    tab = pd.read_csv(tmp_path / "v_vs_H.csv")
    np.testing.assert_allclose(tab["v_cm_s"], after["v_cm_s"][ok], rtol=1e-12)
    first = (tmp_path / "frames.csv").read_bytes()       # rebuilt: u is not added twice
    build_report(tmp_path, stages=0, overlay=0)
    assert (tmp_path / "frames.csv").read_bytes() == first


def test_a_growth_rebuild_without_u_goes_back_to_the_fits_v(tmp_path):
    """A rebuild whose u cannot be measured (a window longer than the run) leaves v the
    fit's (gamma a), not the gamma a + u of an earlier build."""
    before = _growth_run(tmp_path)
    build_report(tmp_path, stages=0, overlay=0)
    build_report(tmp_path, stages=0, overlay=0, window=30, min_frames=30)
    after = pd.read_csv(tmp_path / "frames.csv")
    ok = after["status"] == "ok"
    assert after["u_cm_s"].isna().all()
    np.testing.assert_allclose(after["v_cm_s"][ok], GAMMA * before["a_cm"][ok], rtol=1e-12)


def test_an_outlier_frame_is_named_with_its_source(tmp_path):
    """A frame left out of the v^2/2 fit as an outlier is listed with its source (two
    inputs can share frame numbers)."""
    make_run(tmp_path)
    df = pd.read_csv(tmp_path / "frames.csv")
    df.loc[df["frame"] == 7, "v_cm_s"] *= 1.3
    df.to_csv(tmp_path / "frames.csv", index=False)
    s = build_report(tmp_path, stages=0, overlay=0)
    assert s["energy_fit"]["rejected_frames"][0]["frame"] == 7
    assert s["energy_fit"]["rejected_frames"][0]["source"] == "growth.mp4"


def test_energy_fit_pairs_residuals_within_each_source(tmp_path):
    """Two inputs in one run: the v^2/2 fit's frame-to-frame correlation pairs frames of
    one source only (the table is by source, then time), and the report states it."""
    from pilevision.growth.analysis import fit_energy_vs_H, v_vs_H_table
    make_run(tmp_path)
    df = pd.read_csv(tmp_path / "frames.csv")
    # the second input: the same growth, its v errors reversed in time (another run)
    other = df.assign(source="day2.mp4", v_cm_s=df["v_cm_s"].to_numpy()[::-1].copy())
    other["H_cm"] = df["H_cm"].to_numpy()[::-1]
    pd.concat([df, other], ignore_index=True).to_csv(tmp_path / "frames.csv", index=False)
    s = build_report(tmp_path, stages=0, overlay=0)
    ef = s["energy_fit"]
    tab = v_vs_H_table(pd.read_csv(tmp_path / "frames.csv"))
    args = tab["H_cm"], tab["v_cm_s"], tab["v_err_cm_s"]
    by_source = fit_energy_vs_H(*args, groups=tab["source"])
    as_one = fit_energy_vs_H(*args)
    assert ef["serial_rho1"] == pytest.approx(by_source.serial_rho1, abs=1e-12)
    assert ef["serial_rho1"] != pytest.approx(as_one.serial_rho1, abs=1e-6)
    assert ef["serial_tau"] >= 1.0
    assert "frame-to-frame correlation" in (tmp_path / "report.html").read_text()


def test_thin_keeps_a_point_within_a_cell_of_every_point_and_the_limits():
    from pilevision.report.plots import new_axes, thin

    rng = np.random.default_rng(3)
    n = 40_000
    t = np.sort(rng.uniform(0, 100, n))
    y = np.sin(t / 7) + rng.normal(0, 0.3, n)
    e = rng.uniform(0.01, 0.2, n)
    y[::997] = np.nan
    ax = new_axes((8.0, 3.0))
    assert np.array_equal(thin(ax, t[:3000], y[:3000], e[:3000]), np.arange(3000))
    k = thin(ax, t, y, e, cell_px=2.0)
    assert 1000 < k.size < n // 3
    assert np.all(np.diff(k) > 0)                        # in their order, each once
    assert set(np.flatnonzero(np.isnan(y))) <= set(k)     # the gaps stay
    fin = np.isfinite(y)
    kf = k[fin[k]]
    assert t[kf].min() == t[fin].min() and t[kf].max() == t[fin].max()
    assert (y - e)[kf].min() == (y - e)[fin].min() and (y + e)[kf].max() == (y + e)[fin].max()
    # in pixels of the axes, every point has a kept one within one cell (2 px) each way
    box = ax.get_window_extent()
    sx = box.width / (t[fin].max() - t[fin].min())
    sy = box.height / ((y + e)[fin].max() - (y - e)[fin].min())
    tk, yk = t[kf] * sx, y[kf] * sy
    order = np.argsort(tk)
    for i in rng.choice(np.flatnonzero(fin), 300, replace=False):
        lo, hi = np.searchsorted(tk[order], [t[i] * sx - 2.0, t[i] * sx + 2.0])
        near = order[lo:hi]
        assert near.size and np.min(np.abs(yk[near] - y[i] * sy)) <= 2.0
