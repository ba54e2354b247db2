"""Throughput and memory of the batch layer on 1080p frames.

Measured in one run, on media generated here (``pilevision.synth.scenes`` scenes when available,
else plain arrays), all printed:

1. decode-only throughput (frames decoded to grey, nothing else) against the full
   per-frame function through ``run_batch`` on one core (serial executor), for a JPEG
   folder and an H.264 video, and their ratio;
2. ``--workers 2`` against ``--workers 1`` (process executor) and their ratio (each run
   includes starting its worker processes, ~40 ms with the fork server running), next to
   the host's own ceiling for that ratio, measured just after: the same per-frame work
   (decode + per-frame function, one OpenCV thread, no batch layer) in two independent
   processes at once against one alone. On a shared host the two vCPUs slow each other
   down by 0-18 % (a pure-Python loop too), so the ceiling moves between about 1.6x and
   2.0x from one minute to the next; ``speedup / ceiling`` is the executor's own share.
   ``--rounds`` rounds (3), each printed, then their medians;
3. peak memory (RSS) of a serial run over a long video, sampled every 100 frames, to show
   it does not grow with the frame count;

and (1b) the whole ``pilevision batch`` command on the JPEG folder in a fresh process
(start-up, calibration, worker pool, tables and report included) against decode-only,
with the per-frame ratio of 1. beside it (targets: >= 0.4 and >= 0.65 on 240 frames:
``--frames 240``).

The per-frame function is ``pilevision.pipeline.analyze_frame_row`` when that module
imports (``--frame-fn auto``, the default), else a dummy doing comparable pixel work
(blur, vertical gradient, per-column edge). Note that on a 2-core machine shared with
other jobs the ``--workers 2`` figure is only as good as the cores that were free: hence
the ceiling printed beside it.

The process executor decodes videos in the workers, in keyframe segments (the test video
has a keyframe a second, 25 frames), and reads image files in the workers.

Run: ``python benchmarks/bench_batch.py`` (``--frames 100 --long-frames 1000``);
``--quick`` for a smoke run (8 frames, 200-frame long video, one round); ``--whole-only``
for 1b alone (``--frames 240 --whole-only``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

W, H = 1920, 1080


def dummy_frame_fn(image, calibration, **options):
    """Stand-in per-frame work: smooth, vertical gradient, strongest edge per column."""
    import cv2

    g = cv2.GaussianBlur(image, (0, 0), 1.5)
    dy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    edge = np.argmax(np.abs(dy), axis=0).astype(float)
    return {"row": {"h_m_cm": float(edge.min()), "x_peak_cm": float(np.argmin(edge)),
                    "n_points": int(edge.size)},
            "profile": np.column_stack([np.arange(edge.size, dtype=float), edge, edge])}


def noop_frame_fn(image, calibration, **options):
    return {}


def make_media(work: Path, n_frames: int, n_distinct: int, long_frames: int):
    """JPEG folder and H.264 videos of 1080p frames (``n_distinct`` scenes cycled)."""
    import av
    import cv2

    try:
        from pilevision.synth.scenes import Camera, Scene, render
        cam = Camera(width=W, height=H)
        renders = [render(Scene(material="sand", angle_deg=39.0, gamma_per_s=20.0,
                                h_m_cm=6.0 + 9.0 * i / max(1, n_distinct - 1)), cam, seed=i)
                   for i in range(n_distinct)]
        jpegs = [r.encoded for r in renders]
        rgbs = [r.image if r.image.ndim == 3 else np.repeat(r.image[..., None], 3, 2)
                for r in renders]
        kind = "pilevision.synth.scenes sand piles"
    except ImportError:
        yy, xx = np.mgrid[0:H, 0:W]
        rgbs = []
        for i in range(n_distinct):
            g = np.where(yy > 700 - 300 * np.exp(-((xx - 600 - 20 * i) / 300.0) ** 2), 40, 220)
            g = np.clip(g + np.random.default_rng(i).normal(0, 3, g.shape), 0, 255)
            rgbs.append(np.repeat(g.astype(np.uint8)[..., None], 3, 2))
        jpegs = [cv2.imencode(".jpg", im[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
                 for im in rgbs]
        kind = "plain arrays"
    folder = work / "jpeg"
    folder.mkdir()
    for i in range(n_frames):
        (folder / f"frame_{i:05d}.jpg").write_bytes(jpegs[i % n_distinct])

    def video(path, n, preset):
        with av.open(str(path), "w") as c:
            s = c.add_stream("libx264", rate=25)
            s.width, s.height, s.pix_fmt = W, H, "yuv420p"
            # a keyframe a second, as cameras write (x264's default is one per 250 frames)
            s.options = {"crf": "18", "preset": preset, "g": "25"}
            for i in range(n):
                for p in s.encode(av.VideoFrame.from_ndarray(rgbs[i % n_distinct],
                                                             format="rgb24")):
                    c.mux(p)
            for p in s.encode():
                c.mux(p)
        return path

    mp4 = video(work / "video.mp4", n_frames, "medium")
    long_mp4 = video(work / "long.mp4", long_frames, "veryfast") if long_frames else None
    return folder, mp4, long_mp4, kind


def decode_only(inp) -> tuple[float, int]:
    from pilevision.io.video import iter_frames

    t0 = time.perf_counter()
    n = 0
    for item in iter_frames(inp):
        assert item.ok, item.error
        n += 1
    return n / (time.perf_counter() - t0), n


def batch_rate(inp, out, frame_fn, calibration, **kw) -> tuple[float, object]:
    from pilevision.batch.run import run_batch

    s = run_batch(inp, out, frame_fn=frame_fn, calibration=calibration,
                  calibrate_fn=False if calibration is None else None, recheck_every=0,
                  progress=False, report=False, force=True, **kw)
    assert s.n_processed > 0
    return s.frames_per_s, s


def whole_command(folder, out) -> tuple[float, float, int]:
    """``pilevision batch FOLDER`` as a user runs it (default workers, the report built),
    in a new process: (frames/s, wall s, frames)."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        p for p in (str(root), os.environ.get("PYTHONPATH")) if p))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pilevision", "batch", str(folder), "--out",
                    str(out), "--material", "sand", "--response", "srgb",
                    "--funnel-outlet-cm", "22", "--force", "-q"], env=env, check=True)
    wall = time.perf_counter() - t0
    n = len(list(Path(folder).iterdir()))
    return n / wall, wall, n


LONG_SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {bench_dir!r})
    import bench_batch
    from pilevision.batch.run import run_batch
    samples = []
    def rss_mb(key="VmRSS:"):
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) / 1024
    fn = bench_batch.{fn_name}
    count = [0]
    def sampled(image, calibration, **kw):
        count[0] += 1
        if count[0] % 100 == 0:
            samples.append((count[0], rss_mb()))
        return fn(image, calibration, **kw)
    cal = {cal_expr}
    s = run_batch({video!r}, {out!r}, executor="serial", frame_fn=sampled,
                  calibration=cal, calibrate_fn=False if cal is None else None,
                  recheck_every=0, progress=False, report=False, force=True,
                  options={options!r})
    peak = rss_mb("VmHWM:")     # this process's peak (ru_maxrss would carry the parent's)
    print(json.dumps({{"samples": samples, "peak_mb": peak, "n": s.n_processed,
                      "fps": s.frames_per_s, "failed": s.n_failed}}))
""")


CEILING_SCRIPT = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, {bench_dir!r})
    import bench_batch
    from pilevision.batch.tasks import _keep_freed_memory, _single_thread_opencv
    _single_thread_opencv()          # as a worker process is set up
    _keep_freed_memory()
    fn, opts, cal = bench_batch.{fn_name}, {options!r}, {cal_expr}
    frames = bench_batch.endless_frames({kind!r}, {path!r})
    fn(next(frames), cal, **opts)    # loads the compiled kernels
    print("ready", flush=True)
    sys.stdin.readline()             # go: every process of the measurement is ready
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < {seconds}:
        fn(next(frames), cal, **opts)
        n += 1
    print(json.dumps({{"fps": n / (time.perf_counter() - t0)}}), flush=True)
""")


def endless_frames(kind: str, path: str):
    """Grey frames of a JPEG folder (read one by one) or a video (decoded on this thread,
    as a worker decodes its segments), over and over."""
    from pilevision.io.video import iter_chunk, read_grey, split_video

    if kind == "jpeg":
        files = sorted(str(p) for p in Path(path).iterdir())
        while True:
            for f in files:
                yield read_grey(f)
    seg = split_video(path, n_parts=1)[0]
    while True:
        for item in iter_chunk(seg, threads=False):
            yield item.image


def ceiling(kind: str, path: str, fn_name: str, options: dict, cal_expr: str,
            seconds: float = 2.0) -> tuple[float, float, float]:
    """The per-frame work (decode + frame_fn) in one process alone, then in two independent
    processes at once: (one alone fr/s, each of the two fr/s summed, their ratio)."""
    script = CEILING_SCRIPT.format(bench_dir=str(Path(__file__).parent), fn_name=fn_name,
                                   options=options, cal_expr=cal_expr, kind=kind,
                                   path=str(path), seconds=seconds)

    def together(n: int) -> float:
        procs = [subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True) for _ in range(n)]
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a ceiling process did not start")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        rates = []
        for p in procs:
            out, _ = p.communicate()
            if p.returncode:
                raise RuntimeError(f"a ceiling process failed ({p.returncode})")
            rates.append(json.loads(out.strip().splitlines()[-1])["fps"])
        return sum(rates)

    one = together(1)
    two = together(2)
    return one, two, two / one


def calibration_expr(calibration) -> str:
    """Python source that rebuilds ``calibration`` in another process."""
    if calibration is None:
        return "None"
    return (f"__import__('pilevision.calibrate.calibration', fromlist=['x']).Calibration"
            f".from_json({calibration.to_json()!r})")


def pipeline_fn(image, calibration, **options):
    from pilevision.pipeline import analyze_frame_row
    return analyze_frame_row(image, calibration, **options)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100, help="frames per throughput test")
    ap.add_argument("--long-frames", type=int, default=1000, help="frames of the long video")
    ap.add_argument("--distinct", type=int, default=8, help="distinct scenes rendered")
    ap.add_argument("--frame-fn", choices=("auto", "dummy", "pipeline"), default="auto")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds of the workers comparison (the host's speed drifts)")
    ap.add_argument("--quick", action="store_true", help="8 frames, 200-frame long video")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR and keep the media")
    ap.add_argument("--whole-only", action="store_true",
                    help="only 1b, the whole command against decode-only (no long video)")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.long_frames, args.distinct, args.rounds = 8, 200, 4, 1
    if args.whole_only:
        args.long_frames = 0
    name = args.frame_fn
    if name == "auto":
        try:
            import pilevision.pipeline  # noqa: F401
            name = "pipeline"
        except ImportError:
            name = "dummy"
    fn = pipeline_fn if name == "pipeline" else dummy_frame_fn
    options = ({"material": "sand", "response": "srgb", "funnel_outlet_cm": 22.0}
               if name == "pipeline" else {})
    work = Path(args.keep or tempfile.mkdtemp(prefix="bench_batch_"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    folder, mp4, long_mp4, kind = make_media(work, args.frames, args.distinct,
                                             args.long_frames)
    print(f"media: {args.frames} frames {W}x{H} ({kind}), long video {args.long_frames} "
          f"frames; made in {time.perf_counter() - t0:.0f} s in {work}")
    calibration = None
    if name == "pipeline":
        from pilevision.calibrate.calibration import find_cell
        from pilevision.io.video import iter_frames
        first = next(iter_frames(folder)).image
        calibration = find_cell(first, response="srgb")
        # a process's first frame loads the compiled kernels (once; a worker forked from
        # the process executor's fork server has them already): not a per-frame cost
        t1 = time.perf_counter()
        fn(first, calibration, **options)
        from pilevision._numba import warm
        warm()      # and the batch layer's (profiles.csv text)
        print(f"first frame of this process (loads the compiled kernels): "
              f"{time.perf_counter() - t1:.2f} s, once")
    print(f"per-frame function: {fn.__name__} ({name}); calibration found once per input\n")
    if not args.whole_only:
        print("1. decode-only vs full per-frame function, serial executor (one process; "
              "OpenCV and FFmpeg may use their own threads)")
    for label, inp in () if args.whole_only else (("JPEG folder", folder),
                                                   ("H.264 video", mp4)):
        dec, n = decode_only(inp)
        noop, _ = batch_rate(inp, work / "o_noop", noop_frame_fn, None, executor="serial",
                             options={})
        full, s = batch_rate(inp, work / "o_full", fn, calibration, executor="serial",
                             options=options)
        fn_ms = 1e3 * json.loads((work / "o_full" / "run.json").read_text())[
            "timings"]["frame_s_mean"]
        print(f"   {label:12s} decode {dec:6.1f} fr/s ({1e3 / dec:5.1f} ms) | batch, no-op fn "
              f"{noop:6.1f} fr/s | full {full:6.1f} fr/s ({1e3 / full:5.1f} ms, of which "
              f"{'read + ' if label.startswith('JPEG') else ''}frame_fn {fn_ms:5.1f} ms; "
              f"{s.n_failed} failed) | full/decode = {full / dec:.2f}")

    if name == "pipeline":
        print("\n1b. the whole command in a fresh process (start-up, calibration, the worker "
              "pool, frames.csv, the report) on the JPEG folder, against decode-only, "
              "measured together")
        # back to back, decode-only before and after (the host's speed drifts)
        dec1, _ = decode_only(folder)
        full, _ = batch_rate(folder, work / "o_full", fn, calibration, executor="serial",
                             options=options)
        whole, wall, n = whole_command(folder, work / "o_cmd")
        dec2, _ = decode_only(folder)
        dec = 0.5 * (dec1 + dec2)
        print(f"   pilevision batch {n} JPEGs: {wall:.1f} s = {whole:6.1f} fr/s | decode "
              f"{dec:6.1f} fr/s | whole/decode = {whole / dec:.2f} (target >= 0.4) | "
              f"per-frame part (serial) full/decode = {full / dec:.2f} (target >= 0.65) | "
              f"decode before/after {dec1:.1f}/{dec2:.1f} fr/s   "
              f"(load {os.getloadavg()[0]:.1f})")

    if args.whole_only:
        if not args.keep:
            import shutil
            shutil.rmtree(work, ignore_errors=True)
        return 0
    print("\n2. process executor: --workers 2 vs --workers 1 (full per-frame function)")
    # start the forkserver once, so that its one-off start-up is not charged to a run, and
    # run the per-frame function in its workers once (the first such run after the kernels
    # were compiled was once 0.5 s slower, with nothing to show why)
    batch_rate(folder, work / "o_warm", fn, calibration, executor="processes", workers=2,
               stop=8, options=options)
    print("   (ceiling: the same decode + per-frame function in two independent processes"
          " at once against one alone, measured just after: what these two cores give now;"
          f" {args.rounds} rounds, then the medians)")
    for label, inp, kind in (("JPEG folder", folder, "jpeg"), ("H.264 video", mp4, "video")):
        speedups, ceilings = [], []
        for _round in range(args.rounds):
            r1, _ = batch_rate(inp, work / "o_w1", fn, calibration, executor="processes",
                               workers=1, options=options)
            r2, _ = batch_rate(inp, work / "o_w2", fn, calibration, executor="processes",
                               workers=2, options=options)
            c1, c2, cr = ceiling(kind, inp, fn.__name__, options,
                                 calibration_expr(calibration))
            speedups.append(r2 / r1)
            ceilings.append(cr)
            print(f"   {label:12s} workers=1 {r1:6.1f} fr/s | workers=2 {r2:6.1f} fr/s | "
                  f"speedup = {r2 / r1:.2f}x | ceiling {c1:6.1f} -> {c2:6.1f} fr/s = "
                  f"{cr:.2f}x | speedup/ceiling = {r2 / r1 / cr:.0%}   (load "
                  f"{os.getloadavg()[0]:.1f})")
        sp, ce = float(np.median(speedups)), float(np.median(ceilings))
        print(f"   {label:12s} median of {args.rounds}: speedup = {sp:.2f}x, ceiling = "
              f"{ce:.2f}x, speedup/ceiling = "
              f"{float(np.median(np.divide(speedups, ceilings))):.0%}  "
              f"(os.cpu_count={os.cpu_count()})")

    if long_mp4 is not None:
        print(f"\n3. memory: serial run over the {args.long_frames}-frame 1080p H.264 video")
        script = LONG_SCRIPT.format(bench_dir=str(Path(__file__).parent),
                                    fn_name=fn.__name__,
                                    cal_expr=calibration_expr(calibration),
                                    video=str(long_mp4), out=str(work / "o_long"),
                                    options=options)
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
        if r.returncode:
            print(r.stderr[-2000:])
            return 1
        res = json.loads(r.stdout.strip().splitlines()[-1])
        samp = res["samples"]
        print("   RSS (MB) at frame: " + ", ".join(f"{n}: {m:.0f}" for n, m in samp))
        if len(samp) >= 2:
            print(f"   growth from frame {samp[0][0]} to {samp[-1][0]}: "
                  f"{samp[-1][1] - samp[0][1]:+.1f} MB; peak RSS {res['peak_mb']:.0f} MB; "
                  f"{res['fps']:.1f} fr/s, {res['failed']} failed")
    if not args.keep:
        import shutil
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
