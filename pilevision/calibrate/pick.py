"""Picking the cell by hand: a self-contained HTML page and the calibration it writes.

When :func:`~pilevision.calibrate.find_cell` cannot find the cell, the corners have to come
from a person. :func:`write_pick_page` writes one HTML file (the image embedded as a PNG
``data:`` URL, plain JavaScript, no server, no network) in which the user clicks the four
inner corners (TL, TR, BR, BL; the page says which one it expects next, points can be
dragged, undone and reset) or, in the scale mode, two points a known distance apart and two
points on the floor; drags rectangles over regions to ignore (timestamps, labels); sees the
cell plane's 5 cm grid over the photo, the traced surface if one is given and a magnifier
around the pointer; and downloads the calibration JSON or copies a command line.

Coordinates follow pilevision's convention: the centre of pixel (row i, col j) is
``(u=j, v=i)``; clicks are taken at sub-pixel precision (pointer events carry fractional
CSS pixels, and the page maps them through its own view transform, whatever the window's
size and ``devicePixelRatio``). The page's homography is the 8x8 system
:func:`~pilevision.calibrate.from_corners` solves, with the same corner order and the same
assignment of the cell's sizes to the quadrilateral's sides.

The JSON the page writes (corners form)::

    {"method": "corners", "corners_px": [[u, v] x 4, TL TR BR BL],
     "cell_w_cm": W, "cell_h_cm": H, "image_size": [width, height],
     "exclude_px": [[x0, y0, x1, y1], ...], "source": ..., "response": ...}

and the scale form (:func:`~pilevision.calibrate.from_scale`: the image taken as square to
the cell) adds ``"H_cm2px"``, ``"px_per_cm"``, ``"floor_v_px"``, ``"left_wall_u_px"`` and
the clicked points (``"scale_points_px"``, ``"scale_distance_cm"``, ``"floor_points_px"``),
with ``"method": "scale"``. Both load with :meth:`Calibration.from_json` as they are; the
loader here, :func:`load_picked`, builds the calibration through ``from_corners`` /
``from_scale`` and checks the form, and :func:`picked_exclusions` reads the rectangles
(both loaders put them in the calibration's ``exclusions``).
"""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import json
import math
import os
from pathlib import Path

import numpy as np

from .._atomic import atomic_write_text
from ..errors import CalibrationError
from . import Calibration, from_corners, from_scale

__all__ = ["write_pick_page", "load_picked", "picked_exclusions"]

_PAGE = Path(__file__).with_name("pick_page.html")


def _display_png(image) -> tuple[str, tuple[int, int]]:
    """The image as a PNG ``data:`` URL and its ``(width, height)``.

    A path is read as pilevision reads it (:func:`~pilevision.io.read_image`: EXIF
    orientation applied, so the page's pixels are the pipeline's pixels); 16-bit images
    are shown at 8 bits (``/257``, display only).
    """
    from PIL import Image

    from ..io.images import check_array, read_image

    if isinstance(image, (str, os.PathLike)):
        arr = read_image(image)
    else:
        arr = check_array(np.asarray(image))
    if arr.dtype == np.uint16:
        arr = (arr / 257.0 + 0.5).astype(np.uint8)
    elif arr.dtype != np.uint8:
        a = np.asarray(arr, float)
        a = a / max(float(np.nanmax(a)), 1e-12) if a.size and np.nanmax(a) > 1 else a
        arr = np.clip(np.nan_to_num(a) * 255 + 0.5, 0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="PNG", compress_level=6)
    url = "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
    return url, (int(arr.shape[1]), int(arr.shape[0]))


def _points(a, name) -> list | None:
    """``(N, 2)`` points as JSON lists, non-finite values as null (a break in a line)."""
    if a is None:
        return None
    p = np.asarray(a, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name} must be an (N, 2) array of (u, v) px, got shape {p.shape}")
    return [[float(u) if math.isfinite(u) else None, float(v) if math.isfinite(v) else None]
            for u, v in p.tolist()]


def write_pick_page(image, out_html, *, cell_size_cm=(45.0, 22.0), source=None,
                    response="auto", calibration: Calibration | None = None,
                    surface_px=None, command: str | None = None) -> Path:
    """Write the page on which the cell's corners (or a scale) are picked by hand.

    Parameters
    ----------
    image : str, Path or ndarray
        The photograph (a file as :func:`~pilevision.io.read_image` reads it, or an array
        as it returns), embedded in the page.
    out_html : str or Path
        The page to write (one file, nothing else needed to open it).
    cell_size_cm : (float, float)
        Inner size of the cell; as in :func:`~pilevision.calibrate.from_corners`, the
        longer size goes to the longer side of the clicked quadrilateral (the scale mode
        takes it as (width, height)).
    source : str or None
        Written to the JSON's ``source``; defaults to the image's path when one is given.
    response : str or None
        Written to the JSON's ``response`` (the tone curve the frames are analysed with).
    calibration : Calibration or None
        A calibration to start from (e.g. one :func:`find_cell` found and the user wants
        to correct): its corners are placed (where the image shows them) and its cell
        size is taken as (width, height).
    surface_px : array (N, 2) or None
        A traced surface in image px, drawn as a polyline (NaN rows break it).
    command : str or None
        A command line the page completes with ``--corners "x,y;x,y;x,y;x,y"`` and one
        ``--exclude x0,y0,x1,y1`` per excluded rectangle (e.g. ``"pilevision calibrate
        IMG.png --out calib.json"``); no command box when None.

    Returns
    -------
    Path
        ``out_html``.
    """
    w_cm, h_cm = (float(v) for v in cell_size_cm)
    if not (w_cm > 0 and h_cm > 0 and math.isfinite(w_cm) and math.isfinite(h_cm)):
        raise ValueError(f"cell_size_cm must be two positive numbers, got {cell_size_cm!r}")
    if source is None and isinstance(image, (str, os.PathLike)):
        source = str(image)
    url, size = _display_png(image)
    corners = None
    size_order = "longer"
    if calibration is not None:
        corners = _points(calibration.corners_image_px, "calibration corners")
        w_cm, h_cm = calibration.cell_w_cm, calibration.cell_h_cm
        size_order = "given"
    stem = Path(str(source)).stem if source else "picked"
    config = {
        "image_url": url, "image_size": list(size), "cell_size_cm": [w_cm, h_cm],
        "size_order": size_order, "source": None if source is None else str(source),
        "response": None if response is None else str(response),
        "command": None if command is None else str(command),
        "corners_px": corners, "exclude_px": None, "scale_distance_cm": None,
        "surface_px": _points(surface_px, "surface_px"),
        "download_name": f"{stem}.calibration.json",
    }
    text = json.dumps(config, allow_nan=False).replace("</", "<\\/")
    page = _PAGE.read_text(encoding="utf-8")
    title = html.escape(Path(str(source)).name if source else "image")
    page = page.replace("__TITLE__", title).replace("__CONFIG__", text)
    out = Path(out_html)
    atomic_write_text(out, page)
    return out


def _read(path_or_dict) -> dict:
    if isinstance(path_or_dict, dict):
        return path_or_dict
    s = str(path_or_dict)
    try:
        text = s if s.lstrip().startswith("{") else Path(s).read_text()
        d = json.loads(text)
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"cannot read picked calibration {s}: {exc}") from None
    if not isinstance(d, dict):
        raise CalibrationError(f"cannot read picked calibration {s}: not a JSON object")
    return d


def load_picked(path_or_dict) -> Calibration:
    """The calibration a pick page wrote (a JSON file, its text, or the parsed dict).

    Built through :func:`~pilevision.calibrate.from_corners` (the JSON's cell size as
    given: the page has already put the longer size on the longer side) or
    :func:`~pilevision.calibrate.from_scale`; ``source`` and ``response`` are carried
    over. The result equals :meth:`Calibration.from_dict` of the same data.

    Raises
    ------
    CalibrationError
        Not a picked calibration, or one that gives no calibration (corners not convex in
        the order TL, TR, BR, BL, sizes not positive ...).
    """
    d = _read(path_or_dict)
    try:
        method = d.get("method", "corners")
        size = (float(d["cell_w_cm"]), float(d["cell_h_cm"]))
        image_size = None if d.get("image_size") is None else tuple(d["image_size"])
        source = d.get("source")
        if method == "corners":
            cal = from_corners(np.asarray(d["corners_px"], float), size, image_size,
                               size_order="given", source=source)
        elif method == "scale":
            cal = from_scale(d["px_per_cm"], d["floor_v_px"], d["left_wall_u_px"],
                             cell_size_cm=size, image_size=image_size, source=source)
        else:
            raise ValueError(f"method must be 'corners' or 'scale', got {method!r}")
        exclusions = picked_exclusions(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"not a usable picked calibration: {exc}") from None
    if exclusions:      # the frames measured with it ignore them
        cal = dataclasses.replace(cal, exclusions=tuple(exclusions), H_cm2px=cal.H_cm2px)
    if d.get("response") is not None:
        cal = dataclasses.replace(cal, response=str(d["response"]), H_cm2px=cal.H_cm2px)
    return cal


def picked_exclusions(path_or_dict) -> list[tuple[float, float, float, float]]:
    """The excluded rectangles ``(x0, y0, x1, y1)`` in image px (``x0 <= x1``,
    ``y0 <= y1``) of a pick page's JSON; empty when there are none."""
    d = _read(path_or_dict)
    out = []
    for r in d.get("exclude_px") or []:
        x0, y0, x1, y1 = (float(v) for v in r)
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
            raise CalibrationError(f"excluded rectangle {r!r} is not finite")
        out.append((min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)))
    return out
