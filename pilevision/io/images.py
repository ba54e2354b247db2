"""Reading images and converting them to linear grey light.

Arrays follow the pixel convention of ``docs/conventions.rst``: ``(rows, cols)`` for grey,
``(rows, cols, 3)`` in RGB order for colour; the centre of pixel (row i, col j) is at
``(u=j, v=i)``.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import cv2
import numpy as np

from ..errors import ImageReadError
from .response import decode, decode_lut, resolve

__all__ = ["read_image", "check_array", "to_grey", "to_linear", "MIN_IMAGE_SIDE_PX",
           "MAX_IMAGE_PIXELS", "max_image_pixels"]

#: images with a side shorter than this cannot hold a measurable cell
MIN_IMAGE_SIDE_PX = 32

#: the largest image read, in pixels (a 250 Mpx frame takes 750 MB as RGB), unless the
#: environment variable ``PILEVISION_MAX_PIXELS`` says otherwise: a file whose header
#: claims more (a "decompression bomb", 60000 x 60000 in a few kB) is refused before
#: anything is decoded
MAX_IMAGE_PIXELS = 250_000_000
MAX_PIXELS_ENV = "PILEVISION_MAX_PIXELS"


def max_image_pixels() -> int:
    """The pixel limit in force: ``PILEVISION_MAX_PIXELS`` if set (a positive integer),
    else :data:`MAX_IMAGE_PIXELS`."""
    text = os.environ.get(MAX_PIXELS_ENV, "").strip().replace("_", "")
    if text:
        try:
            value = int(float(text))
        except ValueError:
            value = 0
        if value > 0:
            return value
        raise ImageReadError(f"{MAX_PIXELS_ENV}={os.environ[MAX_PIXELS_ENV]!r}: not a "
                             "positive number of pixels")
    return MAX_IMAGE_PIXELS


def _open_checked(Image, p: Path, name: str):
    """``Image.open`` with Pillow's own bomb check (a warning above 89 Mpx, an error
    above 179 Mpx) replaced by :func:`max_image_pixels`."""
    limit = max_image_pixels()
    saved = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None
    try:
        im = Image.open(p)
    finally:
        Image.MAX_IMAGE_PIXELS = saved
    w, h = im.size
    if w * h > limit:
        im.close()
        raise ImageReadError(
            f"cannot read {name}: its header claims {w}x{h} px, more than the limit of "
            f"{limit:,} pixels (a damaged or hostile file?); to read it anyway, set "
            f"{MAX_PIXELS_ENV}={w * h}")
    return im


# Rec. 709 luma weights (the sRGB primaries), applied as OpenCV does with RGB2GRAY weights
_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


def read_image(path) -> np.ndarray:
    """Read an image file as an array, respecting its EXIF orientation.

    Parameters
    ----------
    path : str or Path
        Any format Pillow reads (JPEG, PNG, TIFF, BMP ...).

    Returns
    -------
    ndarray
        ``uint8`` ``(rows, cols, 3)`` RGB or ``(rows, cols)`` grey, or ``uint16`` (grey
        or RGB) for 16-bit files. An alpha channel is dropped.

    Raises
    ------
    ImageReadError
        The file is missing, empty, not an image, truncated or corrupt, or smaller than
        :data:`MIN_IMAGE_SIDE_PX` on a side. The message names the file and the problem.
    """
    from PIL import Image, UnidentifiedImageError

    p = Path(os.fspath(path))
    name = str(p)
    if not p.exists():
        raise ImageReadError(f"cannot read {name}: no such file")
    if p.is_dir():
        raise ImageReadError(f"cannot read {name}: it is a directory, not an image file")
    if p.stat().st_size == 0:
        raise ImageReadError(f"cannot read {name}: the file is empty (0 bytes)")
    try:
        with _open_checked(Image, p, name) as im, warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            arr = _read_fast(im, p)          # an ordinary 8-bit JPEG or PNG: OpenCV
            if arr is None:
                arr = _read_pil(im, p, name)
    except ImageReadError:
        raise
    except PermissionError as exc:
        raise ImageReadError(f"cannot read {name}: {exc.strerror or 'permission denied'}") \
            from None
    except UnidentifiedImageError:
        raise ImageReadError(f"cannot read {name}: not an image file (format not "
                             "recognised)") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise ImageReadError(f"cannot read {name}: the image data is truncated or "
                             f"corrupt ({exc})") from None
    if arr.ndim < 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ImageReadError(f"cannot read {name}: the image is empty ({arr.shape})")
    if min(arr.shape[:2]) < MIN_IMAGE_SIDE_PX:
        raise ImageReadError(f"cannot use {name}: the image is only {arr.shape[1]}x"
                             f"{arr.shape[0]} px (at least {MIN_IMAGE_SIDE_PX} px a side "
                             "needed)")
    return arr


def check_array(image, name: str = "<array>") -> np.ndarray:
    """An image array as the pipeline takes it, or a clear error.

    ``(rows, cols, 1)`` becomes grey, grey with alpha ``(rows, cols, 2)`` its grey plane,
    RGBA its RGB. Float images must hold finite values in [0, 1].

    Raises
    ------
    ImageReadError
        Wrong shape or type, non-finite values, a float image outside [0, 1].
    """
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (1, 2):
        a = a[..., 0]
    elif a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    if a.ndim not in (2, 3) or a.size == 0 or (a.ndim == 3 and a.shape[2] != 3):
        raise ImageReadError(f"{name}: expected a grey (rows, cols) or colour (rows, cols, 3) "
                             f"image, got shape {a.shape}")
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.integer)
                                   or np.issubdtype(a.dtype, np.floating)):
        raise ImageReadError(f"{name}: pixel values must be integers or floats, got {a.dtype}")
    if np.issubdtype(a.dtype, np.floating):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        if bad:
            raise ImageReadError(f"{name}: {bad} pixels are NaN or infinite")
        lo, hi = float(a.min()), float(a.max())
        if lo < 0.0 or hi > 1.0:
            raise ImageReadError(f"{name}: a float image must hold values in [0, 1], these "
                                 f"span {lo:g} to {hi:g} (8-bit data: divide by 255 or pass "
                                 "uint8)")
    elif a.dtype not in (np.uint8, np.uint16):
        lo, hi = int(a.min()), int(a.max())
        if lo < 0 or hi > 65535:
            raise ImageReadError(f"{name}: integer pixel values must be 0..65535, these span "
                                 f"{lo} to {hi}")
        a = a.astype(np.uint16 if hi > 255 else np.uint8)
    return a


def _read_pil(im, path: Path, name: str) -> np.ndarray:
    """The pixels of the image Pillow opened (``im``), EXIF orientation applied."""
    from PIL import ImageOps

    im.load()  # decodes everything: truncated files fail here
    if _is_16_bit_colour(im, path):
        # Pillow keeps only 8 bits of 16-bit colour: OpenCV reads all 16
        return _orient(_read_16_bit_colour(path, name), im.getexif().get(0x0112, 1))
    return _pil_to_array(ImageOps.exif_transpose(im), name)


def _read_fast(im, path: Path) -> np.ndarray | None:
    """The pixels of an ordinary 8-bit JPEG or PNG (grey or RGB, complete: a JPEG ending
    in its end-of-image marker, a PNG in its IEND chunk) decoded by OpenCV, 5-10 times
    faster than Pillow for a 1080p JPEG and the same pixels (both decode with
    libjpeg-turbo's exact integer IDCT and fancy upsampling: ``tests/io`` checks the
    bundled samples); the EXIF orientation applied as Pillow's ``exif_transpose`` does.
    None for anything else (Pillow reads it)."""
    if im.format not in ("JPEG", "PNG") or im.mode not in ("L", "RGB"):
        return None
    if im.format == "PNG" and _is_16_bit_colour(im, path):
        return None
    data = np.fromfile(path, dtype=np.uint8)
    tail = data[-12:].tobytes()
    if im.format == "JPEG" and tail[-2:] != b"\xff\xd9":
        return None
    if im.format == "PNG" and tail[4:8] != b"IEND":
        return None
    grey = im.mode == "L"
    flags = (cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR) | cv2.IMREAD_IGNORE_ORIENTATION
    arr = cv2.imdecode(data, flags)
    if arr is None or arr.dtype != np.uint8 or arr.shape[:2] != (im.height, im.width):
        return None
    if not grey:
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)
    return _orient(arr, im.getexif().get(0x0112, 1))


def _is_16_bit_colour(im, path: Path) -> bool:
    """A PNG or TIFF with 16 bits per colour sample (which Pillow opens as 8-bit RGB)."""
    if im.mode not in ("RGB", "RGBA"):
        return False
    if im.format == "PNG":
        with open(path, "rb") as f:
            head = f.read(26)       # signature, IHDR length and type, width, height, depth
        return len(head) == 26 and head[12:16] == b"IHDR" and head[24] == 16
    if im.format == "TIFF":
        bits = getattr(im, "tag_v2", {}).get(258)   # BitsPerSample
        bits = tuple(bits) if isinstance(bits, (tuple, list)) else (bits,)
        return 16 in bits
    return False


def _read_16_bit_colour(path: Path, name: str) -> np.ndarray:
    arr = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None or arr.dtype != np.uint16 or arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise ImageReadError(f"cannot read {name}: its 16-bit colour data could not be "
                             "decoded")
    return np.ascontiguousarray(arr[..., 2::-1])   # BGR(A) -> RGB, alpha dropped


#: EXIF orientation -> the array operation that displays the stored pixels upright
_ORIENT = {
    2: lambda a: a[:, ::-1], 3: lambda a: a[::-1, ::-1], 4: lambda a: a[::-1],
    5: lambda a: a.swapaxes(0, 1), 6: lambda a: np.rot90(a, -1),
    7: lambda a: a[::-1, ::-1].swapaxes(0, 1), 8: lambda a: np.rot90(a, 1),
}


def _orient(arr: np.ndarray, orientation) -> np.ndarray:
    """Apply an EXIF orientation tag (1-8) as Pillow's ``exif_transpose`` does."""
    op = _ORIENT.get(orientation)
    return arr if op is None else np.ascontiguousarray(op(arr))


def _pil_to_array(im, name) -> np.ndarray:
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I;16N"):
        return np.asarray(im, dtype=np.uint16).copy()
    if mode == "I":  # 32-bit integer: Pillow's container for 16-bit PNGs
        a = np.asarray(im)
        if a.size and (a.min() < 0 or a.max() > 65535):
            raise ImageReadError(f"cannot use {name}: 32-bit integer pixel values outside "
                                 "0..65535")
        return a.astype(np.uint16)
    if mode == "F":
        raise ImageReadError(f"cannot use {name}: floating-point images are not supported "
                             "(save as 8- or 16-bit)")
    if mode in ("L", "1", "LA"):
        return np.asarray(im.convert("L"), dtype=np.uint8).copy()
    if mode != "RGB":  # palette, RGBA, CMYK, YCbCr ...
        im = im.convert("RGB")
    return np.asarray(im, dtype=np.uint8).copy()


def to_grey(image: np.ndarray) -> np.ndarray:
    """Grey version of an image (same dtype); grey images are returned unchanged.

    Colour is combined with the Rec. 709 luma weights. For exact linear-light grey, call
    :func:`to_linear` first (it accepts colour) -- the difference matters only for
    strongly coloured edges.
    """
    image = np.asarray(image)
    if image.ndim == 2:
        return image
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ValueError(f"image must be (rows, cols) or (rows, cols, 3), got {image.shape}")
    rgb = image[..., :3]
    if rgb.dtype == np.uint8 or rgb.dtype == np.uint16:
        return cv2.transform(rgb, _LUMA[None, :]).reshape(rgb.shape[:2]).astype(rgb.dtype)
    return (rgb.astype(np.float32) @ _LUMA).astype(np.result_type(rgb.dtype, np.float32))


def _lut(response, bits):
    key = (str(response), bits)
    lut = _LUT_CACHE.get(key)
    if lut is None:
        lut = _LUT_CACHE[key] = decode_lut(response, bits)
    return lut


_LUT_CACHE: dict = {}


def to_linear(image: np.ndarray, response="auto", *, grey: bool = True) -> np.ndarray:
    """Camera values -> float32 linear light in [0, 1], grey by default.

    Parameters
    ----------
    image : ndarray
        ``uint8``, ``uint16`` (lookup table, fast) or float in [0, 1], grey or RGB.
    response : {"auto", "linear", "srgb", "bt709"} or float
        The camera's tone curve, undone here (see :mod:`pilevision.io.response`; "auto":
        sRGB for 8-bit values, linear for deeper ones).
    grey : bool
        Combine colour channels (in linear light, Rec. 709 weights) into one.

    Returns
    -------
    ndarray of float32, ``(rows, cols)`` (or ``(rows, cols, 3)`` with ``grey=False``).
    """
    image = np.asarray(image)
    response = resolve(response, image)
    if image.ndim not in (2, 3):
        raise ValueError(f"image must be (rows, cols) or (rows, cols, 3), got {image.shape}")
    if image.ndim == 3:
        image = image[..., :3]
    if image.dtype == np.uint8:
        lut = _lut(response, 8)
        lin = cv2.LUT(image, lut) if image.ndim == 2 or image.shape[2] <= 4 else lut[image]
    elif image.dtype == np.uint16:
        lin = _lut(response, 16)[image]
    elif np.issubdtype(image.dtype, np.floating):
        lin = decode(image, response)
    elif image.dtype == np.bool_:
        raise ValueError("image must hold intensities, got a boolean mask")
    else:
        warnings.warn(f"image of dtype {image.dtype} taken as 16-bit values", stacklevel=2)
        lin = _lut(response, 16)[np.clip(image, 0, 65535).astype(np.uint16)]
    lin = np.asarray(lin, dtype=np.float32)
    if grey and lin.ndim == 3:
        lin = cv2.transform(lin, _LUMA[None, :]).reshape(lin.shape[:2])
    return lin
