"""run.json is strict JSON: a strict parser reads it whatever the run measured."""

from __future__ import annotations

import json

from support import make_frames, write_folder

from pilevision.batch.run import run_batch


def corner_cal(image):
    return {"corners_px": [[0, 0], [1, 0], [1, 1], [0, 1]], "px_per_cm": float("nan")}


def nan_fn(image, calibration, scale=1.0):
    return {"n_points": 1, "h_m_cm": float("nan"), "status": "ok"}


def strict(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_run_json_has_no_nan_even_when_nothing_was_done(tmp_path):
    folder = tmp_path / "imgs"
    write_folder(folder, make_frames(3))
    kw = dict(executor="serial", progress=False, report=False, frame_fn=nan_fn,
              calibrate_fn=corner_cal, options={"scale": float("inf")})
    run_batch(folder, tmp_path / "o", **kw)
    again = run_batch(folder, tmp_path / "o", resume=True, **kw)   # nothing to do
    assert again.n_processed == 0
    info = strict((tmp_path / "o" / "run.json").read_text())
    assert info["timings"]["frame_s_mean"] is None                 # NaN: null
    assert info["options"] == {"scale": None}                      # inf: null
    (cal,) = info["calibration"].values()
    assert cal["px_per_cm"] is None
