"""A whole experiment end to end: synth growing-pile video -> pilevision batch -> report,
against the renderer's per-frame truth (issue 6's accuracy figures)."""

import json

import numpy as np
import pandas as pd
import pytest

from pilevision.cli.app import main
from pilevision.synth import Camera, GrowthLaw, Scene, render_growth

LAW = GrowthLaw(c0_cm2_s2=32.0, g_eff_cm_s2=4.0, H_star_cm=9.0)

pytestmark = [pytest.mark.slow, pytest.mark.video]


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    d = tmp_path_factory.mktemp("experiment")
    video = d / "grow.mp4"
    render_growth(video, Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0, x_p_cm=4.0),
                  Camera(width=960, height=540, rotation_deg=1.0, keystone=(0.02, 0.01)),
                  LAW, h_m_start_cm=5.0, h_m_end_cm=15.5, n_frames=24, fps=4.0, seed=3)
    out = d / "run"
    code = main(["batch", str(video), "--out", str(out), "--material", "sand",
                 "--response", "srgb", "--workers", "2", "-q"])
    truth = pd.read_csv(d / "grow_truth.csv")
    return code, out, truth


def test_per_frame_v_and_h_m_against_truth(experiment):
    code, out, truth = experiment
    assert code == 0
    f = pd.read_csv(out / "frames.csv").merge(truth, on="frame", suffixes=("", "_true"))
    assert len(f) == 24 and (f["status"] == "ok").all()
    rel = (f["v_cm_s"] - f["v_cm_s_true"]).abs() / f["v_cm_s_true"]
    assert rel.max() < 0.05                                   # v within 5 % on every frame
    assert (f["h_m_cm"] - f["h_m_cm_true"]).abs().max() < 0.1  # h_m within 1 mm
    assert (f["time_s"] - f["time_s_true"]).abs().max() < 1e-6  # times from the container
    u = f["u_cm_s"].to_numpy()[3:-3]                          # centred windows only
    np.testing.assert_allclose(u, f["u_cm_s_true"].to_numpy()[3:-3], rtol=0.1)


def test_energy_fit_against_the_law(experiment):
    _, out, _ = experiment
    s = json.loads((out / "summary.json").read_text())["energy_fit"]
    assert s["success"] and s["levels_off"]
    assert abs(s["slope_cm_s2"] - LAW.g_eff_cm_s2) < 0.10 * LAW.g_eff_cm_s2  # within 10 %
    assert abs(s["H_star_cm"] - LAW.H_star_cm) < 0.5
    assert abs(s["c0_cm2_s2"] - LAW.c0_cm2_s2) < 0.05 * LAW.c0_cm2_s2
    vh = pd.read_csv(out / "v_vs_H.csv")
    np.testing.assert_allclose(vh["half_v2_cm2_s2"], vh["v_cm_s"] ** 2 / 2)
    # v = a gamma: every output that gives v gives the gamma (the sand preset's, 20 /s)
    assert (vh["gamma_per_s"] == 20.0).all()
    assert (pd.read_csv(out / "frames.csv")["gamma_per_s"] == 20.0).all()
    assert json.loads((out / "summary.json").read_text())["gamma_per_s"] == 20.0
    assert "gamma = 20 /s" in (out / "report.html").read_text()


def test_report_rebuilds_from_frames_csv(experiment, tmp_path):
    _, out, _ = experiment
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for p in [copy / "summary.json", copy / "v_vs_H.csv", copy / "report.html",
              *(copy / "figures").iterdir()]:
        p.unlink()
    assert main(["report", str(copy), "-q"]) == 0
    a = json.loads((out / "summary.json").read_text())["energy_fit"]
    b = json.loads((copy / "summary.json").read_text())["energy_fit"]
    assert b["slope_cm_s2"] == pytest.approx(a["slope_cm_s2"], rel=1e-9)
    html = (copy / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 3 and "<img src=\"http" not in html
