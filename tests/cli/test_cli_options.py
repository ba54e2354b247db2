"""Usage errors: exit code 2 and one line on stderr that names the option."""

from __future__ import annotations

from pathlib import Path

import pytest

from pilevision.cli.app import main

SAMPLES = Path(__file__).resolve().parents[2] / "data" / "samples"
SUGAR = SAMPLES / "sugar.jpg"
VIDEO = SAMPLES / "growing_sand.mp4"


def one_line_usage_error(argv, capsys, words):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and words in err[0], (code, err)


@pytest.mark.parametrize("extra, words", [
    (["--fps", "inf"], "--fps"),
    (["--workers", "10000"], "--workers 10000"),
    (["--corners", "0,0;63,0;63,nan;0,47"], "finite"),
    (["--corners", "0,0;63,0;0,47;63,47"], "convex"),            # sides crossing
    (["--corners", "0,0;0,0;63,47;0,47"], "1 px apart"),          # coincident
    (["--cell-size", "infx22"], "--cell-size"),
    (["--response", "inf"], "--response"),
    (["--gamma", "nan"], "--gamma (gamma_per_s) must be a positive finite number (got nan)"),
    (["--angle", "95"], "--angle"),
])
def test_batch_usage_errors(tmp_path, capsys, extra, words):
    one_line_usage_error(["batch", str(VIDEO), "--out", str(tmp_path / "o"), "-q",
                          "--executor", "serial", *extra], capsys, words)
    assert not (tmp_path / "o").exists()


def test_many_workers_with_force(tmp_path, capsys, monkeypatch):
    """Above 4 per core needs --force: the check is passed, the run starts."""
    import pilevision.cli.batch as cli_batch
    seen = {}

    def fake_run_batch(*a, **kw):
        seen.update(kw)
        raise ValueError("stop here")
    monkeypatch.setattr("pilevision.batch.run.run_batch", fake_run_batch)
    assert cli_batch.MAX_WORKERS_PER_CORE == 4
    one_line_usage_error(["batch", str(VIDEO), "--out", str(tmp_path / "o"), "-q",
                          "--workers", "10000", "--force"], capsys, "stop here")
    assert seen["workers"] == 10000


@pytest.mark.parametrize("extra, words", [
    (["--gamma", "inf"], "--gamma"),
    (["--corners", "0,0;63,0;63,47"], "corners"),
    (["--response", "inf"], "--response"),
    (["--angle", "nan"], "--angle"),
])
def test_fit_usage_errors(capsys, extra, words):
    one_line_usage_error(["fit", str(SUGAR), *extra], capsys, words)


@pytest.mark.parametrize("extra, words", [
    (["--video", "--frames", "0"], "--frames"),
    (["--blur", "nan"], "--blur"),
    (["--size", "0x0"], "--size"),
    (["--angle", "95"], "--angle"),
    (["--cell-size", "infx22"], "--cell-size"),
])
def test_synth_usage_errors(tmp_path, capsys, extra, words):
    out = tmp_path / ("g.mp4" if "--video" in extra else "x.png")
    one_line_usage_error(["synth", str(out), *extra], capsys, words)
    assert not out.exists()


def test_the_calibrate_command_points_to_the_corners_flag(tmp_path, capsys):
    """Advice meant for Python (from_corners) reads as the command line's --corners."""
    import cv2
    import numpy as np
    img = np.full((120, 160), 20, np.uint8)
    img[:, :120] = 250                                  # bright to the borders: no frame
    cv2.imwrite(str(tmp_path / "white.png"), img)
    code = main(["calibrate", str(tmp_path / "white.png"), "--out", str(tmp_path / "c.json")])
    err = capsys.readouterr().err
    assert code == 1 and "give the corners with --corners" in err
    assert "from_corners" not in err
