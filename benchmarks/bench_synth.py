"""Time the renderer: one still per resolution, single core.

    python benchmarks/bench_synth.py
"""

import time

import cv2

from pilevision.synth.scenes import Camera, Scene, render


def main():
    cv2.setNumThreads(1)
    render(Scene(), Camera(width=640, height=360))  # warm up imports and caches
    for w, h in ((640, 360), (1280, 720), (1920, 1080), (3840, 2160)):
        ts = []
        for seed in range(3):
            t = time.perf_counter()
            render(Scene(), Camera(width=w, height=h), seed=seed)
            ts.append(time.perf_counter() - t)
        print(f"{w}x{h}: best {min(ts):.3f} s, median {sorted(ts)[1]:.3f} s per still")


if __name__ == "__main__":
    main()
