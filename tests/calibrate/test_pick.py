"""The hand-picking page: clicks in a real headless Chromium, the JSON it writes, its loader.

The browser tests dispatch mouse events through the DevTools protocol (``tests/browser.py``)
at screen positions computed from the truth's corners through the page's own
image-to-screen transform, so what they check is the path from a click to image pixels to
the JSON to a :class:`Calibration`. They are skipped when no Chromium is installed (Debian:
``apt-get install chromium``).
"""

import json
import math
import re
import time

import numpy as np
import pytest
from browser import Browser, find_chromium

from pilevision.calibrate import Calibration, from_corners, from_scale
from pilevision.calibrate.pick import load_picked, picked_exclusions, write_pick_page
from pilevision.errors import CalibrationError
from pilevision.synth import Camera, render

SIZE = (960, 540)
VIEW = (900, 600, 2.0)          # CSS px and devicePixelRatio: the image is shown scaled
COMMAND = "pilevision calibrate synth.png --out calib.json"

needs_chromium = pytest.mark.skipif(find_chromium() is None,
                                    reason="no chromium on PATH (apt-get install chromium)")


@pytest.fixture(scope="module")
def scene():
    return render(camera=Camera(width=SIZE[0], height=SIZE[1], rotation_deg=-1.0), seed=3)


@pytest.fixture(scope="module")
def page(scene, tmp_path_factory):
    truth = scene.truth
    u, v = from_corners(truth.corners_px, image_size=SIZE).cm_to_px(
        truth.profile_x_cm[::50], truth.profile_h_cm[::50])
    surface = np.c_[u, v]
    return write_pick_page(scene.image, tmp_path_factory.mktemp("pick") / "pick.html",
                           source="synth.png", command=COMMAND, surface_px=surface)


@pytest.fixture(scope="module")
def browser():
    if find_chromium() is None:
        pytest.skip("no chromium on PATH (apt-get install chromium)")
    with Browser() as b:
        b.viewport(*VIEW)
        yield b


def _open(b, page):
    b.open(page.resolve().as_uri())
    b.wait_for("window.pilevisionPick && pilevisionPick.ready()")


def _to_screen(b, u, v):
    """The page's image -> screen transform, rounded to 1/64 CSS px (exact in the float32
    the browser carries event coordinates in)."""
    x, y = b.evaluate(f"pilevisionPick.imageToScreen({float(u)!r}, {float(v)!r})")
    return round(x * 64) / 64, round(y * 64) / 64


def _to_image(b, x, y):
    """Screen -> image px from the page's view, computed here (not by the page)."""
    r = b.evaluate("(() => { const r = document.getElementById('view')"
                   ".getBoundingClientRect(); return [r.left, r.top]; })()")
    view = b.evaluate("pilevisionPick.view()")
    return ((x - r[0] - view["ox"]) / view["s"] - 0.5,
            (y - r[1] - view["oy"]) / view["s"] - 0.5)


def _click_button(b, selector):
    x, y = b.evaluate(f"(() => {{ const e = document.querySelector('{selector}');"
                      " e.scrollIntoView({block: 'center'}); const r = e"
                      ".getBoundingClientRect(); return [r.left + r.width / 2, "
                      "r.top + r.height / 2]; })()")
    b.click(x, y)


def _assert_same(a: Calibration, b: Calibration):
    np.testing.assert_array_equal(a.corners_px, b.corners_px)
    np.testing.assert_allclose(a.H_cm2px, b.H_cm2px, rtol=1e-9, atol=1e-9 * np.abs(b.H_cm2px).max())
    assert (a.cell_w_cm, a.cell_h_cm, a.image_size, a.method) == \
        (b.cell_w_cm, b.cell_h_cm, b.image_size, b.method)


# ----------------------------------------------------------------------------- no browser

def test_page_is_one_self_contained_file(page):
    text = page.read_text()
    assert "data:image/png;base64," in text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//|file:)""", text)
    assert "<link" not in text and "@import" not in text and "fetch(" not in text
    cfg = json.loads(re.search(r'<script id="pick-config" type="application/json">(.*?)'
                               r"</script>", text, re.S).group(1))
    assert cfg["image_size"] == list(SIZE) and cfg["command"] == COMMAND


def test_page_from_a_file_and_a_calibration(tmp_path):
    from PIL import Image

    img = np.zeros((40, 64), np.uint16)
    img[5:30, 8:50] = 40000
    Image.fromarray(img).save(tmp_path / "frame.png")
    cal = from_corners([[8, 5], [49, 5], [49, 29], [8, 29]], (45.0, 22.0), (64, 40))
    out = write_pick_page(tmp_path / "frame.png", tmp_path / "p.html", calibration=cal,
                          surface_px=[[1.0, 2.0], [np.nan, np.nan], [3.0, 4.0]])
    text = out.read_text()
    cfg = json.loads(re.search(r'<script id="pick-config" type="application/json">(.*?)'
                               r"</script>", text, re.S).group(1))
    assert cfg["source"] == str(tmp_path / "frame.png") and cfg["image_size"] == [64, 40]
    assert cfg["corners_px"] == cal.corners_px.tolist() and cfg["size_order"] == "given"
    assert cfg["surface_px"][1] == [None, None] and cfg["download_name"] == \
        "frame.calibration.json"
    with pytest.raises(ValueError):
        write_pick_page(img, tmp_path / "q.html", surface_px=[1.0, 2.0])


def test_load_picked_forms_and_errors():
    corners = [[100.5, 80.25], [860.0, 70.0], [870.0, 450.0], [95.0, 470.0]]
    d = {"method": "corners", "corners_px": corners, "cell_w_cm": 45.0, "cell_h_cm": 22.0,
         "image_size": [960, 540], "exclude_px": [[10, 20, 5, 8]], "source": "a.png",
         "response": "srgb"}
    cal = load_picked(d)
    _assert_same(cal, from_corners(corners, (45.0, 22.0), (960, 540)))
    assert (cal.source, cal.response) == ("a.png", "srgb")
    _assert_same(Calibration.from_json(json.dumps(d)), cal)
    assert picked_exclusions(d) == [(5.0, 8.0, 10.0, 20.0)]
    with pytest.raises(CalibrationError, match="convex"):
        load_picked(dict(d, corners_px=[corners[1], corners[0], corners[2], corners[3]]))
    with pytest.raises(CalibrationError):
        load_picked(dict(d, method="auto"))
    with pytest.raises(CalibrationError):
        load_picked("{not json")


# ----------------------------------------------------------------------------- browser

@needs_chromium
def test_clicked_corners_give_the_calibration(browser, page, scene):
    b = browser
    _open(b, page)
    assert b.evaluate("devicePixelRatio") == VIEW[2]
    clicked = []
    for k, (u, v) in enumerate(scene.truth.corners_px.tolist()):
        assert ["top-left", "top-right", "bottom-right", "bottom-left"][k] in \
            b.evaluate("document.getElementById('prompt').textContent")
        x, y = _to_screen(b, u, v)
        b.click(x, y)
        clicked.append(_to_image(b, x, y))
        s = b.evaluate("pilevisionPick.view().s")
        assert abs(clicked[-1][0] - u) <= 1 / 64 / s and abs(clicked[-1][1] - v) <= 1 / 64 / s
    text = b.evaluate("pilevisionPick.calibrationJSON()")
    d = json.loads(text)
    assert d["method"] == "corners" and d["image_size"] == list(SIZE)
    np.testing.assert_allclose(d["corners_px"], clicked, rtol=0, atol=1e-6)
    expected = from_corners(d["corners_px"], (45.0, 22.0), image_size=SIZE)
    _assert_same(Calibration.from_json(text), expected)
    _assert_same(load_picked(text), expected)
    assert (d["source"], d["response"]) == ("synth.png", "auto")
    # the command line carries the same corners
    cmd = b.evaluate("pilevisionPick.commandLine()")
    got = re.search(r'--corners "([^"]+)"', cmd).group(1)
    pairs = [[float(t) for t in p.split(",")] for p in got.split(";")]
    assert cmd.startswith(COMMAND) and np.allclose(pairs, clicked, atol=1e-4)

    # the page's homography and grid are from_corners' (same corners, same sizes)
    x, h = np.meshgrid(np.arange(0.0, 45.1, 5.0), np.arange(0.0, 22.1, 5.5))
    js = b.evaluate(f"(() => {{ const c = {json.dumps(d['corners_px'])};"
                    " const s = pilevisionPick.cellSize(c);"
                    " const H = pilevisionPick.homography(c, s[0], s[1]);"
                    f" return [s, {json.dumps(np.c_[x.ravel(), h.ravel()].tolist())}"
                    ".map(p => pilevisionPick.applyH(H, p[0], p[1]))]; })()")
    assert js[0] == [expected.cell_w_cm, expected.cell_h_cm]
    u, v = expected.cm_to_px(x.ravel(), h.ravel())
    np.testing.assert_allclose(np.array(js[1]), np.c_[u, v], rtol=0, atol=1e-9)


@needs_chromium
def test_exclusion_drag_move_and_undo(browser, page, scene):
    b = browser
    _open(b, page)
    for u, v in scene.truth.corners_px.tolist():
        b.click(*_to_screen(b, u, v))
    # a corner dragged 6 image px to the right, then undone
    tl = scene.truth.corners_px[0]
    x0, y0 = _to_screen(b, *tl)
    x1, y1 = _to_screen(b, tl[0] + 6.0, tl[1])
    b.drag(x0, y0, x1, y1)
    moved = json.loads(b.evaluate("pilevisionPick.calibrationJSON()"))["corners_px"][0]
    np.testing.assert_allclose(moved, _to_image(b, x1, y1), atol=1e-6)
    _click_button(b, "#undo")
    back = json.loads(b.evaluate("pilevisionPick.calibrationJSON()"))["corners_px"][0]
    np.testing.assert_allclose(back, _to_image(b, x0, y0), atol=1e-6)
    # an exclusion rectangle, dragged from bottom right to top left
    _click_button(b, "#m-exclude")
    a, c = _to_screen(b, 700.3, 300.7), _to_screen(b, 600.2, 250.1)
    b.drag(*a, *c)
    d = json.loads(b.evaluate("pilevisionPick.calibrationJSON()"))
    (pa, pc) = _to_image(b, *a), _to_image(b, *c)
    want = [min(pa[0], pc[0]), min(pa[1], pc[1]), max(pa[0], pc[0]), max(pa[1], pc[1])]
    assert len(d["exclude_px"]) == 1
    np.testing.assert_allclose(d["exclude_px"][0], want, atol=1e-6)
    np.testing.assert_allclose(picked_exclusions(d)[0], want, atol=1e-6)
    assert d["method"] == "corners" and len(d["corners_px"]) == 4   # the corners stay
    assert "--exclude " in b.evaluate("pilevisionPick.commandLine()")
    assert "remove" in b.evaluate("document.getElementById('excl').textContent")
    _click_button(b, "#excl button.rm")
    assert json.loads(b.evaluate("pilevisionPick.calibrationJSON()"))["exclude_px"] == []


@needs_chromium
def test_scale_mode_gives_from_scale(browser, page):
    b = browser
    _open(b, page)
    _click_button(b, "#m-scale")
    pts = [(100.25, 400.5), (500.75, 400.5), (80.5, 470.25), (800.0, 478.0)]
    screen = [_to_screen(b, u, v) for u, v in pts]
    for x, y in screen:
        b.click(x, y)
    assert b.evaluate("pilevisionPick.calibrationJSON()") is None    # no distance yet
    b.evaluate("(() => { const e = document.getElementById('dist'); e.value = '20';"
               " e.dispatchEvent(new Event('input')); })()")
    d = json.loads(b.evaluate("pilevisionPick.calibrationJSON()"))
    img = [_to_image(b, x, y) for x, y in screen]
    s = math.hypot(img[1][0] - img[0][0], img[1][1] - img[0][1]) / 20.0
    assert d["method"] == "scale"
    assert d["px_per_cm"] == pytest.approx(s, rel=1e-12)
    expected = from_scale(d["px_per_cm"], d["floor_v_px"], d["left_wall_u_px"],
                          cell_size_cm=(45.0, 22.0), image_size=SIZE)
    assert d["floor_v_px"] == pytest.approx(0.5 * (img[2][1] + img[3][1]), abs=1e-9)
    assert d["left_wall_u_px"] == pytest.approx(img[2][0], abs=1e-9)
    for cal in (load_picked(d), Calibration.from_json(json.dumps(d))):
        _assert_same(cal, expected)
        np.testing.assert_array_equal(cal.H_cm2px, expected.H_cm2px)
    assert "tilted" in b.evaluate("document.getElementById('warn').textContent")


@needs_chromium
def test_pixel_centres_on_screen(browser, tmp_path):
    """An image's pixel (row i, col j) is drawn centred where the page puts (u=j, v=i)."""
    b = browser
    img = np.zeros((32, 40), np.uint8)
    img[20, 13] = 255
    _open(b, write_pick_page(img, tmp_path / "dot.html"))
    want = b.evaluate("pilevisionPick.imageToScreen(13, 20)")
    x0, y0 = math.floor(want[0]) - 20, math.floor(want[1]) - 20     # CSS px, a 40 px clip
    shot = tmp_path / "dot.png"
    b.screenshot(shot, clip=(x0, y0, 40, 40))
    from PIL import Image

    a = np.asarray(Image.open(shot).convert("L")).astype(float)
    dpr = VIEW[2]
    assert a.shape == (40 * dpr, 40 * dpr)
    rows, cols = np.nonzero(a > 128)
    centre = (x0 + (cols.mean() + 0.5) / dpr, y0 + (rows.mean() + 0.5) / dpr)
    assert np.hypot(centre[0] - want[0], centre[1] - want[1]) < 0.25   # CSS px; a pixel: ~7


@needs_chromium
def test_download_writes_the_json(browser, page, scene, tmp_path):
    b = browser
    _open(b, page)
    b.send("Browser.setDownloadBehavior", session=False, behavior="allow",
           downloadPath=str(tmp_path))
    for u, v in scene.truth.corners_px.tolist():
        b.click(*_to_screen(b, u, v))
    b.wait_for("!document.getElementById('download').disabled")
    _click_button(b, "#download")
    target = tmp_path / "synth.calibration.json"
    deadline = time.monotonic() + 10
    while not target.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert target.exists()
    assert json.loads(target.read_text()) == \
        json.loads(b.evaluate("pilevisionPick.calibrationJSON()"))
    assert isinstance(load_picked(target), Calibration)
