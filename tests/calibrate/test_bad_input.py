"""Bad input to the calibration options: one line, exit 2, naming the option."""

import json

import pytest

from pilevision.cli.app import main
from pilevision.synth import Camera, Scene, render


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    big = render(Scene(), Camera(width=640, height=360), seed=0).save(d / "big.jpg")
    small = render(Scene(), Camera(width=480, height=270), seed=0).save(d / "small.jpg")
    return big, small


def test_a_calibration_from_another_image_size(frames, tmp_path, capsys):
    big, small = frames
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(big), "--out", str(cal)]) == 0
    assert json.loads(cal.read_text())["image_size"] == [640, 360]
    capsys.readouterr()
    for cmd in (["fit", str(small)], ["batch", str(small), "--out", str(tmp_path / "run")]):
        assert main([*cmd, "--calibration", str(cal)]) == 2
        err = capsys.readouterr().err.strip()
        assert "--calibration" in err and "640x360" in err and "480x270" in err, err
        assert len(err.splitlines()) == 1
    assert main(["fit", str(big), "--calibration", str(cal), "--material", "sugar"]) == 0


def test_an_unreadable_board_photo(tmp_path, capsys):
    bad = tmp_path / "board.jpg"
    bad.write_text("not an image")
    code = main(["calibrate", str(bad), "--board", "chessboard:9x6:2.5",
                 "--out", str(tmp_path / "c.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--board" in err and "board.jpg" in err, err


def test_a_board_spec_that_does_not_parse(frames, tmp_path, capsys):
    code = main(["calibrate", str(frames[0]), "--board", "chessboard:9x6",
                 "--out", str(tmp_path / "c.json")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--board" in err and "chessboard:COLSxROWS:SQUARE_CM" in err, err
