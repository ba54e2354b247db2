import json

import cv2

from pilevision.cli.app import main


def test_synth_still_and_refuses_overwrite(tmp_path, capsys):
    out = tmp_path / "s.png"
    args = [str(out), "--size", "320x180", "--material", "sand", "--seed", "3", "-q"]
    assert main(["synth", *args]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert img.shape == (180, 320, 3)
    truth = json.loads(out.with_suffix(".json").read_text())
    assert truth["scene"]["material"] == "sand" and truth["image_size"] == [320, 180]
    assert main(["synth", *args]) == 2    # refusing to overwrite is a usage error
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0] and str(out) in err[0]
    assert main(["synth", *args, "--force"]) == 0


def test_synth_video(tmp_path):
    out = tmp_path / "g.mp4"
    assert main(["synth", str(out), "--video", "--frames", "3", "--size", "160x90", "-q"]) == 0
    assert out.exists() and (tmp_path / "g_truth.csv").exists()


def test_synth_bad_values_are_one_line_errors(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "x.png"), "--h-m", "40", "-q"]) == 1
    assert "h_m_cm" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "x.png"), "--size", "big"]) == 2   # a usage error


def test_version(capsys):
    assert main(["--version"]) == 0
    assert "pilevision" in capsys.readouterr().out


def test_synth_output_names_say_the_format(tmp_path, capsys):
    for args, words, code in ((["s16.jpg", "--bit-depth", "16"], "name it .png", 2),
                              (["x.gif"], ".png, .jpg", 2),
                              (["v.mp4", "--video", "--law", "1,2"], "--law 1,2", 1)):
        assert main(["synth", str(tmp_path / args[0]), *args[1:], "--size", "320x180"]) == code
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    assert not list(tmp_path.iterdir())
