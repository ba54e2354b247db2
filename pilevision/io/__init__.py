"""Reading frames: image files, videos and folders, the camera's tone curve."""

from .images import (
    MIN_IMAGE_SIDE_PX,
    check_array,
    read_image,
    to_grey,
    to_linear,
)
from .response import (
    check,
    decode,
    decode_lut,
    encode,
    resolve,
)
from .sources import (
    IMAGE_EXTENSIONS,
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
from .video import VideoChunk, iter_chunk, split_video

__all__ = [
    "read_image",
    "check_array",
    "to_grey",
    "to_linear",
    "MIN_IMAGE_SIDE_PX",
    "check",
    "resolve",
    "encode",
    "decode",
    "decode_lut",
    "VIDEO_EXTENSIONS",
    "IMAGE_EXTENSIONS",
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
]
