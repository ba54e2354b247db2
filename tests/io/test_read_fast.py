"""OpenCV's fast path of read_image gives Pillow's pixels, orientation and errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageOps

from pilevision.errors import ImageReadError
from pilevision.io import images
from pilevision.io.images import read_image

SAMPLES = Path(__file__).resolve().parents[2] / "data" / "samples"


def _pillow(path) -> np.ndarray:
    with Image.open(path) as im:
        im.load()
        return images._pil_to_array(ImageOps.exif_transpose(im), str(path))


def _scene(h=180, w=320, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    base = np.stack([xx * 255 // w, yy * 255 // h, (xx + yy) % 256], axis=-1)
    return np.clip(base + rng.normal(0, 20, base.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("name", ["sand.jpg", "glass.jpg", "sugar.jpg"])
def test_samples_equal_pillow(name):
    path = SAMPLES / name
    with Image.open(path) as im:
        assert images._read_fast(im, path) is not None      # the fast path is taken
    assert np.array_equal(read_image(path), _pillow(path))


@pytest.mark.parametrize("kw", [dict(quality=95, subsampling=0), dict(quality=75),
                                dict(quality=85, subsampling=1),
                                dict(quality=90, progressive=True)])
@pytest.mark.parametrize("grey", [False, True])
def test_jpeg_equals_pillow(tmp_path, kw, grey):
    im = Image.fromarray(_scene())
    im = im.convert("L") if grey else im
    path = tmp_path / "f.jpg"
    im.save(path, **kw)
    a = read_image(path)
    assert a.ndim == (2 if grey else 3)
    assert np.array_equal(a, _pillow(path))


@pytest.mark.parametrize("mode", ["RGB", "L"])
def test_png_equals_pillow(tmp_path, mode):
    path = tmp_path / "f.png"
    Image.fromarray(_scene()).convert(mode).save(path)
    assert np.array_equal(read_image(path), _pillow(path))


@pytest.mark.parametrize("orientation", [3, 6, 8])
def test_exif_orientation_as_pillow(tmp_path, orientation):
    im = Image.fromarray(_scene())
    exif = Image.Exif()
    exif[0x0112] = orientation
    path = tmp_path / "o.jpg"
    im.save(path, exif=exif, quality=90)
    a = read_image(path)
    assert a.shape[:2] == ((320, 180) if orientation in (6, 8) else (180, 320))
    assert np.array_equal(a, _pillow(path))


def test_truncated_jpeg_still_fails(tmp_path):
    path = tmp_path / "t.jpg"
    Image.fromarray(_scene()).save(path, quality=90)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageReadError, match="truncated or corrupt"):
        read_image(path)
