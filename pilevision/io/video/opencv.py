"""The fallback decoder: OpenCV's ``VideoCapture``, for files PyAV cannot open."""

from __future__ import annotations

from collections.abc import Iterator

from ...errors import ImageReadError
from ..sources import FrameItem, _selected


def _iter_video_opencv(path: str, start, stop, step, fps) -> Iterator[FrameItem]:
    import cv2

    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise ImageReadError(f"{path}: cannot open as a video")
    try:
        rate = cap.get(cv2.CAP_PROP_FPS) or 0.0
        index = -1
        while True:
            ok = cap.grab()
            if not ok:
                break
            index += 1
            if stop is not None and index >= stop:
                break
            if not _selected(index, start, stop, step):
                continue
            t = index / fps if fps else cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if not fps and t == 0.0 and index > 0 and rate:
                t = index / rate
            ok, image = cap.retrieve()
            if not ok or image is None:
                yield FrameItem(path, index, t, error=f"{path}: frame {index}: cannot decode")
                continue
            if image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
            yield FrameItem(path, index, t, image=image)
    finally:
        cap.release()
