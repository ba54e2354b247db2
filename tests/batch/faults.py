"""Fault campaigns against ``pilevision batch`` as a user runs it (shared by
``tests/batch/test_faults.py``, a few tries, and ``benchmarks/bench_faults.py``, the full
campaign).

Each run is a real process: ``python -m pilevision`` with a per-frame function whose
answer follows exactly from the frame (its index is written in its first two pixels, so a
row that ends up with another frame's values is caught) and that takes a while
(``PV_FAULT_SLEEP`` seconds a frame), and a stand-in cell finder. A process is started in
its own process group, as a terminal starts a command; Ctrl-C is SIGINT to that group.
"""

from __future__ import annotations

import csv
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
N_FRAMES = 48
#: seconds a frame for the runs that must still be running when another starts
SLOW_S = 0.3
SIZE = (64, 96)          # rows, columns

#: what a traceback starts with (none may reach the terminal)
TRACEBACK = b"Traceback (most recent call last)"


# --------------------------------------------------------------------------- the run
def make_frame(i: int) -> np.ndarray:
    yy, xx = np.mgrid[0:SIZE[0], 0:SIZE[1]]
    f = 128 + 60 * np.sin(xx / 9 + i / 3) * np.cos(yy / 7)
    f = np.clip(f, 0, 255).astype(np.uint8)
    f[0, 0], f[0, 1] = i // 256, i % 256
    return f


def frame_index(image) -> int:
    return int(image[0, 0]) * 256 + int(image[0, 1])


def make_media(folder: Path, n: int = N_FRAMES) -> dict:
    """An image folder (PNG) and a lossless video (FFV1) of the same ``n`` frames."""
    import av
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    imgs = folder / "imgs"
    imgs.mkdir(exist_ok=True)
    frames = [make_frame(i) for i in range(n)]
    for i, f in enumerate(frames):
        assert cv2.imwrite(str(imgs / f"f{i:04d}.png"), f)
    video = folder / "v.mkv"
    with av.open(str(video), "w") as c:
        s = c.add_stream("ffv1", rate=10, options={"g": "8"})
        s.height, s.width = SIZE
        s.pix_fmt = "gray"
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="gray")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return {"imgs": imgs, "video": video}


@dataclass(frozen=True)
class Cal:
    """Stand-in calibration (the corners of the whole frame)."""

    corners_px: tuple = ((0.0, 0.0), (95.0, 0.0), (95.0, 63.0), (0.0, 63.0))
    px_per_cm: float = 2.0


def find_cal(image) -> Cal:
    return Cal()


def _find_cal_factory(options):
    return find_cal


def slow_fn(image, calibration, **options):
    """A row and a profile that follow from the frame exactly, after a pause."""
    time.sleep(float(os.environ.get("PV_FAULT_SLEEP", "0.05")))
    n = frame_index(image)
    cols = image[2:].astype(float).mean(axis=0)
    x = np.arange(image.shape[1], dtype=float)
    return {"row": {"n_points": n, "h_m_cm": float(image[2:].mean()),
                    "px_per_cm": calibration.px_per_cm},
            "profile": np.column_stack([x, cols, cols / 2])}


if os.environ.get("PV_FAULT_CAL"):
    # a run started by start(): ``--frame-fn faults:slow_fn`` imports this module, and the
    # run then finds the stand-in cell (nothing changes in a process that did not ask)
    import pilevision.batch.run as _run

    _run._default_calibrate_fn = _find_cal_factory


def batch_argv(inputs, out, *extra) -> list[str]:
    return ["batch", *map(str, inputs), "--out", str(out), "--frame-fn", "faults:slow_fn",
            "--no-report", "-q", "--workers", "2", *extra]


def start(argv, *, sleep_s: float = 0.05, stdout=subprocess.PIPE,
          stderr=subprocess.PIPE) -> subprocess.Popen:
    """``pilevision ARGV`` (with :func:`find_cal` as the cell finder) in a process of its
    own process group."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE)]),
               PV_FAULT_SLEEP=str(sleep_s), PV_FAULT_CAL="1")
    return subprocess.Popen([sys.executable, "-m", "pilevision", *argv], env=env,
                            stdout=stdout, stderr=stderr, start_new_session=True)


def finish(p: subprocess.Popen, timeout: float = 300) -> tuple[int, bytes]:
    _, err = p.communicate(timeout=timeout)
    return p.returncode, err


def group_alive(pgid: int) -> list[int]:
    """Processes of the process group ``pgid`` still alive (zombies not counted)."""
    alive = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_bytes()
        except OSError:
            continue
        fields = stat.rsplit(b")", 1)[-1].split()
        if fields[0] not in (b"Z", b"X") and int(fields[2]) == pgid:
            alive.append(int(d.name))
    return alive


def wait_group_gone(pgid: int, within_s: float = 5.0) -> list[int]:
    deadline = time.monotonic() + within_s
    while True:
        alive = group_alive(pgid)
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


def rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))[1:]


def frames_written(out: Path) -> int:
    try:
        return max(0, (out / "frames.csv").read_bytes().count(b"\n") - 1)
    except OSError:
        return 0


def wait_rows(out: Path, n: int, p: subprocess.Popen, timeout: float = 120) -> bool:
    """Wait until ``out/frames.csv`` has ``n`` rows (False if ``p`` ended first)."""
    deadline = time.monotonic() + timeout
    while frames_written(out) < n:
        if p.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def same_tables(out: Path, ref: Path) -> list[str]:
    """What differs between the tables of ``out`` and those of ``ref`` (empty: none)."""
    diffs = []
    if (ref / "profiles.parquet").is_dir():          # the store (the default format)
        from pilevision.batch.profile_store import read_profiles
        pa, pb = read_profiles(out), read_profiles(ref)
        if pa is None or not pa.equals(pb):
            diffs.append("profiles differ" if pa is not None else "profiles missing")
    for name in ("frames.csv", "profiles.csv"):
        a, b = out / name, ref / name
        if name == "profiles.csv" and not b.exists() and not a.exists():
            continue
        if not a.exists():
            diffs.append(f"{name} missing")
        elif a.read_bytes() != b.read_bytes():
            ra, rb = rows(a), rows(b)
            keys = [tuple(r[:2]) for r in ra] if name == "frames.csv" else []
            dup = len(keys) - len(set(keys))
            diffs.append(f"{name} differs ({len(ra)} rows, {len(rb)} expected"
                         + (f", {dup} duplicated" if dup else "") + ")")
    return diffs


# --------------------------------------------------------------------------- campaigns
@dataclass
class Outcome:
    kind: str
    ok: bool
    detail: str = ""


def reference(media: dict, ref: Path) -> None:
    """The uninterrupted run the others must equal."""
    rc, err = finish(start(batch_argv([media["imgs"], media["video"]], ref, "--force"),
                           sleep_s=0.0))
    assert rc == 0, err.decode()[-2000:]


def try_concurrent_force(media: dict, out: Path, ref: Path) -> Outcome:
    """A run writes ``out``; a second one with ``--force`` on it is refused, naming the
    first; the first run's tables are whole."""
    inputs = [media["imgs"], media["video"]]
    a = start(batch_argv(inputs, out, "--force"), sleep_s=SLOW_S)
    if not wait_rows(out, 2, a):
        return Outcome("force", False, f"first run ended early: {finish(a)[1][-500:]!r}")
    rc_b, err_b = finish(start(batch_argv(inputs, out, "--force")))
    rc_a, err_a = finish(a)
    return _judge("force", out, ref, [(rc_a, err_a)], [(rc_b, err_b, a.pid)])


def try_concurrent_resume(media: dict, out: Path, ref: Path, rng: random.Random) -> Outcome:
    """A run killed (-9) part-way, then two ``--resume`` runs started together: one is
    refused naming the other, which completes the tables."""
    inputs = [media["imgs"], media["video"]]
    a = start(batch_argv(inputs, out, "--force"))
    wait_rows(out, rng.randrange(1, N_FRAMES), a)
    os.kill(a.pid, signal.SIGKILL)
    finish(a)
    wait_group_gone(a.pid)
    b, c = (start(batch_argv(inputs, out, "--resume"), sleep_s=SLOW_S) for _ in range(2))
    (rc_b, err_b), (rc_c, err_c) = finish(b), finish(c)
    if rc_b == 0 and rc_c != 0:
        return _judge("resume", out, ref, [(rc_b, err_b)], [(rc_c, err_c, b.pid)])
    if rc_c == 0 and rc_b != 0:
        return _judge("resume", out, ref, [(rc_c, err_c)], [(rc_b, err_b, c.pid)])
    return Outcome("resume", False, f"exit codes {rc_b} and {rc_c}: "
                   f"{err_b[-300:]!r} {err_c[-300:]!r}")


def _judge(kind, out, ref, winners, losers) -> Outcome:
    for rc, err in winners:
        if rc != 0 or TRACEBACK in err:
            return Outcome(kind, False, f"the run holding the folder: exit {rc}, "
                                        f"{err[-500:]!r}")
    for rc, err, pid in losers:
        lines = err.decode(errors="replace").strip().splitlines()
        if rc == 0 or len(lines) != 1 or f"pid {pid}" not in lines[0] or \
                "started" not in lines[0]:
            return Outcome(kind, False, f"second run not refused as it should: exit {rc}, "
                                        f"{lines[-3:]}")
    diffs = same_tables(out, ref)
    return Outcome(kind, not diffs, "; ".join(diffs))


#: how each signal is sent and the exit status it must give
KILLS = {"SIGKILL": (signal.SIGKILL, False, -9), "SIGTERM": (signal.SIGTERM, True, 143),
         "SIGINT": (signal.SIGINT, True, 130)}


def try_kill_then_resume(media: dict, out: Path, ref: Path, how: str, delay_s: float,
                         executor: str = "processes") -> Outcome:
    """A run stopped by ``how`` after ``delay_s`` seconds (SIGINT and SIGTERM to its
    process group, as Ctrl-C and a service manager send them; SIGKILL to its main
    process), then ``--resume``: the tables equal the uninterrupted run's, the stopped
    run said one line (none for SIGKILL), exited as documented and left no process."""
    sig, to_group, want_rc = KILLS[how]
    inputs = [media["imgs"], media["video"]]
    a = start(batch_argv(inputs, out, "--force", "--executor", executor))
    time.sleep(delay_s)
    if a.poll() is None:
        (os.killpg if to_group else os.kill)(a.pid, sig)
    rc, err = finish(a)
    left = wait_group_gone(a.pid)
    problems = []
    early = to_group and rc == -sig and not err
    if early:
        # the signal came before pilevision started (the interpreter's first 0.05 s):
        # the process ended as the signal ends it, which a shell reports as 128 + signal
        rc = 128 + sig
    if rc == 0:
        pass                                     # it finished before the signal
    elif rc != want_rc:
        problems.append(f"exit {rc}, not {want_rc}")
    if TRACEBACK in err or b"leaked" in err:
        problems.append(f"stopped run printed: {err[-600:]!r}")
    if to_group and rc == want_rc and not early:
        lines = err.decode(errors="replace").strip().splitlines()
        if lines != ["pilevision: interrupted: resume with --resume"]:
            problems.append(f"said {lines[-4:]}")
    if left:
        problems.append(f"{len(left)} processes left after 5 s")
    if rc == want_rc and how != "SIGKILL" and (out / "run.json").exists():
        import json  # (none if stopped before the run began)
        state = json.loads((out / "run.json").read_text()).get("status")
        # ("done": the signal came after the run's last write; the resume then has nothing
        # to do, and its tables are compared below like every other)
        if state not in ("interrupted", "done"):
            problems.append(f"run.json status {state!r}")
    rc2, err2 = finish(start(batch_argv(inputs, out, "--resume", "--executor", executor),
                             sleep_s=0.0))
    if rc2 != 0:
        problems.append(f"resume: exit {rc2}, {err2[-400:]!r}")
    problems += same_tables(out, ref)
    return Outcome(how, not problems, f"after {delay_s:.2f} s (exit {rc}): "
                                      + "; ".join(problems))
