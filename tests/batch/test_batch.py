"""The batch layer: rows, sinks, resume after a kill, failed frames, executors agree.

The per-frame function here is a dummy whose answer is known exactly: every test frame
carries its own index as the length of a bright bar on its top rows (see ``make_frames``),
so a row that ends up with another frame's values is caught.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest
from support import H, N, W, make_frames, write_folder, write_video

from pilevision import tables
from pilevision.batch.run import decimate_profile, process_frame, read_frames_table, run_batch
from pilevision.errors import PilevisionError

pytestmark = pytest.mark.video


@dataclass(frozen=True)
class Cal:
    """Stand-in calibration: pixel corners and a scale."""
    corners_px: tuple
    px_per_cm: float = 2.0


def bar_length(image) -> int:
    return int(np.count_nonzero(image[1:3, :].mean(axis=0) > 219))   # bar 250, rest < 190


def find_cal(image) -> Cal:
    return Cal(((0.0, 0.0), (W - 1.0, 0.0), (W - 1.0, H - 1.0), (0.0, H - 1.0)))


def find_cal_late(image) -> Cal:
    """Finds the 'cell' only from frame 2 on; from frame 6 on the cell has moved 5 px."""
    n = bar_length(image) // 4 - 1
    if n < 2:
        raise ValueError("no cell here")
    d = 5.0 if n >= 6 else 0.0
    return Cal(((d, 0.0), (W - 1.0 + d, 0.0), (W - 1.0 + d, H - 1.0), (d, H - 1.0)))


def dummy_fn(image, calibration, scale=1.0, fail_at=()):
    """A row whose values follow from the image exactly; fails on chosen frames."""
    n = bar_length(image) // 4 - 1          # the frame index written into the image
    if n in fail_at:
        raise ValueError(f"fit failed on purpose at {n}")
    cols = image.astype(float).mean(axis=0)
    x = np.arange(image.shape[1], dtype=float)
    return {"row": {"n_points": n, "h_m_cm": float(image.mean()) * scale,
                    "x_peak_cm": float(np.argmax(cols[8:])) + 8,
                    "px_per_cm": calibration.px_per_cm, "has_tail": bool(n % 2),
                    "not_a_column": 1},
            "profile": np.column_stack([x, cols, cols * scale])}


def flat_fn(image, calibration):
    return {"n_points": bar_length(image) // 4 - 1, "status": "ok"}


def interrupt_at_4(image, calibration):
    if bar_length(image) // 4 - 1 == 4:
        raise KeyboardInterrupt
    return dummy_fn(image, calibration)


def run(inputs, out, **kw):
    kw.setdefault("executor", "serial")
    kw.setdefault("progress", False)
    kw.setdefault("report", False)
    kw.setdefault("frame_fn", dummy_fn)
    kw.setdefault("calibrate_fn", find_cal)
    kw.setdefault("profiles_format", "csv")    # (the store: tests/batch/test_profile_store.py)
    return run_batch(inputs, out, **kw)


@pytest.fixture(scope="module")
def media(tmp_path_factory):
    d = tmp_path_factory.mktemp("media")
    frames = make_frames(N)
    write_video(d / "v.avi", frames, codec="mjpeg", pix_fmt="yuvj420p",
                options={"qscale": "2"}, corrupt={5})
    write_video(d / "ok.mkv", frames)
    write_folder(d / "imgs", frames)
    (d / "imgs" / "frame7.png").write_bytes(b"not an image")
    return d, frames


def test_rows_profiles_and_run_json(media, tmp_path):
    d, frames = media
    s = run([d / "ok.mkv", d / "imgs"], tmp_path / "out", options={"scale": 2.0}, fps=5.0)
    df = read_frames_table(tmp_path / "out" / "frames.csv")
    assert tuple(df.columns) == tables.FRAME_COLUMNS
    assert len(df) == 2 * N and s.n_frames == 2 * N and s.n_processed == 2 * N
    assert list(df["source"].unique()) == [str(d / "ok.mkv"), str(d / "imgs")]
    assert list(df["frame"]) == list(range(N)) * 2
    np.testing.assert_allclose(df["time_s"], np.tile(np.arange(N) / 5.0, 2))
    good = df[df.status == "ok"]
    assert (good["n_points"] == good["frame"]).all()          # each row has its own frame
    for _, r in good.iterrows():
        assert r.h_m_cm == pytest.approx(frames[r.frame].mean() * 2.0, rel=1e-12)
    assert df.loc[df.status == "ok", "px_per_cm"].eq(2.0).all()
    assert df["angle_deg"].isna().all() and df["u_cm_s"].isna().all()   # missing -> NaN
    bad = df[df.status == "failed"]
    assert list(bad["frame"]) == [7] and "decode" in bad["error"].iloc[0]
    assert s.counts == {"ok": 2 * N - 1, "failed": 1} and not s.all_ok
    prof = pd.read_csv(tmp_path / "out" / "profiles.csv")
    assert tuple(prof.columns) == tables.PROFILE_COLUMNS
    assert len(prof) == (2 * N - 1) * W                        # W < 200: not decimated
    p3 = prof[(prof.source == str(d / "imgs")) & (prof.frame == 3)]
    np.testing.assert_allclose(p3.h_cm, frames[3].mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(p3.h_fit_cm, 2 * frames[3].mean(axis=0), rtol=1e-12)
    info = json.loads((tmp_path / "out" / "run.json").read_text())
    assert info["counts"] == {"ok": 2 * N - 1, "failed": 1}
    assert info["options"] == {"scale": 2.0} and info["selection"]["fps"] == 5.0
    assert set(info["calibration"]) == {str(d / "ok.mkv"), str(d / "imgs")}
    assert info["calibration"][str(d / "imgs")]["px_per_cm"] == 2.0
    assert info["pilevision_version"] and info["timings"]["wall_s"] > 0


def test_corrupt_video_frame_and_failing_fit_are_failed_rows(media, tmp_path):
    d, _ = media
    s = run(d / "v.avi", tmp_path / "o", options={"fail_at": (9,)})
    df = read_frames_table(tmp_path / "o" / "frames.csv")
    assert list(df["frame"]) == list(range(N))
    assert list(df.loc[df.status == "failed", "frame"]) == [5, 9]
    assert "frame 5" in df.loc[5, "error"] and "on purpose at 9" in df.loc[9, "error"]
    assert df.loc[df.status == "failed", "h_m_cm"].isna().all()
    assert s.n_failed == 2


def test_calibration_on_first_frame_where_found_and_moved_cell(media, tmp_path, caplog):
    d, _ = media
    s = run(d / "ok.mkv", tmp_path / "o", calibrate_fn=find_cal_late, recheck_every=2)
    df = read_frames_table(tmp_path / "o" / "frames.csv")
    assert list(df.loc[df.status == "failed", "frame"]) == [0, 1]
    assert df.loc[0, "error"].startswith("calibration: ValueError: no cell here")
    # rechecks at every 2nd processed frame (frames 3, 5, 7, ...): moved from frame 6 on
    assert [f for _, f, _ in s.cell_moved] == [7, 9, 11]
    assert all(abs(shift - 5.0) < 1e-9 for *_, shift in s.cell_moved)
    assert "moved by 5.0 px" in caplog.text
    # a given calibration is used as is; calibrate_fn=False: frame_fn gets None
    s = run(d / "ok.mkv", tmp_path / "o2", calibration=Cal((), 3.0), calibrate_fn=False)
    assert read_frames_table(tmp_path / "o2" / "frames.csv")["px_per_cm"].eq(3.0).all()


def test_flat_rows_and_decimated_profiles():
    rows = process_frame({"source": "s", "frame": 3, "time_s": 0.3, "calibration": None,
                          "image": make_frames(5)[2]}, flat_fn, None, {})
    assert rows["row"]["n_points"] == 2 and rows["profile_csv"] == ""
    assert rows["row"]["frame"] == 3 and rows["row"]["status"] == "ok"
    prof = np.column_stack([np.arange(1000.0)] * 3)
    dec = decimate_profile(prof)
    assert len(dec) == 200 and dec[0, 0] == 0 and dec[-1, 0] == 999
    assert np.all(np.diff(dec[:, 0]) > 0)
    for n in (201, 222, 399):         # just above 200: every point but a few, none twice
        dec = decimate_profile(np.column_stack([np.arange(float(n))] * 3))
        assert len(dec) == 200 and dec[-1, 0] == n - 1 and np.all(np.diff(dec[:, 0]) > 0)
    assert decimate_profile({"x_cm": [0, 1], "h_cm": [2, 3]}).shape == (2, 3)
    with pytest.raises(ValueError, match="profile"):
        decimate_profile(np.zeros((4, 2)))


def test_out_dir_refused_unless_force_or_resume(media, tmp_path):
    d, _ = media
    out = tmp_path / "o"
    out.mkdir()
    (out / "something").write_text("x")
    with pytest.raises(PilevisionError, match="not empty"):
        run(d / "ok.mkv", out)
    assert run(d / "ok.mkv", out, force=True).n_frames == N
    with pytest.raises(ValueError, match="executor"):
        run(d / "ok.mkv", out, force=True, executor="threads")
    with pytest.raises(ValueError, match="workers"):
        run(d / "ok.mkv", out, force=True, executor="processes", workers=0)


def test_interrupted_then_resumed_equals_one_run(media, tmp_path):
    d, _ = media
    inputs = [d / "v.avi", d / "imgs"]
    run(inputs, tmp_path / "ref")
    ref = (tmp_path / "ref" / "frames.csv").read_text()
    with pytest.raises(KeyboardInterrupt):
        run(inputs, tmp_path / "o", frame_fn=interrupt_at_4)
    partial = read_frames_table(tmp_path / "o" / "frames.csv")
    assert list(partial["frame"]) == [0, 1, 2, 3]               # flushed before the kill
    s = run(inputs, tmp_path / "o", resume=True)
    assert s.n_skipped == 4 and s.n_processed == 2 * N - 4
    assert (tmp_path / "o" / "frames.csv").read_text() == ref
    assert ((tmp_path / "o" / "profiles.csv").read_text()
            == (tmp_path / "ref" / "profiles.csv").read_text())


def test_torn_last_line_is_dropped_on_resume(media, tmp_path):
    d, _ = media
    run(d / "imgs", tmp_path / "ref", calibrate_fn=find_cal_late)
    ref = (tmp_path / "ref" / "frames.csv").read_text()
    out = tmp_path / "o"
    out.mkdir()
    lines = ref.splitlines(keepends=True)
    # header + 6 rows, then half of the 7th row as a killed writer leaves it
    (out / "frames.csv").write_text("".join(lines[:7]) + lines[7][: len(lines[7]) // 2])
    run_json = json.loads((tmp_path / "ref" / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({"status": "running", "run": run_json["run"]}))
    s = run(d / "imgs", out, resume=True, calibrate_fn=find_cal_late)
    assert s.n_skipped == 6
    assert (out / "frames.csv").read_text() == ref


@pytest.mark.slow
def test_hard_kill_of_the_process_then_resume(media, tmp_path):
    d, _ = media
    run(d / "ok.mkv", tmp_path / "ref")
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(tmp_path.parent)!r})
        sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
        sys.path.insert(0, {str(__file__.rsplit('/', 2)[0])!r})
        from test_batch import dummy_fn, find_cal, bar_length
        from pilevision.batch.run import run_batch
        def killer(image, cal):
            if bar_length(image) // 4 - 1 == 7:
                os._exit(9)
            return dummy_fn(image, cal)
        run_batch({str(d / "ok.mkv")!r}, {str(tmp_path / "o")!r}, executor="serial",
                  frame_fn=killer, calibrate_fn=find_cal, progress=False, report=False,
                  profiles_format="csv")
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert r.returncode == 9, r.stderr.decode()
    assert len(read_frames_table(tmp_path / "o" / "frames.csv")) == 7
    run(d / "ok.mkv", tmp_path / "o", resume=True)
    for name in ("frames.csv", "profiles.csv"):
        assert (tmp_path / "o" / name).read_text() == (tmp_path / "ref" / name).read_text()


def killing_fn(image, calibration):
    """Records this worker's pid; at frame 7 kills the batch's main process (SIGKILL)."""
    import os
    import signal
    import time

    n = bar_length(image) // 4 - 1
    with open(os.path.join(os.environ["PV_TEST_PIDS"], str(os.getpid())), "w"):
        pass
    if n == 7:
        os.kill(int(os.environ["PV_TEST_MAIN"]), signal.SIGKILL)
    time.sleep(0.05)
    return dummy_fn(image, calibration)


@pytest.mark.slow
def test_workers_end_when_the_main_process_is_killed(media, tmp_path):
    """SIGKILL of the batch leaves no worker fitting frames for nobody."""
    import os
    import time

    d, _ = media
    pids = tmp_path / "pids"
    pids.mkdir()
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
        sys.path.insert(0, {str(__file__.rsplit('/', 2)[0])!r})
        os.environ["PV_TEST_MAIN"] = str(os.getpid())
        os.environ["PV_TEST_PIDS"] = {str(pids)!r}
        from test_batch import killing_fn, find_cal
        from pilevision.batch.run import run_batch
        run_batch([{str(d / "imgs")!r}] * 1 + [{str(d / "ok.mkv")!r}], {str(tmp_path / "o")!r},
                  executor="processes", workers=2, frame_fn=killing_fn, calibrate_fn=find_cal,
                  progress=False, report=False)
    """)
    # The fork server loads the compiled kernels: compiled here first (on a fresh install
    # this is the suite's first use, about 55 s, which ran past the timeout below in CI)
    from pilevision._numba import warm
    warm()
    # (without the workers' watch on the main process this hangs: they hold its pipes)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=90)
    assert r.returncode == -9, r.stderr.decode()[-2000:]
    workers = [int(p.name) for p in pids.iterdir()]
    assert workers
    deadline = time.time() + 10
    alive = workers
    while alive and time.time() < deadline:
        time.sleep(0.2)
        alive = []
        for pid in workers:
            try:
                os.kill(pid, 0)
                alive.append(pid)
            except ProcessLookupError:
                pass
    assert not alive, f"workers still running after the main process was killed: {alive}"


@pytest.mark.slow
@pytest.mark.dask
def test_executors_give_the_same_rows(media, tmp_path, caplog):
    d, _ = media
    inputs = [d / "v.avi", d / "imgs"]
    kw = {"options": {"fail_at": (2,)}}
    run(inputs, tmp_path / "serial", **kw)
    s2 = run(inputs, tmp_path / "p2", executor="processes", workers=2, **kw)
    s1 = run(inputs, tmp_path / "p1", executor="processes", workers=1, **kw)
    with caplog.at_level(logging.INFO):
        sd = run(inputs, tmp_path / "dask", executor="dask", workers=2, **kw)
    # dask's INFO lines (nannies, the dashboard) would interleave with the progress bar
    assert not [r for r in caplog.records
                if r.name.startswith("distributed") and r.levelno < logging.WARNING]
    assert (s2.workers, s1.workers, sd.workers) == (2, 1, 2)
    ref = (tmp_path / "serial" / "frames.csv").read_text()
    assert ref.count("\n") == 2 * N + 1
    for name in ("p2", "p1", "dask"):
        assert (tmp_path / name / "frames.csv").read_text() == ref, name
        assert ((tmp_path / name / "profiles.csv").read_text()
                == (tmp_path / "serial" / "profiles.csv").read_text()), name


def _free_port() -> int:
    import socket
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
@pytest.mark.dask
def test_a_separate_dask_scheduler_and_workers_give_the_same_rows(media, tmp_path):
    """--scheduler ADDRESS: a scheduler and two workers started as their own processes,
    as on a cluster (they see none of this process's state; arrays are shipped to them)."""
    import os

    pytest.importorskip("distributed")
    from dask.distributed import Client

    d, _ = media
    inputs = [d / "v.avi", d / "imgs"]
    kw = {"options": {"fail_at": (2,)}}
    run(inputs, tmp_path / "serial", **kw)
    addr = f"tcp://127.0.0.1:{_free_port()}"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [os.path.dirname(os.path.abspath(__file__)),
         os.path.dirname(os.path.dirname(os.path.abspath(__file__)))]
        + env.get("PYTHONPATH", "").split(os.pathsep))
    log = open(tmp_path / "cluster.log", "wb")
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                               "--host", "127.0.0.1", "--port", addr.rsplit(":", 1)[1],
                               "--no-dashboard"], env=env, stdout=log, stderr=log)]
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nworkers", "2",
             "--nthreads", "1", "--no-dashboard", "--local-directory", str(tmp_path / "w")],
            env=env, stdout=log, stderr=log))
        with Client(addr, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        s = run(inputs, tmp_path / "remote", executor="dask", scheduler=addr, **kw)
        with Client(addr, timeout=60) as client:   # the frames ran on that cluster
            prefixes = client.run_on_scheduler(
                lambda dask_scheduler: sorted(dask_scheduler.task_prefixes))
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()
    assert s.workers == 2
    for name in ("frames.csv", "profiles.csv"):
        assert ((tmp_path / "remote" / name).read_text()
                == (tmp_path / "serial" / name).read_text()), name
    info = json.loads((tmp_path / "remote" / "run.json").read_text())
    assert (info["executor"], info["scheduler"], info["workers"]) == ("dask", addr, 2)
    assert "dask_task" in prefixes      # the key prefix of _batch_tasks._dask_task


def cli_fn(image, calibration, **options):
    """For the command line: records what the options and calibration were."""
    return {"n_points": bar_length(image) // 4 - 1, "px_per_cm": calibration.px_per_cm,
            "a_cm": options["cell_size_cm"][0], "angle_deg": options["angle_deg"],
            "error": options["model"]}


def test_command_line(media, tmp_path, capsys):
    from pilevision.calibrate.calibration import from_corners
    from pilevision.cli.app import main

    d, _ = media
    corners = "0,0;63,0;63,47;0,47"
    common = ["--executor", "serial", "--frame-fn", "test_batch:cli_fn", "--corners", corners,
              "--cell-size", "40x20", "--angle", "33.5", "--model", "wedge", "-q"]
    out = tmp_path / "o"
    assert main(["batch", str(d / "ok.mkv"), "--out", str(out), "--no-report",
                 "--stop", "6", *common]) == 0
    df = read_frames_table(out / "frames.csv")
    assert list(df["frame"]) == list(range(6)) and (df["n_points"] == df["frame"]).all()
    cal = from_corners([[0, 0], [63, 0], [63, 47], [0, 47]], (40, 20))
    assert df["px_per_cm"].eq(cal.px_per_cm).all() and df["a_cm"].eq(40).all()
    assert df["angle_deg"].eq(33.5).all() and df["error"].eq("wedge").all()
    info = json.loads((out / "run.json").read_text())
    assert info["options"]["model"] == "wedge" and info["calibration_given"]
    assert info["calibration"]["*"]["corners_px"][1] == [63.0, 0.0]
    # a failed frame: exit 1; the non-empty folder is refused in one line (a usage error,
    # exit 2); --force works
    assert main(["batch", str(d / "imgs"), "--out", str(out), "--no-report", *common]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not empty" in err[0] and "--force" in err[0]
    assert main(["batch", str(d / "imgs"), "--out", str(out), "--no-report", "--force",
                 *common]) == 1
    assert read_frames_table(out / "frames.csv").status.value_counts()["failed"] == 1
    # usage errors: exit 2
    assert main(["batch", str(d / "imgs"), "--out", str(out), "--step", "0"]) == 2
    assert main(["batch", str(d / "imgs"), "--out", str(out), "--cell-size", "45"]) == 2
    assert main(["batch", str(d / "imgs"), "--out", str(out), "--corners", "1,2;3"]) == 2
    assert main(["batch", str(d / "imgs"), "--out", str(tmp_path / "n"), "--executor",
                 "serial", "--scheduler", "tcp://x:1", "--frame-fn", "test_batch:cli_fn",
                 "-q"]) == 2


def mean_fn(image, calibration):
    return {"h_m_cm": float(image.mean()), "a_cm": float(image[:, :8].mean()),
            "px_per_cm": calibration.px_per_cm}


def test_video_chunks_decoded_in_workers_give_the_same_rows(tmp_path):
    video = tmp_path / "long.mp4"
    write_video(video, make_frames(60), codec="libx264", pix_fmt="yuv420p",
                options={"crf": "18", "g": "7", "bf": "2"})
    kw = {"frame_fn": mean_fn, "start": 2, "step": 3}
    run(video, tmp_path / "serial", **kw)
    ref = (tmp_path / "serial" / "frames.csv").read_text()
    assert ref.count("\n") == 1 + len(range(2, 60, 3))
    s = run(video, tmp_path / "seg", executor="processes", workers=2, **kw)
    assert (tmp_path / "seg" / "frames.csv").read_text() == ref
    assert s.n_processed == 20
    run(video, tmp_path / "ship", executor="processes", workers=2, split_videos=False, **kw)
    assert (tmp_path / "ship" / "frames.csv").read_text() == ref
    # resume from a torn table with segments: skipped frames are not redone
    lines = ref.splitlines(keepends=True)
    out = tmp_path / "resumed"
    out.mkdir()
    (out / "frames.csv").write_text("".join(lines[:9]) + lines[9][:20])
    (out / "run.json").write_text(json.dumps(
        {"status": "running",
         "run": json.loads((tmp_path / "serial" / "run.json").read_text())["run"]}))
    s = run(video, out, executor="processes", workers=2, resume=True, **kw)
    assert (s.n_skipped, s.n_processed) == (8, 12)
    assert (out / "frames.csv").read_text() == ref


def test_command_line_calibration_file(media, tmp_path):
    from pilevision.calibrate.calibration import from_corners
    from pilevision.cli.app import main

    d, _ = media
    cal = from_corners([[1, 2], [60, 1], [62, 45], [0, 46]], (45, 22))
    cal.to_json(tmp_path / "cal.json")
    args = ["batch", str(d / "ok.mkv"), "--out", str(tmp_path / "o"), "--no-report", "-q",
            "--executor", "serial", "--frame-fn", "test_batch:cli_fn", "--stop", "3"]
    assert main([*args, "--calibration", str(tmp_path / "cal.json")]) == 0
    df = read_frames_table(tmp_path / "o" / "frames.csv")
    assert df["px_per_cm"].eq(cal.px_per_cm).all() and len(df) == 3
    assert main([*args, "--force", "--calibration", str(tmp_path / "cal.json"),
                 "--corners", "0,0;63,0;63,47;0,47"]) == 2
    (tmp_path / "bad.json").write_text("{")
    assert main([*args, "--force", "--calibration", str(tmp_path / "bad.json")]) == 2


def test_profiles_sorted_by_blocks_streaming(tmp_path):
    """The final profiles.csv: frames in order, a frame written twice keeps its last block,
    a torn last line dropped, resume's filter honoured."""
    from pilevision.batch.sinks import sort_csv_blocks
    cols = ("source", "frame", "x_cm", "h_cm", "h_fit_cm")
    p = tmp_path / "profiles.csv"
    lines = [",".join(cols),
             "a.mp4,2,0.1,1.0,1.0", "a.mp4,2,0.2,0.9,0.9",
             "a.mp4,0,0.1,3.0,3.0",
             "b.mp4,1,0.1,5.0,5.0",
             "a.mp4,1,0.1,2.0,2.0",
             "a.mp4,0,0.1,3.5,3.5", "a.mp4,0,0.2,3.4,3.4"]   # frame 0 again: the last wins
    p.write_text("\n".join(lines) + "\na.mp4,3,0.1,9")         # torn last line
    order = {"a.mp4": 0, "b.mp4": 1}
    sort_csv_blocks(p, cols, lambda src, frame: (order[src], frame))
    assert p.read_text().splitlines() == [lines[0], lines[6], lines[7], lines[5], lines[1],
                                          lines[2], lines[4]]
    sort_csv_blocks(p, cols, None, keep=lambda src, frame: frame != 1)
    assert p.read_text().splitlines() == [lines[0], lines[6], lines[7], lines[1], lines[2]]


def test_sorted_profiles_are_left_alone_and_quoted_sources_parse(tmp_path):
    """A file already in order is not rewritten (same inode, same bytes); a source name
    with a comma (quoted by the csv writer) still keys its blocks."""
    import csv
    import os

    from pilevision.batch.sinks import fmt_cell, fmt_float_rows, sort_csv_blocks
    cols = ("source", "frame", "x_cm", "h_cm", "h_fit_cm")
    p = tmp_path / "profiles.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        for src, frame in (("a,b.mp4", 0), ("a,b.mp4", 1), ("c.mp4", 0)):
            w.writerow([src, frame, "0.1", "1.0", ""])
    before, ino = p.read_bytes(), os.stat(p).st_ino
    order = {"a,b.mp4": 0, "c.mp4": 1}
    sort_csv_blocks(p, cols, lambda src, frame: (order[src], frame))
    assert p.read_bytes() == before and os.stat(p).st_ino == ino
    sort_csv_blocks(p, cols, lambda src, frame: (-order[src], -frame))   # now it moves
    rows = list(csv.reader(p.read_text().splitlines()))[1:]
    assert [(r[0], r[1]) for r in rows] == [("c.mp4", "0"), ("a,b.mp4", "1"),
                                             ("a,b.mp4", "0")]
    a = np.array([[0.1, np.nan, 1 / 3], [2.0, -1e-300, 7.25]])
    assert fmt_float_rows(a) == [[fmt_cell(v) for v in row] for row in a]


@pytest.mark.parametrize("source", ["/data/run 1/f.jpg", "a,b.mp4", 'q"uote.mp4'])
def test_profile_text_is_the_csv_writer_of_the_cells(source):
    """The fast profile lines equal csv.writer over fmt_cell cells, and read back exactly."""
    import csv
    import io

    from pilevision.batch.sinks import fmt_cell, profile_csv_text
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 3)) * 10
    a[::7, 2] = np.nan
    a[3, 1], a[5, 0], a[6, 2] = -1e-300, 1 / 3, 2.0 ** 70
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(
        [source, 4, *(fmt_cell(v) for v in row)] for row in a)
    text = profile_csv_text(source, 4, a)
    assert text == buf.getvalue()
    back = [[float(c) if c else np.nan for c in r[2:]] for r in csv.reader(text.splitlines())]
    np.testing.assert_array_equal(np.array(back), a)
    assert profile_csv_text(source, 4, np.empty((0, 3))) == ""


def test_profile_on_the_micro_grid_is_written_with_six_decimals_exactly():
    """Profiles rounded to 1e-6 cm (the pipeline's) take the compiled six-decimal path: the
    same cells csv.reader gives back, to the bit, whatever the sign and size."""
    import csv

    from pilevision.batch.sinks import on_grid, profile_csv_text
    rng = np.random.default_rng(3)
    a = np.round(rng.uniform(-1, 1, (400, 3)) * 10.0 ** rng.uniform(-7, 8.9, (400, 3)), 6)
    a[::9, 1] = np.nan
    a[0] = [0.0, -0.0, 999999999.999999]
    a[1] = [-0.000001, 0.000001, -123.4]
    assert on_grid(a) and not on_grid(a + 1e-7) and not on_grid(np.array([[2e9, 0, 0]]))
    assert not on_grid(np.array([[np.inf, 0.5, 0.0]]))      # (repr writes it: "inf")
    assert profile_csv_text("s", 0, np.array([[np.inf, -np.inf, 0.5]])) == "s,0,inf,-inf,0.5\n"
    text = profile_csv_text('q"u,x.mp4', 7, a)
    rows = list(csv.reader(text.splitlines()))
    assert all(r[:2] == ['q"u,x.mp4', "7"] for r in rows) and len(rows) == len(a)
    assert rows[0][2:] == ["0.000000", "0.000000", "999999999.999999"]
    assert rows[1][2:] == ["-0.000001", "0.000001", "-123.400000"]
    assert rows[9][3] == ""
    back = np.array([[float(c) if c else np.nan for c in r[2:]] for r in rows])
    np.testing.assert_array_equal(back, a)


def test_image_file_tasks_go_to_the_pool_in_chunks():
    """Image files are grouped (in order, none lost); video chunks and shipped arrays are not.
    Full chunks while many frames follow (each task costs the main process about 1 ms),
    then smaller ones, so that two workers finish together: 500 frames in chunks of 16
    alone would leave one worker 12 frames of work after the other."""
    import heapq

    from pilevision.batch.tasks import _chunked

    def makespan(sizes, workers=2):      # each chunk to the first worker free
        done = [0] * workers
        for n in sizes:
            heapq.heapreplace(done, done[0] + n)
        return max(done)

    files = [{"path": f"f{i}.jpg", "image": None, "frame": i} for i in range(7)]
    seg = {"video_chunk": object()}
    arr = {"image": np.zeros((2, 2)), "frame": 99}
    out = list(_chunked(files[:5] + [seg, arr] + files[5:], 4))
    assert [t for t in out if "chunk" not in t] == [seg, arr]
    assert out.index(seg) == out.index(arr) - 1 and all(
        "chunk" in t for t in out[:out.index(seg)])
    got = [t["frame"] for c in out if "chunk" in c for t in c["chunk"]]
    assert got == list(range(7))
    assert all(1 <= len(c["chunk"]) <= 4 for c in out if "chunk" in c)

    files = [{"path": f"f{i}.jpg", "image": None, "frame": i} for i in range(500)]
    sizes = [len(c["chunk"]) for c in _chunked(files, 16, workers=2)]
    assert sum(sizes) == 500 and max(sizes) == 16 and sizes[-1] == 1
    assert sizes.count(16) >= 25 and len(sizes) <= 45        # few tasks
    assert makespan(sizes) == 250                             # both finish together
    assert makespan([16] * 31 + [4]) == 256


def test_a_source_with_no_frames_or_no_video_is_a_failed_row(media, tmp_path):
    """An audio-only file, a video cut after its header, a --start past the end: one failed
    row naming the file and why, and the other inputs go on."""
    import av

    d, frames = media
    audio = tmp_path / "audio.mkv"
    with av.open(str(audio), "w") as c:
        s = c.add_stream("pcm_s16le", rate=8000)
        f = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16",
                                       layout="mono")
        f.rate = 8000
        for p in list(s.encode(f)) + list(s.encode()):
            c.mux(p)
    data = (d / "ok.mkv").read_bytes()
    with av.open(str(d / "ok.mkv")) as c:
        first_packet = next(c.demux(c.streams.video[0])).pos
    header_only = tmp_path / "hdr.mkv"
    header_only.write_bytes(data[:first_packet])
    s = run([audio, header_only, d / "imgs"], tmp_path / "o")
    df = read_frames_table(tmp_path / "o" / "frames.csv")
    bad = df[df.source.isin([str(audio), str(header_only)])]
    assert len(bad) == 2 and (bad.status == "failed").all()
    assert "no video stream" in bad.error.iloc[0] and str(audio) in bad.error.iloc[0]
    assert "no frame could be decoded" in bad.error.iloc[1]
    assert (df[df.source == str(d / "imgs")].status == "ok").sum() == N - 1   # frame7 bad
    assert s.counts["failed"] == 3
    # --start past the end: said so
    run(d / "imgs", tmp_path / "o2", start=50)
    df = read_frames_table(tmp_path / "o2" / "frames.csv")
    assert len(df) == 1 and df.frame.iloc[0] == 50 and "past its last frame" in df.error.iloc[0]


def test_odd_names_run_and_resume(media, tmp_path, monkeypatch, capsys):
    """A video named with bytes that are not UTF-8, one spelled './v.mkv', an output path
    under a file: rows named consistently, resume finds them, one-line errors."""
    import os
    import shutil

    from pilevision.cli.app import main

    d, _ = media
    odd = os.fsdecode(b"caf\xe9.mkv")
    shutil.copy(d / "ok.mkv", tmp_path / odd)
    shutil.copy(d / "ok.mkv", tmp_path / "v.mkv")
    monkeypatch.chdir(tmp_path)
    s = run([odd, "./v.mkv"], "o")
    df = read_frames_table(tmp_path / "o" / "frames.csv")
    assert list(df.source.unique()) == ["caf\ufffd.mkv", "v.mkv"] and s.n_failed == 0
    again = run([odd, "v.mkv"], "o", resume=True)
    assert again.n_processed == 0 and again.n_skipped == 2 * N
    (tmp_path / "afile").write_text("x")
    code = main(["batch", "v.mkv", "--out", "afile/sub", "--executor", "serial",
                 "--frame-fn", "test_batch:cli_fn", "--corners", "0,0;63,0;63,47;0,47", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "afile" in err[0], err


def test_resume_with_other_settings_is_refused(media, tmp_path):
    """Rows of two settings must not mix: another --fps, option or selection on --resume
    is a usage error naming what changed; the same settings resume."""
    from pilevision.errors import OutputExistsError

    d, _ = media
    with pytest.raises(KeyboardInterrupt):
        run(d / "imgs", tmp_path / "o", fps=5.0, frame_fn=interrupt_at_4)
    with pytest.raises(OutputExistsError, match=r"fps: 5\.0 then, 25\.0 now") as e:
        run(d / "imgs", tmp_path / "o", fps=25.0, resume=True)
    assert "\n" not in str(e.value)
    with pytest.raises(OutputExistsError, match=r"options scale: None then, 3\.0 now"):
        run(d / "imgs", tmp_path / "o", fps=5.0, options={"scale": 3.0}, resume=True)
    with pytest.raises(OutputExistsError, match="step"):
        run(d / "imgs", tmp_path / "o", fps=5.0, step=2, resume=True)
    s = run(d / "imgs", tmp_path / "o", fps=5.0, resume=True)
    assert s.n_skipped == 4 and s.n_frames == N
    df = read_frames_table(tmp_path / "o" / "frames.csv")
    np.testing.assert_allclose(df["time_s"], np.arange(N) / 5.0)


def test_a_given_calibration_that_does_not_fit_the_frames_is_refused(tmp_path):
    """Corners measured on a 640x360 image, given for 1280x720 frames (a calibration
    without its image size): every row would be wrong. Checked on each input's first
    frame before anything is written: the cell's edges must be where the corners say."""
    from pilevision.calibrate.calibration import find_cell, from_corners
    from pilevision.errors import CalibrationError
    from pilevision.synth import Camera, Scene, render

    big = render(Scene(), Camera(width=1280, height=720), seed=0)
    small = render(Scene(), Camera(width=640, height=360), seed=0)
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "f0.jpg").write_bytes(big.encoded)
    wrong = from_corners(small.truth.corners_px)            # no image size: not caught so
    with pytest.raises(CalibrationError, match="edges are not where its corners put them"):
        run(folder, tmp_path / "o", calibration=wrong, frame_fn=flat_fn,
            options={"response": "srgb"})
    assert not (tmp_path / "o").exists()
    # checked on the first frame that reads, when the first selected one does not
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / "f0.jpg").write_bytes(b"not a JPEG")
    (damaged / "f1.jpg").write_bytes(big.encoded)
    with pytest.raises(CalibrationError, match="edges are not where its corners put them"):
        run(damaged, tmp_path / "o", calibration=wrong, frame_fn=flat_fn,
            options={"response": "srgb"})
    right = from_corners(find_cell(big.image, response="srgb").corners_px)
    s = run(folder, tmp_path / "o2", calibration=right, frame_fn=flat_fn,
            options={"response": "srgb"})
    assert s.n_processed == 1


def test_frame_flags_reach_frames_csv_and_are_counted_in_the_summary(tmp_path):
    """A batch user sees each frame's warnings: a pile whose away flank reaches the wall
    has its 'tail cut off' flag in frames.csv's flags column (before, flags reached only
    the single-image JSON), and summary.json counts the frames per kind of flag."""
    import cv2

    from pilevision.synth import Camera, Scene, render
    r = render(Scene(material="sand", model="wedge", angle_deg=20.0, h_m_cm=18.0,
                     x_p_cm=4.0), Camera(width=960, height=540), seed=2)
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"f{i}.png"), cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR))
    from pilevision.calibrate.calibration import from_corners
    cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
    s = run_batch(d, tmp_path / "out", executor="serial", progress=False, calibration=cal,
                  options={"material": "sand", "model": "wedge", "response": "srgb"})
    assert s.n_processed == 3
    df = read_frames_table(tmp_path / "out" / "frames.csv")
    assert tuple(df.columns) == tables.FRAME_COLUMNS
    assert df["flags"].str.contains("pile reaches the right wall: tail cut off").all()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    by_flag = summary["frame_counts"]["by_flag"]
    assert by_flag["tail_cut_right"] == 3
    assert "flagged: tail_cut_right (The pile reaches the right wall" in \
        (tmp_path / "out" / "report.html").read_text()


def test_resume_refuses_another_take_under_the_same_name(media, tmp_path):
    """A video replaced by another take of the same name (or a folder whose files were
    renamed or inserted) between a killed run and its --resume: the rows of both went
    into one table and one fit (h_m jumped from 8.3 to 13.6 cm at the frame where the
    run resumed). Refused, naming the input; files appended to a folder resume."""
    import shutil

    from pilevision.errors import OutputExistsError

    d, frames = media
    vid = tmp_path / "take.mkv"
    shutil.copy2(d / "ok.mkv", vid)
    with pytest.raises(KeyboardInterrupt):
        run(vid, tmp_path / "o", frame_fn=interrupt_at_4)
    write_video(vid, [255 - f for f in frames])             # another take, same name
    with pytest.raises(OutputExistsError, match="take.mkv: another contents"):
        run(vid, tmp_path / "o", resume=True)
    shutil.copy2(d / "ok.mkv", vid)           # the first take again (its time kept)
    assert run(vid, tmp_path / "o", resume=True).n_skipped == 4

    imgs = tmp_path / "imgs"
    write_folder(imgs, frames[:6])
    with pytest.raises(KeyboardInterrupt):
        run(imgs, tmp_path / "f", frame_fn=interrupt_at_4)
    write_folder(imgs, frames[6:8], pattern="frame9{}.png")  # appended after frame5
    s = run(imgs, tmp_path / "f", resume=True)
    assert s.n_skipped == 4 and s.n_frames == 8
    (imgs / "frame0.png").rename(imgs / "frame00.png")      # sorts the same, new name
    with pytest.raises(KeyboardInterrupt):
        run(imgs, tmp_path / "g", frame_fn=interrupt_at_4)
    write_folder(imgs, frames[:1], pattern="frame1a{}.png")  # inserted among the done ones
    with pytest.raises(OutputExistsError, match="imgs: its first 8 files"):
        run(imgs, tmp_path / "g", resume=True)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_worker_keeps_freed_memory_for_the_next_frame():
    """A worker's frame arrays are reused from frame to frame: after the setting, a freed
    8 MiB array's pages serve the next one without a page fault (a fresh process without
    it maps them anew: ~400 faults the second time)."""
    code = textwrap.dedent("""
        import resource, numpy as np
        from pilevision.batch.tasks import _keep_freed_memory
        assert _keep_freed_memory()
        def faults():
            return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        out = []
        for _ in range(3):
            f0 = faults()
            a = np.ones(8 << 20, np.uint8)
            out.append(faults() - f0)
            del a
        print(out[1])
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       check=True)
    assert int(r.stdout) < 50, r.stdout
