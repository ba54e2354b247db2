"""What --resume continues: the inputs' identity, a damaged profiles.csv repaired without
loss, an unreadable run.json refused, leftovers of a cut write cleaned."""

from __future__ import annotations

import json

import pytest
from support import make_frames, write_folder
from test_batch import dummy_fn, find_cal, interrupt_at_4

from pilevision.batch.resume import ROWS_INDEX, profile_rows_in
from pilevision.batch.run import run_batch
from pilevision.errors import OutputExistsError


def run(inputs, out, **kw):
    kw.setdefault("executor", "serial")
    kw.setdefault("progress", False)
    kw.setdefault("report", False)
    kw.setdefault("frame_fn", dummy_fn)
    kw.setdefault("calibrate_fn", find_cal)
    kw.setdefault("profiles_format", "csv")  # (the CSV's repair; the store's: test_profile_store)
    return run_batch(inputs, out, **kw)


@pytest.fixture()
def folders(tmp_path):
    frames = make_frames(10)
    a, b = tmp_path / "a", tmp_path / "b"
    write_folder(a, frames)
    write_folder(b, frames)
    run(a, tmp_path / "ref")
    return a, b, frames, tmp_path / "ref"


def tables(out):
    return [(out / n).read_bytes() for n in ("frames.csv", "profiles.csv")]


def test_another_folder_or_other_pictures_under_the_same_names_are_refused(folders, tmp_path):
    a, b, frames, _ = folders
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt):
        run(a, out, frame_fn=interrupt_at_4)
    with pytest.raises(OutputExistsError, match=r"inputs: .*a then, not now.*b now, not then"):
        run(b, out, resume=True)
    with pytest.raises(OutputExistsError, match=r"inputs: .*b now, not then"):
        run([a, b], out, resume=True)
    # the same names, other pictures (sizes differ): refused, naming the first that differs
    write_folder(a, [255 - f for f in frames])
    with pytest.raises(OutputExistsError, match=r"a: its first 10 files .*file \d+: \['frame"):
        run(a, out, resume=True)


def test_run_json_records_each_input_and_the_profile_rows(folders):
    a, _, frames, ref = folders
    rec = json.loads((ref / "run.json").read_text())
    ident = rec["run"]["inputs"][str(a)]
    assert ident["kind"] == "images"
    assert [f[0] for f in ident["files"]] == [f"frame{i}.png" for i in range(10)]
    assert [f[1] for f in ident["files"]] == [(a / f"frame{i}.png").stat().st_size
                                              for i in range(10)]
    have = profile_rows_in(ref / "profiles.csv")
    assert {(s, f): n for s, pairs in rec["profile_rows"].items() for f, n in pairs} == have
    assert set(have.values()) == {frames[0].shape[1]}     # one row a column, every frame
    assert not (ref / ROWS_INDEX).exists()


@pytest.mark.parametrize("damage", ["cut", "deleted"])
def test_a_damaged_profiles_csv_is_repaired_without_loss(folders, tmp_path, damage):
    a, _, _, ref = folders
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt):
        run(a, out, frame_fn=interrupt_at_4)                # frames 0-3 done
    path = out / "profiles.csv"
    data = path.read_bytes()
    if damage == "cut":
        path.write_bytes(data[: len(data) * 2 // 3])        # frames 0, 1 whole, 2 partial
    else:
        path.unlink()
    s = run(a, out, resume=True)
    assert s.n_skipped == (2 if damage == "cut" else 0)
    assert tables(out) == tables(ref)
    # and on a finished run (its counts in run.json)
    run(a, out, resume=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    s = run(a, out, resume=True)
    assert 0 < s.n_processed < 10
    assert tables(out) == tables(ref)


def test_a_garbage_run_json_is_refused_and_leftover_temporary_files_removed(folders,
                                                                            tmp_path):
    a, _, _, ref = folders
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt):
        run(a, out, frame_fn=interrupt_at_4)
    good = (out / "run.json").read_text()
    for garbage in ("{not json", "[]", '{"status": "running"}', ""):
        (out / "run.json").write_text(garbage)
        with pytest.raises(OutputExistsError, match=r"run.json: damaged.*--force"):
            run(a, out, resume=True, options={"scale": 99.0})   # never skips the check
    (out / "run.json").unlink()
    with pytest.raises(OutputExistsError, match=r"run.json: missing"):
        run(a, out, resume=True)
    (out / "run.json").write_text(good)
    (out / ".profiles.csv.k2j3.tmp").write_bytes(b"cut short by a full disk")
    run(a, out, resume=True)
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*.tmp"))
    assert tables(out) == tables(ref)


def test_the_command_line_says_what_differs_in_one_line(folders, tmp_path, capsys):
    from pilevision.cli.app import main

    a, b, _, ref = folders
    argv = ["batch", str(a), "--out", str(ref), "--resume", "--frame-fn",
            "test_batch:dummy_fn", "--no-report", "-q"]
    (ref / "run.json").write_text("garbage")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run.json: damaged" in err[0]


def test_run_json_says_how_a_run_ended_early(folders, tmp_path):
    a, _, _, ref = folders
    with pytest.raises(KeyboardInterrupt):
        run(a, tmp_path / "i", frame_fn=interrupt_at_4)
    rec = json.loads((tmp_path / "i" / "run.json").read_text())
    assert rec["status"] == "interrupted" and rec["n_processed"] == 4

    def broken_writer(*args, **kw):
        raise OSError(28, "No space left on device", str(tmp_path / "f" / "frames.csv"))

    import pilevision.batch.run as batch_run
    orig = batch_run._final_tables
    batch_run._final_tables = broken_writer
    try:
        with pytest.raises(OSError):
            run(a, tmp_path / "f")
    finally:
        batch_run._final_tables = orig
    rec = json.loads((tmp_path / "f" / "run.json").read_text())
    assert rec["status"] == "failed" and "No space left" in rec["error"]
    s = run(a, tmp_path / "f", resume=True)                 # everything so far kept
    assert s.n_skipped == 10 and tables(tmp_path / "f") == tables(ref)


def sigterm_at_4(image, calibration, **options):
    import os
    import signal

    from test_batch import bar_length

    if bar_length(image) // 4 - 1 == 4:
        os.kill(os.getpid(), signal.SIGTERM)
    return dummy_fn(image, calibration)


def test_sigterm_on_the_command_line_is_143_and_one_line(folders, tmp_path, capsys):
    import signal

    from pilevision.cli.app import main

    a, _, _, ref = folders
    out = tmp_path / "o"
    argv = ["batch", str(a), "--out", str(out), "--frame-fn",
            "test_resume_state:sigterm_at_4", "--no-report", "-q", "--executor", "serial"]
    import pilevision.batch.run as batch_run
    orig = batch_run._default_calibrate_fn
    batch_run._default_calibrate_fn = lambda options: find_cal
    try:
        assert main(argv) == 143
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL   # (called in-process)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        batch_run._default_calibrate_fn = orig
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["pilevision: interrupted: resume with --resume"]
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    assert len(read_rows(out / "frames.csv")) == 4


def read_rows(path):
    return path.read_text().splitlines()[1:]
