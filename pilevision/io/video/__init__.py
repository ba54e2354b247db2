"""Reading videos: PyAV decodes them (container timestamps, the luma plane straight to a
grey array); OpenCV's ``VideoCapture`` is the fallback when PyAV cannot open a file.

A video frame's index is its position in presentation order (the frames' timestamps are
read from the packets first, so a variable frame rate, as phones record, loses no frame and
gives no duplicate index); phone videos stored rotated are turned upright as a player shows
them. The modules: :mod:`.pictures` (a decoded frame to a grey array), :mod:`.pyav` (stream
probing, the packet scan, the frame iterator), :mod:`.chunks` (runs of frames decoded by
parallel workers), :mod:`.opencv` (the fallback), :mod:`.backend` (which one reads a file).

What reads an input whatever it is (folders, globs, the frames' items) is in
:mod:`pilevision.io.sources`; its names are importable from here too.
"""

from ..sources import (
    IMAGE_EXTENSIONS,
    SIDECAR_EXTENSIONS,
    VIDEO_EXTENSIONS,
    FrameItem,
    Source,
    expand_inputs,
    iter_frames,
    iter_source,
    natural_key,
    read_frame,
    read_grey,
)
from .chunks import VideoChunk, iter_chunk, split_video
from .pyav import video_stream

__all__ = [
    "VIDEO_EXTENSIONS",
    "IMAGE_EXTENSIONS",
    "SIDECAR_EXTENSIONS",
    "FrameItem",
    "Source",
    "natural_key",
    "expand_inputs",
    "iter_source",
    "iter_frames",
    "read_frame",
    "read_grey",
    "VideoChunk",
    "split_video",
    "iter_chunk",
    "video_stream",
]
