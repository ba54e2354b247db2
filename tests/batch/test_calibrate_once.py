"""A batch finds a source's calibration once: the transparent box's lines
(:func:`pilevision.calibrate.thin.find_box`) and the funnel's outlet
(:func:`pilevision.calibrate.funnel.find_outlet`) on its first frame, reused by the rest."""

import cv2
import numpy as np
import pytest

from pilevision.batch.run import read_frames_table, run_batch
from pilevision.calibrate import funnel, thin
from pilevision.synth import Camera, Scene
from pilevision.synth.box import render_box


@pytest.mark.slow
def test_a_box_and_its_funnel_are_found_once_per_source(tmp_path, monkeypatch):
    calls = {"find_box": 0, "find_outlet": 0}

    def counted(mod, name):
        fn = getattr(mod, name)

        def wrapper(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        monkeypatch.setattr(mod, name, wrapper)

    counted(thin, "find_box")
    counted(funnel, "find_outlet")
    r = render_box(Scene(h_m_cm=12.0, funnel_outlet_h_cm=23.0, funnel_shape="tube"),
                   Camera(width=1280, height=720, fill=0.8), seed=1)
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(4):
        cv2.imwrite(str(d / f"f{i}.png"), cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR))
    s = run_batch(d, tmp_path / "out", executor="serial", progress=False, report=False,
                  options={"response": "srgb", "gamma_per_s": 20.0})
    assert s.n_ok == 4, s.counts
    assert calls == {"find_box": 1, "find_outlet": 1}
    df = read_frames_table(tmp_path / "out" / "frames.csv")
    assert df["flag_codes"].str.contains("outlet_measured").all()
    assert np.allclose(df["H_cm"] + df["h_m_cm"], 23.0, atol=0.2)


def test_a_given_calibration_gets_its_outlet_once_per_source(tmp_path, monkeypatch):
    """Corners given (no outlet in them): the outlet is looked for on each source's first
    frame only, and every frame's H uses it."""
    from pilevision.calibrate.calibration import from_corners
    from pilevision.synth import render

    calls = []
    fn = funnel.find_outlet

    def wrapper(*a, **k):
        calls.append(1)
        return fn(*a, **k)
    monkeypatch.setattr(funnel, "find_outlet", wrapper)
    r = render(Scene(h_m_cm=12.0, funnel_outlet_h_cm=20.5, funnel_shape="cone"),
               Camera(width=640, height=360), seed=2)
    cal = from_corners(r.truth.corners_px, image_size=r.truth.image_size)
    for name in ("a", "b"):
        d = tmp_path / name
        d.mkdir()
        for i in range(3):
            cv2.imwrite(str(d / f"f{i}.png"), cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR))
    s = run_batch([tmp_path / "a", tmp_path / "b"], tmp_path / "out", executor="serial",
                  progress=False, report=False, calibration=cal,
                  options={"response": "srgb", "gamma_per_s": 20.0})
    assert s.n_ok == 6, s.counts
    assert len(calls) == 2                   # once for each source
    df = read_frames_table(tmp_path / "out" / "frames.csv")
    assert df["flag_codes"].str.contains("outlet_measured").all()
    assert np.allclose(df["H_cm"] + df["h_m_cm"], 20.5, atol=0.3)
