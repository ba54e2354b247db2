"""Real processes against one output folder: concurrent runs, kills, Ctrl-C, then resume.

A few tries of each kind (``benchmarks/bench_faults.py`` runs the full campaign)."""

from __future__ import annotations

import random

import faults
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.video]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    media = faults.make_media(d / "media")
    faults.reference(media, d / "ref")
    return media, d / "ref"


@pytest.mark.parametrize("i", range(2))
def test_a_second_run_with_force_is_refused_and_the_first_completes(setup, tmp_path, i):
    media, ref = setup
    o = faults.try_concurrent_force(media, tmp_path / "out", ref)
    assert o.ok, o.detail


@pytest.mark.parametrize("seed", range(2))
def test_two_resumes_started_together_one_refused(setup, tmp_path, seed):
    media, ref = setup
    o = faults.try_concurrent_resume(media, tmp_path / "out", ref, random.Random(seed))
    assert o.ok, o.detail


def test_report_is_refused_while_a_batch_writes(setup, tmp_path):
    media, _ = setup
    out = tmp_path / "out"
    a = faults.start(faults.batch_argv([media["imgs"], media["video"]], out, "--force"),
                     sleep_s=faults.SLOW_S)
    assert faults.wait_rows(out, 2, a)
    rc, err = faults.finish(faults.start(["report", str(out)]))
    assert faults.finish(a)[0] == 0
    lines = err.decode().strip().splitlines()
    assert rc == 1 and len(lines) == 1 and f"pid {a.pid}" in lines[0], lines


def test_a_closed_pipe_neither_stops_the_run_nor_makes_it_a_success(setup, tmp_path):
    """``batch ... -v 2>&1 | head -1``: the run does all its frames; its exit status is
    the work's (0 here, as every frame is ok; 1 with failed frames)."""
    import json
    import subprocess

    media, ref = setup
    out = tmp_path / "out"
    for fail, want in ((False, 0), (True, 1)):
        argv = faults.batch_argv([media["imgs"], media["video"]], out, "--force")
        argv = [a for a in argv if a != "-q"] + ["-v"]
        if fail:             # a frame that cannot be read: a failed row, exit 1
            (media["imgs"] / "zz_broken.png").write_bytes(b"not a picture")
        try:
            p = faults.start(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             sleep_s=0.0)
            first = p.stdout.readline()
            p.stdout.close()                          # head -1 has what it wanted
            assert first
            assert p.wait(300) == want
        finally:
            (media["imgs"] / "zz_broken.png").unlink(missing_ok=True)
        assert json.loads((out / "run.json").read_text())["status"] == "done"
        if not fail:
            assert not faults.same_tables(out, ref)
        else:
            assert len(faults.rows(out / "frames.csv")) == 2 * faults.N_FRAMES + 1


#: (signal, seconds after the start, executor): early (while the fork server loads),
#: mid-run, and late; the full campaign draws 20 random moments of each
KILL_TRIES = [("SIGINT", 0.3, "processes"), ("SIGINT", 4.0, "processes"),
              ("SIGINT", 3.0, "serial"), ("SIGTERM", 1.5, "processes"),
              ("SIGTERM", 5.0, "processes"), ("SIGKILL", 4.5, "processes")]


@pytest.mark.parametrize("how,delay_s,executor", KILL_TRIES)
def test_stopped_at_any_moment_then_resumed_equals_one_run(setup, tmp_path, how, delay_s,
                                                           executor):
    media, ref = setup
    o = faults.try_kill_then_resume(media, tmp_path / "out", ref, how, delay_s, executor)
    assert o.ok, o.detail
