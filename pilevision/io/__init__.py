"""Reading frames: image files, videos and folders, the camera's tone curve."""

from .._lazy import attributes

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

#: where each public name lives (imported on first use)
_NAMES = {
    "MIN_IMAGE_SIDE_PX": ".images",
    "check_array": ".images",
    "read_image": ".images",
    "to_grey": ".images",
    "to_linear": ".images",
    "check": ".response",
    "decode": ".response",
    "decode_lut": ".response",
    "encode": ".response",
    "resolve": ".response",
    "IMAGE_EXTENSIONS": ".sources",
    "VIDEO_EXTENSIONS": ".sources",
    "FrameItem": ".sources",
    "Source": ".sources",
    "expand_inputs": ".sources",
    "iter_frames": ".sources",
    "iter_source": ".sources",
    "natural_key": ".sources",
    "read_frame": ".sources",
    "read_grey": ".sources",
    "VideoChunk": ".video",
    "iter_chunk": ".video",
    "split_video": ".video",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
