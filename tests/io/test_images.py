"""Reader contract: formats, bit depths, EXIF orientation and clear errors on bad files."""

import cv2
import numpy as np
import pytest
from PIL import Image

from pilevision.errors import ImageReadError
from pilevision.io.images import read_image, to_grey, to_linear
from pilevision.io.response import decode, encode


def _rgb(h=48, w=64, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_png_colour_roundtrip_is_rgb(tmp_path):
    a = _rgb()
    p = tmp_path / "c.png"
    cv2.imwrite(str(p), a[..., ::-1])  # OpenCV writes BGR
    b = read_image(p)
    assert b.dtype == np.uint8 and b.shape == a.shape
    np.testing.assert_array_equal(a, b)


def test_grey_8_and_16_bit(tmp_path):
    g8 = _rgb()[..., 0]
    g16 = (np.arange(48 * 64, dtype=np.uint32).reshape(48, 64) * 21).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "g8.png"), g8)
    cv2.imwrite(str(tmp_path / "g16.png"), g16)
    a, b = read_image(tmp_path / "g8.png"), read_image(tmp_path / "g16.png")
    assert a.dtype == np.uint8 and a.shape == (48, 64)
    assert b.dtype == np.uint16 and b.shape == (48, 64)
    np.testing.assert_array_equal(a, g8)
    np.testing.assert_array_equal(b, g16)


@pytest.mark.parametrize("ext", [".png", ".tif"])
def test_16_bit_colour_keeps_all_16_bits(tmp_path, ext):
    """Pillow would open these as 8-bit RGB; the reader keeps every bit."""
    a = np.random.default_rng(3).integers(0, 65536, (48, 64, 3), dtype=np.uint16)
    p = tmp_path / f"c16{ext}"
    cv2.imwrite(str(p), a[..., ::-1])
    b = read_image(p)
    assert b.dtype == np.uint16 and b.shape == a.shape
    np.testing.assert_array_equal(b, a)
    # with an alpha channel: dropped
    cv2.imwrite(str(p), np.dstack([a[..., ::-1], np.full(a.shape[:2], 65535, np.uint16)]))
    np.testing.assert_array_equal(read_image(p), a)


@pytest.mark.parametrize("orientation", range(1, 9))
def test_orientation_of_16_bit_colour_matches_pillows(orientation):
    from PIL import ImageOps

    from pilevision.io.images import _orient

    a = _rgb(h=6, w=10, seed=orientation)
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = orientation
    im.info["exif"] = exif.tobytes()
    want = np.asarray(ImageOps.exif_transpose(im))
    np.testing.assert_array_equal(_orient(a, orientation), want)


def test_exif_orientation_is_respected(tmp_path):
    a = np.zeros((40, 80, 3), np.uint8)
    a[:10, :20] = 255  # bright block at the top-left of the stored pixels
    im = Image.fromarray(a)
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 CW to display"
    p = tmp_path / "rot.jpg"
    im.save(p, exif=exif, quality=95)
    b = read_image(p)
    assert b.shape[:2] == (80, 40)  # displayed upright: portrait
    # stored top-left ends at the displayed top-right after a 90 deg clockwise turn
    assert b[:20, -10:].mean() > 200 and b[-20:, :10].mean() < 30


@pytest.mark.parametrize("content, match", [
    (b"", "empty"),
    (b"this is not an image\n" * 10, "not an image"),
])
def test_bad_files(tmp_path, content, match):
    p = tmp_path / "sugar.jpg"
    p.write_bytes(content)
    with pytest.raises(ImageReadError, match=match) as e:
        read_image(p)
    assert "sugar.jpg" in str(e.value)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ImageReadError, match="no such file"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(ImageReadError, match="directory"):
        read_image(tmp_path)


def test_truncated_jpeg(tmp_path):
    ok, buf = cv2.imencode(".jpg", _rgb(240, 320))
    p = tmp_path / "cut.jpg"
    p.write_bytes(buf.tobytes()[: len(buf) // 2])
    with pytest.raises(ImageReadError, match="truncated or corrupt") as e:
        read_image(p)
    assert "cut.jpg" in str(e.value)


def test_tiny_image(tmp_path):
    p = tmp_path / "tiny.png"
    cv2.imwrite(str(p), np.zeros((8, 8), np.uint8))
    with pytest.raises(ImageReadError, match="only 8x8 px"):
        read_image(p)


@pytest.mark.parametrize("response", ["linear", "srgb", 2.2])
def test_to_linear_matches_decode(response):
    a = _rgb()
    lin = to_linear(a, response, grey=False)
    np.testing.assert_allclose(lin, decode(a / 255.0, response), atol=1e-6)
    g16 = (np.arange(4096, dtype=np.uint16) * 16).reshape(64, 64)
    np.testing.assert_allclose(to_linear(g16, response), decode(g16 / 65535.0, response),
                               atol=1e-6)


def test_to_linear_grey_is_luminance_of_linear_channels():
    lin_rgb = np.random.default_rng(1).uniform(0, 1, (20, 30, 3))
    img = np.round(encode(lin_rgb, "srgb") * 255).astype(np.uint8)
    g = to_linear(img, "srgb")
    want = decode(img / 255.0, "srgb") @ np.array([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(g, want, atol=1e-5)
    assert to_grey(img).shape == (20, 30)
    with pytest.raises(ValueError, match="response"):
        to_linear(img, "bogus")
