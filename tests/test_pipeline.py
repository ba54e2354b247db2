"""analyze_image: the pure per-frame function, on arrays, against synth truth."""

import math

import numpy as np
import pytest

from pilevision.pipeline import ROW_COLUMNS, analyze_frame_row, analyze_image
from pilevision.synth import Camera, Scene, render
from pilevision.tables import FRAME_COLUMNS


@pytest.fixture(scope="module")
def sand():
    return render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0, h_m_cm=12),
                  Camera(width=1280, height=720, rotation_deg=-2.0), seed=21)


def test_array_in_result_out(sand):
    t = sand.truth
    res = analyze_image(sand.image, material="sand", response="srgb",
                        funnel_outlet_cm=23.0)
    assert res.ok, res.message
    row = res.to_row()
    assert tuple(row) == ROW_COLUMNS
    assert set(ROW_COLUMNS) | {"source", "frame", "time_s", "u_cm_s", "u_over_v"} \
        == set(FRAME_COLUMNS)
    assert abs(row["v_cm_s"] - 9.0) < 0.03 * 9.0
    assert abs(row["angle_deg"] - 39.0) < 0.3
    assert abs(row["h_m_cm"] - 12.0) < 0.1
    assert row["H_cm"] == pytest.approx(23.0 - row["h_m_cm"])
    assert res.funnel_outlet_assumed is False
    assert abs(row["px_per_cm"] - t.px_per_cm) < 0.005 * t.px_per_cm
    assert set(res.timings_s) >= {"decode", "calibrate", "profile", "fit"}
    s = res.summary()
    assert s["gamma_per_s"] == 20.0 and s["fit"]["model"] == "bcre"


def test_calibration_reuse_gives_same_answer(sand):
    first = analyze_image(sand.image, material="sand", response="srgb")
    again = analyze_image(sand.image, material="sand", response="srgb",
                          calibration=first.calibration)
    assert again.to_row()["v_cm_s"] == pytest.approx(first.to_row()["v_cm_s"], rel=1e-9)


def test_frame_row_carries_decimated_profile(sand):
    out = analyze_frame_row(sand.image, None, material="sand", response="srgb")
    prof = out["profile"]
    assert prof.shape[1] == 3 and 100 <= len(prof) <= 400
    fitted = np.isfinite(prof[:, 2])
    assert not fitted[prof[:, 0] < sand.truth.x_p_cm - 0.1].any()  # only the fitted flank
    assert fitted.sum() > 0.5 * len(prof)
    err = prof[fitted, 2] - sand.truth.h_at(prof[fitted, 0])
    assert np.median(np.abs(err)) < 0.02  # the fitted curve lies on the true surface


@pytest.mark.parametrize("kw, match", [
    (dict(model="cone"), "model"), (dict(flank="up"), "flank"),
    (dict(gamma=-1.0), "gamma"), (dict(angle_deg=95.0), "angle_deg"),
])
def test_invalid_arguments_raise(sand, kw, match):
    with pytest.raises(ValueError, match=match):
        analyze_image(sand.image, **kw)


def test_degenerate_data_is_a_failed_result():
    res = analyze_image(np.full((360, 640), 255, np.uint8))
    assert res.status == "failed" and "<array>" in res.message
    row = res.to_row()
    assert math.isnan(row["v_cm_s"]) and row["error"]
    res = analyze_image(np.zeros((0, 0), np.uint8))
    assert res.status == "failed"


def test_reported_v_errors_are_honest_on_images():
    """z = (v - v_true) / v_err over independent renders: errors neither too small (the
    edge residuals are correlated along the contour) nor decoratively large."""
    z = []
    for seed in range(8):
        v_true = 7.0 + 0.5 * seed
        r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=v_true,
                         h_m_cm=10 + 0.4 * seed),
                   Camera(width=960, height=540, rotation_deg=seed - 3.5), seed=100 + seed)
        f = analyze_image(r.image, material="sand", response="srgb").fit
        assert f.success
        z.append((f.v_cm_s - v_true) / f.v_err_cm_s)
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.2 < rms < 2.0, z


def test_16_bit_colour_file_is_measured_at_16_bits(tmp_path):
    """A 16-bit linear colour PNG (scientific cameras): read with every bit, measured."""
    from pilevision.imageio import read_image

    r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=9.0, h_m_cm=12),
               Camera(width=1280, height=720, fmt="png", bit_depth=16, colour=True,
                      response="linear"), seed=5)
    p = tmp_path / "pile16.png"
    p.write_bytes(r.encoded)
    img = read_image(p)
    assert img.dtype == np.uint16 and img.ndim == 3
    np.testing.assert_array_equal(img, r.image)
    res = analyze_image(p, material="sand", response="linear")
    assert res.ok, res.message
    assert abs(res.fit.v_cm_s - 9.0) < max(4 * res.fit.v_err_cm_s, 0.01 * 9.0)
    assert abs(res.fit.angle_deg - 39.0) < 0.3
