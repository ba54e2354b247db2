"""Reading inputs: image files read as ``fit`` reads them, folders with odd entries."""

import json
import logging
import os
import shutil
from pathlib import Path

import pandas as pd
import pytest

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


def _folder_with(tmp_path, make_odd):
    from support import make_frames, write_folder

    folder = tmp_path / "imgs"
    write_folder(folder, make_frames(3))
    make_odd(folder)
    return folder


@pytest.mark.parametrize("odd, said", [
    (lambda d: (os.symlink(d / "loop_b.png", d / "loop_a.png"),
                os.symlink(d / "loop_a.png", d / "loop_b.png")), "symbolic link loop"),
    (lambda d: os.mkfifo(d / "pipe.png"), "FIFO"),
    (lambda d: (d / "x.jpg").mkdir(), "a folder"),
    (lambda d: os.symlink(d / "gone.png", d / "dangling.png"), "dangling symbolic link"),
], ids=["symlink-loop", "fifo", "folder-named-x.jpg", "dangling-link"])
def test_an_odd_folder_entry_is_skipped_with_a_word_and_the_frames_are_read(
        tmp_path, caplog, odd, said):
    """Each entry that cannot be a frame is one warning naming it; the good frames are all
    read (a link loop aborted the folder; a FIFO would block the reader if opened)."""
    from pilevision.io.sources import iter_frames

    folder = _folder_with(tmp_path, odd)
    with caplog.at_level(logging.WARNING, logger="pilevision.io"):
        items = list(iter_frames(folder))
    assert [(it.frame, it.ok) for it in items] == [(0, True), (1, True), (2, True)]
    assert all(os.path.basename(it.path).startswith("frame") for it in items)
    said_lines = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert said_lines and all(said in m and "skipped" in m for m in said_lines), said_lines
    assert all(str(folder) in m for m in said_lines)


def test_an_odd_match_of_a_glob_is_skipped_with_a_word(tmp_path, caplog):
    from pilevision.io.sources import expand_inputs

    folder = _folder_with(tmp_path, lambda d: os.mkfifo(d / "pipe.png"))
    with caplog.at_level(logging.WARNING, logger="pilevision.io"):
        (src,) = expand_inputs(str(folder / "*.png"))
    assert len(src.paths) == 3
    assert any("pipe.png" in r.getMessage() and "FIFO" in r.getMessage()
               for r in caplog.records)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root reads files whatever their mode")
def test_an_unreadable_file_is_a_failed_frame_naming_it(tmp_path):
    from pilevision.io.sources import iter_frames

    folder = _folder_with(tmp_path, lambda d: None)
    locked = folder / "frame1.png"
    locked.chmod(0)
    try:
        items = list(iter_frames(folder))
    finally:
        locked.chmod(0o644)
    assert [it.ok for it in items] == [True, False, True]
    assert "frame1.png" in items[1].error and "ermission" in items[1].error
