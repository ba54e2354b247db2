"""Reading inputs: image files read as ``fit`` reads them, folders with odd entries."""

import json
import shutil
from pathlib import Path

import pandas as pd

SAND = Path(__file__).resolve().parents[2] / "data" / "samples" / "sand.jpg"


def test_fit_and_batch_give_one_colour_jpeg_the_same_row(tmp_path, capsys):
    """``fit`` and ``batch`` read an image file with one reader and turn its colour grey
    the same way (batch had OpenCV's Rec. 601 grey: v 0.007 % off on this render)."""
    from pilevision.cli.app import main

    folder = tmp_path / "imgs"
    folder.mkdir()
    shutil.copy(SAND, folder / "sand.jpg")
    options = ["--material", "sand", "--response", "srgb"]
    capsys.readouterr()
    assert main(["fit", str(folder / "sand.jpg"), "--json", *options]) == 0
    fit = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["batch", str(folder), "--out", str(tmp_path / "out"), "-q", *options]) == 0
    row = pd.read_csv(tmp_path / "out" / "frames.csv").iloc[0]
    assert row["status"] == "ok"
    for key in ("h_m_cm", "angle_deg", "v_cm_s"):
        assert row[key] == fit[key], key
