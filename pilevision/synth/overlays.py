"""What a recorder or an experimenter puts over the picture: a burned-in timestamp, black
letterbox bands, a label stuck on the cell's front plate, a ruler.

Each function takes a :class:`~pilevision.synth.scenes.Render` (or an :class:`Overlaid`,
to stack them) and returns an :class:`Overlaid`: the image with the overlay drawn in
camera values (as a recorder burns it in, after the tone curve), the truth (moved with the
picture where letterbox bands are added above it) and the rectangles that cover what was
drawn, as ``--exclude`` takes them (``x0, y0, x1, y1`` in px, NumPy-slice style).

Examples
--------
>>> from pilevision.synth import Camera, Scene, render
>>> from pilevision.synth.overlays import letterbox, timestamp
>>> r = render(Scene(material="sand"), Camera(width=640, height=360), seed=1)
>>> o = timestamp(letterbox(r, 40), corner="bottom-left")
>>> o.image.shape, len(o.exclude)
((440, 640, 3), 3)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from .scenes import Render, Truth

__all__ = ["Overlaid", "timestamp", "letterbox", "label", "ruler"]


@dataclass(frozen=True)
class Overlaid:
    """An image with overlays: the array, its truth and the rectangles that cover them."""

    image: np.ndarray = field(repr=False)
    truth: Truth
    exclude: tuple = ()

    def mask(self) -> np.ndarray:
        """The overlays' rectangles as a boolean mask of the image (True = overlay)."""
        from ..profile.exclude import ignore_mask
        m = ignore_mask(self.image.shape, self.exclude)
        return np.zeros(self.image.shape[:2], bool) if m is None else m


def _start(src) -> Overlaid:
    if isinstance(src, Overlaid):
        return src
    if isinstance(src, Render):
        return Overlaid(image=src.image, truth=src.truth, exclude=())
    raise TypeError(f"expected a Render or an Overlaid, got {type(src).__name__}")


def _white(img) -> tuple:
    top = 65535 if img.dtype == np.uint16 else 255
    return (top,) * (3 if img.ndim == 3 else 1)


def _box_text(img, rect, text, fg, bg):
    """A filled box with text in it (in place); ``rect`` integer x0, y0, x1, y1."""
    x0, y0, x1, y1 = rect
    cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), bg, -1)
    hpx = y1 - y0
    scale = max(0.2, 0.032 * hpx)
    thick = max(1, int(round(hpx / 14)))
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    if tw > 0.9 * (x1 - x0):          # the writing stays inside the box
        scale *= 0.9 * (x1 - x0) / tw
        thick = max(1, int(round(thick * 0.9 * (x1 - x0) / tw)))
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    ox = x0 + max(1, (x1 - x0 - tw) // 2)
    oy = y0 + (hpx + th) // 2
    cv2.putText(img, text, (ox, oy), cv2.FONT_HERSHEY_SIMPLEX, scale, fg, thick,
                cv2.LINE_AA)


def timestamp(src, corner: str = "bottom-left", *, text: str = "2026-12-22 10:14:07.233",
              height_frac: float = 0.06, margin_frac: float = 0.01) -> Overlaid:
    """A recorder's white timestamp box with black digits in a corner of the picture.

    ``corner``: "top-left", "top-right", "bottom-left" or "bottom-right" of the image;
    the box is ``height_frac`` of the image's height tall and as wide as its text.
    """
    o = _start(src)
    img = np.ascontiguousarray(o.image.copy())
    rows, cols = img.shape[:2]
    hpx = max(8, int(round(height_frac * rows)))
    scale = max(0.2, 0.032 * hpx)
    thick = max(1, int(round(hpx / 14)))
    tw = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)[0][0] + hpx // 2
    m = max(1, int(round(margin_frac * rows)))
    if corner not in ("top-left", "top-right", "bottom-left", "bottom-right"):
        raise ValueError(f"corner must be top-left, top-right, bottom-left or bottom-right, "
                         f"got {corner!r}")
    x0 = m if corner.endswith("left") else cols - m - tw
    y0 = m if corner.startswith("top") else rows - m - hpx
    rect = (x0, y0, x0 + tw, y0 + hpx)
    _box_text(img, rect, text, (0,) * len(_white(img)), _white(img))
    return Overlaid(img, o.truth, o.exclude + (tuple(float(v) for v in rect),))


def letterbox(src, band_px: int, *, caption: str | None = None) -> Overlaid:
    """Black bands of ``band_px`` rows added above and below the picture (a 16:9 recorder
    showing a wider picture); the truth's geometry moves down with the picture. With
    ``caption``, white text is written in the bottom band (a recorder's subtitle)."""
    o = _start(src)
    b = int(band_px)
    if b < 1:
        raise ValueError(f"band_px must be >= 1, got {band_px!r}")
    img = o.image
    pad = ((b, b), (0, 0)) + (((0, 0),) if img.ndim == 3 else ())
    out = np.ascontiguousarray(np.pad(img, pad))
    rows, cols = out.shape[:2]
    if caption:
        hpx = max(8, int(0.6 * b))
        scale = max(0.2, 0.032 * hpx)
        cv2.putText(out, caption, (b // 4, rows - (b - hpx) // 2 - 2), cv2.FONT_HERSHEY_SIMPLEX,
                    scale, _white(out), max(1, hpx // 14), cv2.LINE_AA)
    T = np.array([[1.0, 0, 0], [0, 1.0, b], [0, 0, 1.0]])
    t = o.truth
    truth = dataclasses.replace(t, H_cm2px=T @ t.H_cm2px,
                                corners_px=np.asarray(t.corners_px) + [0.0, b],
                                image_size=(cols, rows))
    moved = tuple((x0, y0 + b, x1, y1 + b) for x0, y0, x1, y1 in o.exclude)
    bands = ((0.0, 0.0, float(cols), float(b)), (0.0, float(rows - b), float(cols), float(rows)))
    return Overlaid(out, truth, moved + bands)


def label(src, x_cm: float, h_cm: float, w_cm: float = 5.0, tall_cm: float = 2.0, *,
          text: str = "RUN 12  sugar") -> Overlaid:
    """A white label with dark writing stuck on the cell's front plate, its lower-left
    corner at cell position ``(x_cm, h_cm)`` and ``w_cm`` x ``tall_cm`` in size (its
    rectangle in the image: the box around the mapped corners)."""
    o = _start(src)
    img = np.ascontiguousarray(o.image.copy())
    u, v = o.truth.cm_to_px(np.array([x_cm, x_cm + w_cm, x_cm + w_cm, x_cm]),
                            np.array([h_cm, h_cm, h_cm + tall_cm, h_cm + tall_cm]))
    rows, cols = img.shape[:2]
    x0, x1 = int(max(0, np.floor(u.min()))), int(min(cols, np.ceil(u.max()) + 1))
    y0, y1 = int(max(0, np.floor(v.min()))), int(min(rows, np.ceil(v.max()) + 1))
    grey = tuple(int(0.2 * c) for c in _white(img))
    _box_text(img, (x0, y0, x1, y1), text, grey, _white(img))
    return Overlaid(img, o.truth, o.exclude + ((float(x0), float(y0), float(x1), float(y1)),))


def ruler(src, x_cm: float, width_cm: float = 1.2) -> Overlaid:
    """A light steel ruler held upright against the front plate at ``x_cm``, across the
    whole image height, with dark ticks every 0.5 cm of the image's height."""
    o = _start(src)
    img = np.ascontiguousarray(o.image.copy())
    rows, cols = img.shape[:2]
    u, _ = o.truth.cm_to_px(np.array([x_cm, x_cm + width_cm]), np.array([0.0, 0.0]))
    x0, x1 = int(max(0, np.floor(u.min()))), int(min(cols, np.ceil(u.max()) + 1))
    light = tuple(int(0.75 * c) for c in _white(img))
    dark = tuple(int(0.1 * c) for c in _white(img))
    cv2.rectangle(img, (x0, 0), (x1 - 1, rows - 1), light, -1)
    step = max(3, int(round(0.5 * o.truth.px_per_cm)))
    for k, y in enumerate(range(0, rows, step)):
        cv2.line(img, (x0, y), (x0 + (x1 - x0) // (2 if k % 2 else 3), y), dark, 1)
    return Overlaid(img, o.truth, o.exclude + ((float(x0), 0.0, float(x1), float(rows)),))
