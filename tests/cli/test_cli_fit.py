"""`pilevision fit` / `calibrate` end to end, against the truth of the bundled samples."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from pilevision.cli.app import main
from pilevision.synth import Camera, Scene, Truth, render

SAMPLES = Path(__file__).resolve().parents[2] / "data" / "samples"
SUGAR = SAMPLES / "sugar.jpg"


@pytest.fixture(scope="module")
def sugar_truth():
    return Truth.from_json(SUGAR.with_suffix(".json"))


def _json_lines(out):
    return [json.loads(line) for line in out.strip().splitlines()]


@pytest.fixture(scope="module")
def sugar_json(tmp_path_factory):
    """One run of `pilevision fit --json --plot` on the sugar sample (shared by tests)."""
    d = tmp_path_factory.mktemp("fit")
    import contextlib
    import io
    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        code = main(["fit", str(SUGAR), "--material", "sugar", "--response", "srgb", "--json",
                     "--plot", str(d / "fig2.png"), "--profile-csv", str(d / "prof.csv"), "-q"])
    return code, _json_lines(buf.getvalue()), err.getvalue(), d


def test_fit_sugar_sample_against_truth(sugar_json, sugar_truth):
    code, (rec,), err, _ = sugar_json
    assert code == 0 and err == ""
    from pilevision.cli.fit import JSON_KEYS
    assert tuple(rec) == JSON_KEYS
    assert rec["status"] == "ok" and rec["model"] == "bcre" and rec["material"] == "sugar"
    assert rec["gamma_per_s"] == 23.0
    t = sugar_truth
    assert abs(rec["v_cm_s"] - t.v_cm_s) <= 0.03 * t.v_cm_s            # v within 3 %
    assert abs(rec["angle_deg"] - t.angle_deg) <= 0.3                   # angle within 0.3 deg
    assert abs(rec["h_m_cm"] - t.h_m_cm) <= 0.1                         # h_m within 1 mm
    assert abs(rec["a_cm"] - t.a_cm) <= 0.03 * t.a_cm
    assert abs(rec["tail_length_cm"] - t.tail_length_cm) <= 0.03 * t.tail_length_cm
    assert abs(rec["H_cm"] - t.H_cm) <= 0.1 and rec["funnel_outlet_assumed"] is True
    assert abs(rec["px_per_cm"] - t.px_per_cm) <= 0.005 * t.px_per_cm
    assert rec["has_tail"] is True and rec["angle_fixed"] is False
    assert rec["v_err_cm_s"] > 0 and rec["angle_err_deg"] > 0
    assert rec["pilevision_version"]


def test_plot_and_profile_csv(sugar_json, sugar_truth):
    _, _, _, d = sugar_json
    img = cv2.imread(str(d / "fig2.png"))
    assert img is not None and img.shape[0] > 500 and img.shape[1] > 800
    import pandas as pd
    prof = pd.read_csv(d / "prof.csv")
    assert list(prof.columns[:2]) == ["x_cm", "h_cm"]
    good = prof[prof["valid"].astype(bool)]
    err = good["h_cm"] - sugar_truth.h_at(good["x_cm"].to_numpy())
    assert np.median(np.abs(err)) < 0.25 / sugar_truth.px_per_cm   # 0.25 px


def test_human_table_and_fixed_angle(capsys):
    assert main(["fit", str(SUGAR), "--material", "sugar", "--response", "srgb",
                 "--angle", "45", "--funnel-outlet-cm", "24"]) == 0
    out = capsys.readouterr().out
    assert "45.00 (fixed)" in out and "angle fixed" in out
    assert "v " in out and "cm/s" in out and "outlet at 24 cm" in out
    v = float(out.split("v                 ")[1].split()[0])
    assert abs(v - 11.5) <= 0.03 * 11.5  # the paper's procedure gives the same v


def test_corners_and_calibration_file_agree_with_auto(tmp_path, capsys, sugar_json,
                                                      sugar_truth):
    _, (auto,), _, _ = sugar_json
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(SUGAR), "--out", str(cal), "--plot",
                 str(tmp_path / "check.png"), "--response", "srgb", "-q"]) == 0
    assert cv2.imread(str(tmp_path / "check.png")) is not None
    saved = json.loads(cal.read_text())
    np.testing.assert_allclose(saved["corners_px"], sugar_truth.corners_px, atol=0.5)
    corners = ";".join(f"{u:.3f},{v:.3f}" for u, v in sugar_truth.corners_px)
    for extra in (["--calibration", str(cal)], ["--corners", corners]):
        assert main(["fit", str(SUGAR), "--material", "sugar", "--response", "srgb",
                     "--json", *extra]) == 0
        (rec,) = _json_lines(capsys.readouterr().out)
        assert abs(rec["v_cm_s"] - auto["v_cm_s"]) < 0.01 * auto["v_cm_s"]
        assert abs(rec["h_m_cm"] - auto["h_m_cm"]) < 0.02
        assert abs(rec["angle_deg"] - auto["angle_deg"]) < 0.05
    assert main(["calibrate", str(SUGAR), "--out", str(cal), "-q"]) == 2   # no overwrite
    assert "exists" in capsys.readouterr().err


# ------------------------------------------------------------------------ bad input
def _bad_inputs(d: Path) -> dict:
    files = {}
    data = SUGAR.read_bytes()
    files["truncated"] = d / "truncated.jpg"
    files["truncated"].write_bytes(data[: len(data) // 4])
    files["not_image"] = d / "notes.jpg"
    files["not_image"].write_text("this is not an image\n")
    files["empty_file"] = d / "empty.png"
    files["empty_file"].write_bytes(b"")
    files["tiny"] = d / "tiny.png"
    cv2.imwrite(str(files["tiny"]), np.full((6, 8), 200, np.uint8))
    files["white"] = d / "white.png"
    cv2.imwrite(str(files["white"]), np.full((360, 640), 250, np.uint8))
    files["black"] = d / "black.png"
    cv2.imwrite(str(files["black"]), np.zeros((360, 640), np.uint8))
    files["missing"] = d / "missing.jpg"
    return files


@pytest.mark.parametrize("kind, words", [
    ("truncated", ["truncated"]), ("not_image", ["not an image"]), ("empty_file", ["empty"]),
    ("tiny", ["only 8x6 px"]), ("white", ["cell"]), ("black", ["cell"]), ("missing", ["no such"]),
])
def test_bad_input_is_one_line_and_exit_1(tmp_path, capsys, kind, words):
    path = _bad_inputs(tmp_path)[kind]
    assert main(["fit", str(path), "--response", "srgb"]) == 1
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert str(path) in lines[0]
    assert any(w in lines[0].lower() for w in words), lines[0]
    assert "Traceback" not in cap.err


def test_some_fail_others_still_reported(tmp_path, capsys):
    bad = _bad_inputs(tmp_path)["not_image"]
    assert main(["fit", str(bad), str(SUGAR), "--material", "sugar", "--response", "srgb",
                 "--json"]) == 1
    cap = capsys.readouterr()
    recs = _json_lines(cap.out)
    assert [r["status"] for r in recs] == ["failed", "ok"]
    assert recs[0]["v_cm_s"] is None and recs[0]["message"]
    assert len(cap.err.strip().splitlines()) == 1


def test_exif_rotation_is_respected(tmp_path, capsys, sugar_json):
    _, (auto,), _, _ = sugar_json
    im = Image.open(SUGAR)
    rotated = im.transpose(Image.Transpose.ROTATE_90)   # stored sideways ...
    exif = Image.Exif()
    exif[0x0112] = 6                                     # ... and tagged "rotate 90 CW"
    path = tmp_path / "sideways.jpg"
    rotated.save(path, quality=95, exif=exif)
    assert main(["fit", str(path), "--material", "sugar", "--response", "srgb", "--json"]) == 0
    (rec,) = _json_lines(capsys.readouterr().out)
    assert abs(rec["v_cm_s"] - auto["v_cm_s"]) < 0.02 * auto["v_cm_s"]
    assert abs(rec["h_m_cm"] - auto["h_m_cm"]) < 0.05


def test_pile_touching_right_wall_is_flagged(tmp_path, capsys):
    r = render(Scene(material="sand", angle_deg=25.0, gamma_per_s=20, v_cm_s=10, h_m_cm=19.0,
                     x_p_cm=4.0), Camera(width=960, height=540), seed=5)
    path = r.save(tmp_path / "wide.jpg")
    # the pile hides the whole floor edge, so the corners are given (as a user would)
    corners = ";".join(f"{u:.3f},{v:.3f}" for u, v in r.truth.corners_px)
    code = main(["fit", str(path), "--material", "sand", "--response", "srgb", "--json",
                 "--corners", corners])
    (rec,) = _json_lines(capsys.readouterr().out)
    assert any("right wall" in f for f in rec["flags"]) or "right wall" in rec["message"]
    assert code in (0, 1)


def test_usage_errors_exit_2(capsys):
    assert main(["fit"]) == 2
    assert main(["fit", str(SUGAR), "--model", "cone"]) == 2
    assert main(["fit", str(SUGAR), "--material", "unobtainium"]) == 2
    assert "unobtainium" in capsys.readouterr().err


def test_outputs_are_checked_before_any_work(tmp_path, capsys):
    """An unknown plot format, or two images that would write the same file: refused up
    front in one line naming the files (exit 2), nothing written."""
    import shutil

    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        shutil.copy(SUGAR, tmp_path / sub / "x.jpg")
    two = [str(tmp_path / "a" / "x.jpg"), str(tmp_path / "b" / "x.jpg")]
    assert main(["fit", *two, "--profile-csv", str(tmp_path / "p.csv"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "would both write" in err[0] and "p_x.csv" in err[0]
    assert main(["fit", str(SUGAR), "--plot", str(tmp_path / "f.svgx"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "f.svgx" in err[0] and ".png" in err[0]
    assert main(["calibrate", str(SUGAR), "--response", "srgb", "--out",
                 str(tmp_path / "c.json"), "--plot", str(tmp_path / "check_noext")]) == 2
    assert "check_noext" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.csv")) and not (tmp_path / "c.json").exists()
    # a funnel outlet at or below the floor would give H <= 0 rows
    assert main(["fit", str(SUGAR), "--funnel-outlet-cm", "-3", "-q"]) == 2
    assert "funnel_outlet_cm" in capsys.readouterr().err


def test_unknown_gamma_gives_nan_v_but_tail(capsys):
    assert main(["fit", str(SUGAR), "--response", "srgb", "--json"]) == 0
    (rec,) = _json_lines(capsys.readouterr().out)
    assert rec["v_cm_s"] is None and rec["gamma_per_s"] is None
    assert rec["a_cm"] == pytest.approx(0.5, rel=0.03)
    assert math.isfinite(rec["tail_length_cm"])


def test_glass_sample_is_a_wedge_and_sand_has_a_tail(capsys):
    glass, sand = SAMPLES / "glass.jpg", SAMPLES / "sand.jpg"
    assert main(["fit", str(glass), "--material", "glass", "--response", "srgb",
                 "--json"]) == 0
    (g,) = _json_lines(capsys.readouterr().out)
    assert g["model"] == "wedge" and g["has_tail"] is False      # the material's model
    assert abs(g["angle_deg"] - 30.0) < 0.3
    # asking for a tail on a straight flank: the wedge's angle, flagged, with the reason
    assert main(["fit", str(glass), "--material", "glass", "--model", "bcre",
                 "--response", "srgb", "--json"]) == 0
    (b,) = _json_lines(capsys.readouterr().out)
    assert b["model_misfit"] is True and "model_misfit" in " ".join(b["flags"])
    assert b["angle_deg"] == b["wedge_angle_deg"] and abs(b["angle_deg"] - 30.0) < 0.3
    assert b["v_cm_s"] is None and b["has_tail"] is False
    assert main(["fit", str(glass), "--material", "glass", "--model", "bcre",
                 "--response", "srgb"]) == 0
    assert "no tail" in capsys.readouterr().out
    t = Truth.from_json(sand.with_suffix(".json"))
    assert main(["fit", str(sand), "--material", "sand", "--response", "srgb",
                 "--json"]) == 0
    (s,) = _json_lines(capsys.readouterr().out)
    assert s["has_tail"] is True and s["gamma_per_s"] == 20.0
    assert abs(s["v_cm_s"] - t.v_cm_s) < 0.03 * t.v_cm_s
    assert abs(s["angle_deg"] - t.angle_deg) < 0.3
    assert abs(s["h_m_cm"] - t.h_m_cm) < 0.1


def test_calibration_records_its_response(tmp_path, capsys):
    cal = tmp_path / "cal.json"
    # the default, auto, is srgb for an 8-bit JPEG; it records the curve it used
    assert main(["calibrate", str(SUGAR), "--out", str(cal), "-q"]) == 0
    assert json.loads(cal.read_text())["response"] == "srgb"
    assert main(["calibrate", str(SUGAR), "--out", str(cal), "-q", "--force",
                 "--response", "linear"]) == 0
    assert json.loads(cal.read_text())["response"] == "linear"
    assert main(["fit", str(SUGAR), "--material", "sugar", "--json",
                 "--calibration", str(cal)]) == 0
    (rec,) = _json_lines(capsys.readouterr().out)
    assert any("response=linear" in f and "response=srgb" in f for f in rec["flags"])


def test_batch_refuses_a_bad_option_before_any_frame(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["batch", str(SAMPLES / "growing_sand.mp4"), "--out", str(out),
                 "--material", "sandd", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sandd" in err[0]
    assert not out.exists()


def test_bootstrap_uncertainties_from_the_command_line(capsys, sugar_json, sugar_truth):
    """--bootstrap N: the errors come from N moving-block refits, agree with the sandwich
    covariance's (the same residual correlation is in both), cover the truth, and are the
    same on every run (seed fixed)."""
    _, (cov,), _, _ = sugar_json
    args = ["fit", str(SUGAR), "--material", "sugar", "--response", "srgb", "--json",
            "--bootstrap", "150", "-q"]
    assert main(args) == 0
    (rec,) = _json_lines(capsys.readouterr().out)
    assert rec["uncertainty"] == "bootstrap" and cov["uncertainty"] == "covariance"
    assert "bootstrap" in rec["flags"] and "bootstrap_failures" not in rec["flags"]
    assert rec["v_cm_s"] == cov["v_cm_s"]                 # the same best fit
    assert 0.6 < rec["v_err_cm_s"] / cov["v_err_cm_s"] < 1.6
    assert 0.6 < rec["angle_err_deg"] / cov["angle_err_deg"] < 1.6
    assert abs(rec["v_cm_s"] - sugar_truth.v_cm_s) < 3 * rec["v_err_cm_s"]
    assert main(args) == 0
    assert _json_lines(capsys.readouterr().out)[0]["v_err_cm_s"] == rec["v_err_cm_s"]
    assert main(["fit", str(SUGAR), "--material", "sugar", "--bootstrap", "40"]) == 0
    assert "moving-block bootstrap, 40 refits" in capsys.readouterr().out
    assert main(["fit", str(SUGAR), "--bootstrap", "-3"]) == 2
    assert "--bootstrap" in capsys.readouterr().err
    assert main(["fit", str(SUGAR), "--bootstrap", "1"]) == 2   # no spread from one refit
    assert "resamples >= 2" in capsys.readouterr().err
    from pilevision.pipeline import analyze_image
    with pytest.raises(ValueError, match="bootstrap"):
        analyze_image(str(SUGAR), bootstrap=2.5)


def test_batch_takes_the_bootstrap_option_as_fit_does(tmp_path):
    """The per-frame options are fit's: --bootstrap in a batch gives each frame bootstrap
    errors (the same best fit), and the run records it."""
    from pilevision.batch.run import read_frames_table
    video = str(SAMPLES / "growing_sand.mp4")
    common = ["--material", "sand", "--executor", "serial", "--stop", "2", "--no-report",
              "-q"]
    assert main(["batch", video, "--out", str(tmp_path / "c"), *common]) == 0
    assert main(["batch", video, "--out", str(tmp_path / "b"), "--bootstrap", "60",
                 *common]) == 0
    c, b = (read_frames_table(tmp_path / k / "frames.csv") for k in "cb")
    assert (b["status"] == "ok").all() and list(b["v_cm_s"]) == list(c["v_cm_s"])
    ratio = b["v_err_cm_s"] / c["v_err_cm_s"]
    assert ((ratio > 0.5) & (ratio < 2.0)).all() and not (ratio == 1).any()
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run["options"]["bootstrap"] == 60
    assert "bootstrap" not in json.loads((tmp_path / "c" / "run.json").read_text())["options"]


@pytest.mark.slow
def test_batch_says_when_the_funnel_outlet_is_assumed(tmp_path, capsys):
    """H = outlet - h_m: without --funnel-outlet-cm the outlet is the cell's top edge,
    which fit says and batch said nowhere (a 30 cm cell with the outlet at 35 cm: H* 11.0
    instead of 16.0)."""
    video = str(SAMPLES / "growing_sand.mp4")
    common = ["--material", "sand", "--executor", "serial", "--stop", "3"]   # not -q
    assert main(["batch", video, "--out", str(tmp_path / "a"), *common]) == 0
    err = capsys.readouterr().err
    assert "assumed at the cell's top edge (22 cm above the floor)" in err
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["funnel_outlet_assumed"]
    assert "give --funnel-outlet-cm" in (tmp_path / "a" / "report.html").read_text()
    assert main(["batch", video, "--out", str(tmp_path / "b"), "--funnel-outlet-cm", "30",
                 *common]) == 0
    assert "assumed" not in capsys.readouterr().err
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["funnel_outlet_assumed"] is False
    h = [pd_read(tmp_path / k) for k in "ab"]
    assert all(abs((hb - ha) - 8.0) < 1e-9 for ha, hb in zip(*h))      # H from 30, not 22


def pd_read(folder):
    import pandas as pd
    return list(pd.read_csv(folder / "frames.csv")["H_cm"])


def test_the_table_names_a_and_v_as_the_model_defines_them(capsys):
    """Alonso-Herrmann's a is l_e tan(theta) and it has no v; the table said "a = v/gamma"
    and "v n/a (gamma = 23 /s assumed)"."""
    assert main(["fit", str(SUGAR), "--material", "sugar", "--model", "alonso-herrmann"]) == 0
    out = capsys.readouterr().out
    assert "a = l_e tan(th)" in out and "a = v/gamma" not in out
    assert "alonso-herrmann has no rolling velocity" in out and "assumed" not in \
        out.split("\n")[5]
    assert main(["fit", str(SUGAR), "--material", "sugar"]) == 0
    out = capsys.readouterr().out
    assert "a = v/gamma" in out and "(gamma = 23 /s assumed; v scales with it)" in out


def test_a_run_that_recorded_bootstrap_0_resumes_from_the_command_line(tmp_path):
    """No --bootstrap is bootstrap 0: a run made through the API with bootstrap=0 resumes
    with the command line's options ("0 then, None now" refused it)."""
    from pilevision.batch.run import run_batch
    video = str(SAMPLES / "growing_sand.mp4")
    out = tmp_path / "r"
    options = {"material": "sand", "gamma_per_s": None, "angle_deg": None, "model": None,
               "flank": "away", "funnel_outlet_cm": 22.0, "response": "auto",
               "cell_size_cm": (45.0, 22.0), "bootstrap": 0}
    run_batch(video, out, options=options, executor="serial", stop=2, progress=False,
              report=False)
    assert main(["batch", video, "--out", str(out), "--resume", "--material", "sand",
                 "--funnel-outlet-cm", "22", "--executor", "serial", "--stop", "2",
                 "--no-report", "-q"]) == 0
    assert main(["batch", video, "--out", str(out), "--resume", "--material", "sand",
                 "--funnel-outlet-cm", "22", "--bootstrap", "20", "--executor", "serial",
                 "--stop", "2", "--no-report", "-q"]) == 2      # another bootstrap: refused
