"""Stages 2-3: the pile separated from its background and its top surface h(x) in cm."""

from .._lazy import attributes

__all__ = [
    "Segmentation",
    "segment_pile",
    "working_step",
    "FLAG_SATURATED",
    "SATURATED_FRACTION",
    "Profile",
    "extract_profile",
    "FLAG_TAIL_CUT",
    "FLAG_NO_PILE",
    "ignore_mask",
    "mask_to_rects",
    "read_mask",
]

#: where each public name lives (imported on first use)
_NAMES = {
    "FLAG_SATURATED": ".segment",
    "SATURATED_FRACTION": ".segment",
    "Segmentation": ".segment",
    "segment_pile": ".segment",
    "working_step": ".segment",
    "FLAG_NO_PILE": ".surface",
    "FLAG_TAIL_CUT": ".surface",
    "Profile": ".surface",
    "extract_profile": ".surface",
    "ignore_mask": ".exclude",
    "mask_to_rects": ".exclude",
    "read_mask": ".exclude",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
