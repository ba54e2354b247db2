"""What several test modules share: tiny videos and image folders written with known
frames, and renders seen through what the renderer does not model."""

from __future__ import annotations

import av
import cv2
import numpy as np

from pilevision.synth import render

H, W, N, RATE = 48, 64, 12, 10


def make_frames(n: int = N) -> list[np.ndarray]:
    """Smooth moving pattern (lossy codecs keep it well) with a frame-number bar."""
    yy, xx = np.mgrid[0:H, 0:W]
    frames = []
    for i in range(n):
        f = 128 + 60 * np.sin(xx / 9 + i / 3) * np.cos(yy / 7)
        f[:4, : 4 * (i + 1)] = 250           # makes every frame distinct at the top
        frames.append(np.clip(f, 0, 255).astype(np.uint8))
    return frames


def write_video(path, frames, codec="ffv1", pix_fmt="gray", rate=RATE, corrupt=(),
                options=None, fmt=None, container_options=None) -> None:
    """Encode grey arrays with PyAV (``fmt``: the container, default from the name);
    packets of the frames in ``corrupt`` are zeroed."""
    with av.open(str(path), "w", format=fmt, options=container_options or {}) as c:
        s = c.add_stream(codec, rate=rate, options=options or {})
        s.height, s.width = frames[0].shape
        s.pix_fmt = pix_fmt
        for i, f in enumerate(frames):
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="gray")):
                if i in corrupt:
                    q = av.Packet(bytes(p.size))
                    q.pts, q.dts, q.time_base, q.stream = p.pts, p.dts, p.time_base, s
                    p = q
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def write_folder(folder, frames, pattern="frame{}.png") -> list[str]:
    folder.mkdir(exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        p = folder / pattern.format(i)
        assert cv2.imwrite(str(p), f)
        paths.append(str(p))
    return paths


def render_through(lin_fn, scene, camera, seed):
    """``render`` with ``lin_fn`` applied to the linear-light scene before the optics' blur
    and the noise (what a lens or the light does that the renderer does not model)."""
    from pilevision.synth import scenes as synth

    orig = synth._linear_scene
    synth._linear_scene = lambda s, c, rng: lin_fn(orig(s, c, rng)).astype(np.float32)
    try:
        return render(scene, camera, seed=seed)
    finally:
        synth._linear_scene = orig
