"""A decoded video frame as the grey picture a player shows: the luma plane at full scale
and full range (deeper grey kept as uint16, HDR transfers to linear light), square pixels,
mirrored and turned upright as the container's display matrix says."""

from __future__ import annotations

import numpy as np

_Y_PLANE_FORMATS = frozenset({"yuv420p", "yuv422p", "yuv444p", "yuv440p", "yuv411p",
                              "yuv410p", "nv12", "nv21"})
_FULL_RANGE_FORMATS = frozenset({"yuvj420p", "yuvj422p", "yuvj444p", "yuvj440p"})
_GREY_BITS = {"gray": 8, "gray9le": 9, "gray9be": 9, "gray10le": 10, "gray10be": 10,
              "gray12le": 12, "gray12be": 12, "gray14le": 14, "gray14be": 14,
              "gray16le": 16, "gray16be": 16}
_RANGE_MPEG = 1                          # AVCOL_RANGE_MPEG: limited ("tv") range


def _grey_plane(frame, bits: int) -> np.ndarray:
    """A grey video frame at full scale: 8-bit as it is, deeper data as uint16 spanning
    0-65535 (10- and 12-bit values are scaled up, as a 16-bit image of them would be);
    flagged limited range (16-235 at 8 bits) expanded to full range."""
    raw = frame.to_ndarray()
    limited = int(getattr(frame, "color_range", 0) or 0) == _RANGE_MPEG
    if bits == 8 and not limited:
        return raw
    top = (1 << bits) - 1
    v = raw.astype(np.float64)
    if limited:
        black, span = 16 << (bits - 8), 219 << (bits - 8)
        v = (v - black) * (top / span)
    if bits == 8:
        return np.clip(np.rint(v), 0, 255).astype(np.uint8)
    return np.clip(np.rint(v * (65535.0 / top)), 0, 65535).astype(np.uint16)


#: the HDR transfers of phone video (H.273 codes): SMPTE ST 2084 (PQ, HDR10) and ARIB
#: STD-B67 (HLG, as iPhones record)
_TRC_PQ, _TRC_HLG = 16, 18
_HDR_TRC = (_TRC_PQ, _TRC_HLG)
#: PQ's display light taken as full scale (1000 cd/m2, where phones' HDR peaks)
_PQ_FULL_SCALE = 0.1


def _hdr_linear(frame, trc: int) -> np.ndarray:
    """Linear light (uint16 at full scale) of an HDR frame's luma: HLG's inverse OETF
    (scene light) or PQ's EOTF (display light, 1000 cd/m2 as full scale, brighter clipped
    there). No ``--response`` curve undoes these: read as sRGB, v came out 2 % low (z -2.5
    on every frame). The 16-bit linear result is what ``response="auto"`` takes as
    linear."""
    e = frame.to_ndarray(format="gray16le").astype(np.float64) / 65535.0
    if trc == _TRC_HLG:
        a, b, c = 0.17883277, 0.28466892, 0.55991073
        lin = np.where(e <= 0.5, e * e / 3.0, (np.exp((e - c) / a) + b) / 12.0)
    else:
        m1, m2, c1, c2, c3 = 0.1593017578125, 78.84375, 0.8359375, 18.8515625, 18.6875
        p = np.power(np.clip(e, 0.0, 1.0), 1.0 / m2)
        lin = np.power(np.maximum(p - c1, 0.0) / (c2 - c3 * p), 1.0 / m1) / _PQ_FULL_SCALE
    return np.clip(np.rint(lin * 65535.0), 0, 65535).astype(np.uint16)


def luma(frame, sar=None) -> np.ndarray:
    """Grey array of a decoded PyAV frame, upright.

    The Y plane is taken as it is when it is already full range (MJPEG's yuvj*,
    full-range flagged video); limited-range video (16-235) goes through swscale's
    conversion to full-range grey, which is what a still image of the same scene reads as.
    Grey formats keep their depth (uint16 at full scale above 8 bits). The frame is turned
    as the container's display matrix says (phones store portrait or upside-down frames
    with a rotation that players apply), so that it looks as a player shows it.
    """
    name = frame.format.name
    trc = int(getattr(frame, "color_trc", 0) or 0)
    if trc in _HDR_TRC:
        grey = _hdr_linear(frame, trc)
    elif name in _FULL_RANGE_FORMATS or (name in _Y_PLANE_FORMATS
                                         and int(getattr(frame, "color_range", 0) or 0) == 2):
        plane = frame.planes[0]
        arr = np.frombuffer(plane, np.uint8).reshape(frame.height, plane.line_size)
        grey = arr[:, :frame.width].copy()
    elif name in _GREY_BITS:
        grey = _grey_plane(frame, _GREY_BITS[name])
    else:
        grey = frame.to_ndarray(format="gray")
    if sar and sar != 1:
        grey = _square_pixels(grey, sar)
    # a display matrix with a reflection (a front camera's mirror image): FFmpeg's rotation
    # is that of the matrix after a vertical flip of the stored frame (an hflip read as a
    # 180 degree turn put the image upside down)
    if _mirrored(frame):
        grey = grey[::-1]
    # PyAV's rotation: degrees counter-clockwise that undo the stored orientation
    turns = int(round(float(getattr(frame, "rotation", 0) or 0) / 90.0)) % 4
    if turns:
        return np.ascontiguousarray(np.rot90(grey, turns))
    return np.ascontiguousarray(grey) if grey.strides[0] < 0 else grey


def _square_pixels(grey: np.ndarray, sar) -> np.ndarray:
    """A frame of non-square pixels (``sar``: their width over height; camcorders, DV,
    anamorphic video) stretched, as a player shows it: wider pixels widen the frame,
    narrower ones heighten it (linear interpolation; nothing is thrown away). Read as
    stored, the cell looked 1.5-2.3 times too wide and every frame failed."""
    import cv2

    h, w = grey.shape
    size = (int(round(w * sar)), h) if sar > 1 else (w, int(round(h / sar)))
    return cv2.resize(grey, size, interpolation=cv2.INTER_LINEAR)


def _mirrored(frame) -> bool:
    """True when the frame's display matrix reflects it (negative determinant)."""
    try:
        import ctypes

        import av
        sd = frame.side_data.get(av.sidedata.sidedata.Type.DISPLAYMATRIX)
        if sd is None or sd.buffer_size < 36:
            return False
        m = np.frombuffer(ctypes.string_at(sd.buffer_ptr, 36), np.int32).astype(float)
    except Exception:                      # no side data (older PyAV, other frames)
        return False
    return m[0] * m[4] - m[1] * m[3] < 0
