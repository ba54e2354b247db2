"""frames.csv carries the 1-sigma of h_m and H (``h_m_err_cm``, ``H_err_cm``), the hidden
corners' doubt included, and they cover the renderer's truth."""

import cv2
import numpy as np
import pytest

from pilevision import tables
from pilevision.batch.run import read_frames_table, run_batch
from pilevision.synth import Camera, floor_covering_scene, render


@pytest.mark.slow
def test_frames_csv_gives_h_m_and_H_errors_that_cover_the_truth(tmp_path):
    files, truths = [], {}
    for fraction, seed in ((0.8, 2), (1.0, 3)):       # bottom corners hidden by the pile
        r = render(floor_covering_scene(fraction), Camera(width=1280, height=720),
                   seed=seed)
        folder = tmp_path / f"pile{seed}"             # a source each: its own calibration
        folder.mkdir()
        cv2.imwrite(str(folder / "f0.png"), cv2.cvtColor(r.image, cv2.COLOR_RGB2BGR))
        files.append(str(folder))
        truths[seed] = r.truth
    s = run_batch(files, tmp_path / "out", executor="serial", progress=False, report=False,
                  options={"response": "srgb", "gamma_per_s": 20.0})
    assert s.n_ok == 2
    df = read_frames_table(tmp_path / "out" / "frames.csv")
    assert {"h_m_err_cm", "H_err_cm"} <= set(df.columns)
    assert tuple(df.columns) == tables.FRAME_COLUMNS
    for _, row in df.iterrows():
        t = truths[int(str(row["source"]).rstrip("/")[-1])]
        assert "corner inferred: BR and BL" in row["flags"]
        # pixels of corner doubt: tenths of a millimetre at least
        assert row["h_m_err_cm"] > 0.01 and row["H_err_cm"] >= row["h_m_err_cm"] - 1e-12
        assert abs(row["h_m_cm"] - t.h_m_cm) < 2 * row["h_m_err_cm"], (row, t.h_m_cm)
        assert abs(row["H_cm"] - t.H_cm) < 2 * row["H_err_cm"], (row, t.H_cm)
        assert np.isfinite(row["H_err_cm"])
