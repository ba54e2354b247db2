"""Decompression bombs: a header that claims 60000 x 60000 px is refused in one line
before anything is decoded; Pillow's own limits (a warning above 89 Mpx) do not apply."""

from __future__ import annotations

import io
import struct
import warnings
import zlib

import numpy as np
import pytest
from PIL import Image

from pilevision.errors import ImageReadError
from pilevision.io.images import MAX_IMAGE_PIXELS, read_image


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (struct.pack(">I", len(data)) + kind + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))


def bomb_png(path, w=60000, h=60000) -> None:
    """A PNG of a few bytes whose header claims ``w`` x ``h`` grey pixels."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr)
                     + _chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + _chunk(b"IEND", b""))


def bomb_jpeg(path, w=60000, h=60000) -> None:
    """A small JPEG whose frame header (SOF0) is made to claim ``w`` x ``h`` pixels."""
    buf = io.BytesIO()
    Image.fromarray(np.full((64, 64), 128, np.uint8)).save(buf, "JPEG")
    data = bytearray(buf.getvalue())
    i = data.index(b"\xff\xc0")
    data[i + 5:i + 9] = struct.pack(">HH", h, w)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("make", [bomb_png, bomb_jpeg])
def test_a_claimed_60000_square_image_is_refused_naming_the_limit(tmp_path, make):
    path = tmp_path / f"bomb.{'png' if make is bomb_png else 'jpg'}"
    make(path)
    with pytest.raises(ImageReadError) as err:
        read_image(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and "60000x60000" in msg
    assert f"{MAX_IMAGE_PIXELS:,}" in msg and "PILEVISION_MAX_PIXELS=3600000000" in msg


def test_the_limit_is_ours_not_pillows(tmp_path, monkeypatch):
    a = (np.arange(64 * 96).reshape(64, 96) % 251).astype(np.uint8)
    path = tmp_path / "big.png"
    Image.fromarray(a).save(path)
    # as if the file were above Pillow's warning and error thresholds (89 and 179 Mpx)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                # no DecompressionBombWarning
        assert np.array_equal(read_image(path), a)
    assert Image.MAX_IMAGE_PIXELS == 1000             # Pillow's setting left as it was
    monkeypatch.setenv("PILEVISION_MAX_PIXELS", str(64 * 96 - 1))
    with pytest.raises(ImageReadError, match="64x96|96x64"):
        read_image(path)
    monkeypatch.setenv("PILEVISION_MAX_PIXELS", str(64 * 96))
    assert read_image(path).shape == (64, 96)
    monkeypatch.setenv("PILEVISION_MAX_PIXELS", "lots")
    with pytest.raises(ImageReadError, match="PILEVISION_MAX_PIXELS='lots'"):
        read_image(path)
