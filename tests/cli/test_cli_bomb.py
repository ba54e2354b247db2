"""``pilevision fit`` and ``batch`` on a decompression bomb: one line, not a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))   # (its file makers)
from test_bomb import bomb_jpeg, bomb_png  # noqa: E402

from pilevision.cli.app import main  # noqa: E402


def test_fit_says_one_line_and_how_to_raise_the_limit(tmp_path, capsys):
    for make, name in ((bomb_png, "b.png"), (bomb_jpeg, "b.jpg")):
        make(tmp_path / name)
        assert main(["fit", str(tmp_path / name)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert "60000x60000" in err[0] and "PILEVISION_MAX_PIXELS" in err[0]


def test_fit_in_a_fresh_process_prints_no_traceback(tmp_path):
    bomb_png(tmp_path / "b.png")
    r = subprocess.run([sys.executable, "-m", "pilevision", "fit", str(tmp_path / "b.png")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr, r.stderr


def test_batch_makes_it_a_failed_row(tmp_path):
    import numpy as np
    from PIL import Image

    from pilevision.batch.run import read_frames_table, run_batch

    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(2):
        Image.fromarray(np.full((64, 64), 100 + i, np.uint8)).save(folder / f"f{i}.png")
    bomb_png(folder / "f2.png")
    run_batch(folder, tmp_path / "out", executor="serial", progress=False, report=False,
              frame_fn=_row, calibrate_fn=False)
    t = read_frames_table(tmp_path / "out" / "frames.csv")
    assert list(t["status"]) == ["ok", "ok", "failed"]
    assert "PILEVISION_MAX_PIXELS" in t["error"].iloc[2]


def _row(image, calibration):
    return {"n_points": int(image.mean())}
