"""The renderer is the oracle of every other test: check that its truth is self-consistent."""

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from pilevision.synth import (
    Camera,
    GrowthLaw,
    Scene,
    Truth,
    growth_states,
    render,
    render_growth,
)

# noise-free, linear, 16-bit: what the truth says must be measurable to < 0.1 px
CLEAN = dict(photons=0.0, noise=0.0, response="linear", fmt="png", bit_depth=16,
             colour=False, width=1280, height=720)


def _crossing(f, level):
    """Sub-pixel position of the first crossing of ``level`` in the 1-D array ``f``."""
    s = np.sign(f - level)
    i = np.flatnonzero(s[:-1] != s[1:])[0]
    return i + (level - f[i]) / (f[i + 1] - f[i])


def _true_v_on_column(truth, j):
    """Row (px) where the true surface crosses image column u = j."""
    def u_minus_j(x):
        u, _ = truth.cm_to_px(x, truth.h_at(x))
        return float(u) - j
    x = brentq(u_minus_j, truth.x_p_cm + 0.05, 44.9)
    return float(truth.cm_to_px(x, truth.h_at(x))[1]), x


@pytest.fixture(scope="module")
def clean():
    return render(Scene(stream=False, stray_grains=0), Camera(**CLEAN), seed=4)


def test_surface_is_the_50_percent_crossing(clean):
    img = clean.image.astype(float) / 65535
    t = clean.truth
    errs = []
    # the visible surface: from 1 cm right of the peak to where h falls to 0.6 cm (the
    # floor's own edge is 10 px below by then)
    xs = t.profile_x_cm[(t.profile_x_cm > t.x_p_cm + 1.0) & (t.profile_h_cm > 0.6)]
    for x in np.linspace(xs.min(), xs.max(), 40):
        u, _ = t.cm_to_px(x, t.h_at(x))
        j = int(round(float(u)))
        v_true, _ = _true_v_on_column(t, j)
        i0 = int(v_true)
        col = img[:, j]
        hi = col[i0 - 12:i0 - 6].mean()          # backlight just above the surface
        lo = col[i0 + 7:i0 + 13].mean()          # pile just below
        seg = col[i0 - 6:i0 + 7]
        v_meas = i0 - 6 + _crossing(seg, 0.5 * (hi + lo))
        errs.append(v_meas - v_true)
    errs = np.abs(errs)
    assert np.median(errs) < 0.05
    assert errs.max() < 0.1


def _edge_line(img, pts_fn, n=25):
    """Fit a line u = a v + b (or v = a u + b) to 50 % crossings along scan lines."""
    return [pts_fn(img, k) for k in range(n)]


def test_corners_are_the_frame_inner_corners(clean):
    img = clean.image.astype(float) / 65535
    t = clean.truth

    def cross_along(p0, p1, n=400):
        """50 % crossing between the ends of the segment p0 -> p1 (pixel coordinates)."""
        uu = np.linspace(p0[0], p1[0], n)
        vv = np.linspace(p0[1], p1[1], n)
        f = cv2.remap(img.astype(np.float32), uu[None].astype(np.float32),
                      vv[None].astype(np.float32), cv2.INTER_LINEAR)[0]
        lo, hi = f[:60].mean(), f[-60:].mean()
        k = _crossing(f, 0.5 * (lo + hi))
        return np.array([np.interp(k, np.arange(n), uu), np.interp(k, np.arange(n), vv)])

    def edge_points(side):
        pts = []
        for s in np.linspace(0.2, 0.8, 15):
            if side == "top":       # cross the top edge at x from 10 to 42 cm
                x = 10 + 32 * s
                a, b = t.cm_to_px(x, t.scene["cell_h_cm"] + 1.5), t.cm_to_px(x, 20.5)
            elif side == "right":
                h = 2 + 18 * s
                a, b = t.cm_to_px(46.5, h), t.cm_to_px(43.5, h)
            elif side == "left":
                h = 14 + 7 * s
                a, b = t.cm_to_px(-1.5, h), t.cm_to_px(1.5, h)
            else:                   # bottom, right of the pile's tail
                x = 36 + 8 * s
                a, b = t.cm_to_px(x, -1.5), t.cm_to_px(x, 1.5)
            pts.append(cross_along(np.ravel(a), np.ravel(b)))
        return np.array(pts)

    def line(pts):  # homogeneous line through points (total least squares)
        c = pts.mean(0)
        _, _, vt = np.linalg.svd(pts - c)
        nrm = vt[1]
        return np.array([nrm[0], nrm[1], -nrm @ c])

    L = {s: line(edge_points(s)) for s in ("top", "right", "left", "bottom")}

    def meet(a, b):
        p = np.cross(L[a], L[b])
        return p[:2] / p[2]

    found = {"TL": meet("top", "left"), "TR": meet("top", "right"),
             "BR": meet("bottom", "right")}
    for k, name in enumerate(("TL", "TR", "BR")):
        assert np.hypot(*(found[name] - t.corners_px[k])) < 0.3, name


def test_truth_roundtrips_json(tmp_path):
    r = render(Scene(material="sand", angle_deg=39, gamma_per_s=20, v_cm_s=8.0),
               Camera(width=320, height=180), seed=2)
    path = r.save(tmp_path / "sand")
    assert path.suffix == ".jpg" and path.with_suffix(".json").exists()
    t2 = Truth.from_json(path.with_suffix(".json"))
    assert t2.scene == r.truth.scene and t2.camera == r.truth.camera
    np.testing.assert_array_equal(t2.H_cm2px, r.truth.H_cm2px)
    np.testing.assert_array_equal(t2.profile_h_cm, r.truth.profile_h_cm)
    assert t2.H_cm == pytest.approx(22.0 - 15.0)
    assert t2.a_cm == pytest.approx(8.0 / 20)
    decoded = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)[..., ::-1]
    np.testing.assert_array_equal(decoded, r.image)


def test_truth_profile_matches_model():
    t = render(Scene(), Camera(width=320, height=180), seed=0).truth
    assert t.h_at(t.x_p_cm) == pytest.approx(t.h_m_cm, abs=1e-9)
    # explicit form against the implicit x(h) of the surface equation
    h = t.h_at(np.array([8.0, 14.0, 20.0]))
    tr, a = np.tan(np.radians(45)), 11.5 / 23
    x = t.x_p_cm + (15 - h) / tr + a / tr * np.log(15 / h)
    np.testing.assert_allclose(x, [8.0, 14.0, 20.0], atol=1e-9)


def test_same_seed_same_bytes_different_seed_different_noise():
    cam = Camera(width=320, height=180)
    a, b, c = (render(Scene(), cam, seed=s) for s in (7, 7, 8))
    assert a.encoded == b.encoded
    assert a.encoded != c.encoded
    diff = np.abs(a.image.astype(int) - c.image.astype(int))
    assert diff.mean() > 0.3  # noise differs everywhere, not just in a few pixels


@pytest.mark.parametrize("kw, shape, dtype", [
    (dict(colour=True), (180, 320, 3), np.uint8),
    (dict(colour=False), (180, 320), np.uint8),
    (dict(colour=False, fmt="png", bit_depth=16), (180, 320), np.uint16),
    (dict(colour=True, fmt="png", bit_depth=16), (180, 320, 3), np.uint16),
])
def test_formats(kw, shape, dtype):
    r = render(Scene(), Camera(width=320, height=180, **kw), seed=1)
    assert r.image.shape == shape and r.image.dtype == dtype


@pytest.mark.parametrize("kw, match", [
    (dict(fmt="tiff"), "fmt"), (dict(bit_depth=12), "bit_depth"),
    (dict(bit_depth=16, fmt="jpeg", colour=False), "bit_depth=16"),
    (dict(response="sepia"), "response"), (dict(width=4), "width"),
])
def test_bad_camera(kw, match):
    with pytest.raises(ValueError, match=match):
        Camera(**kw)


def test_bad_scene():
    with pytest.raises(ValueError, match="model"):
        Scene(model="cone")
    with pytest.raises(ValueError, match="h_m_cm"):
        Scene(h_m_cm=30)


def test_growth_states_follow_the_law():
    law = GrowthLaw(c0_cm2_s2=30, g_eff_cm_s2=5, H_star_cm=8)
    rows = pd.DataFrame(growth_states(Scene(material="sand", angle_deg=39, gamma_per_s=20),
                                      law, h_m_start_cm=5, h_m_end_cm=15, n_frames=9, fps=4))
    area = rows["area_cm2"].to_numpy()
    np.testing.assert_allclose(np.diff(area), np.diff(area).mean(), rtol=1e-6)  # constant flux
    np.testing.assert_allclose(rows["half_v2_cm2_s2"],
                               30 + 5 * np.clip(rows["H_cm"] - 8, 0, None), rtol=1e-9)
    assert (rows["u_cm_s"] > 0).all()
    assert rows["h_m_cm"].is_monotonic_increasing


def test_video_roundtrip_through_opencv(tmp_path):
    rows = render_growth(tmp_path / "grow.mp4", camera=Camera(width=320, height=180),
                         n_frames=5, fps=5.0, frames_dir=tmp_path / "frames")
    cap = cv2.VideoCapture(str(tmp_path / "grow.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    assert len(frames) == 5 and frames[0].shape == (180, 320, 3)
    # the video frames are the JPEG frames, to H.264's (lossy) accuracy
    jpg = cv2.imread(str(tmp_path / "frames" / "frame_0003.jpg"))
    assert np.abs(frames[3].astype(int) - jpg.astype(int)).mean() < 4
    truth = pd.read_csv(tmp_path / "grow_truth.csv")
    assert list(truth["frame"]) == [r["frame"] for r in rows]
    assert {"time_s", "h_m_cm", "H_cm", "v_cm_s", "u_cm_s"} <= set(truth.columns)


def test_video_is_deterministic(tmp_path):
    kw = dict(camera=Camera(width=160, height=90), n_frames=3, fps=5.0)
    render_growth(tmp_path / "a.mp4", **kw)
    render_growth(tmp_path / "b.mp4", **kw)
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()
