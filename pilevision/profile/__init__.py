"""Stages 2-3: the pile separated from its background and its top surface h(x) in cm."""

from .exclude import ignore_mask, mask_to_rects, read_mask
from .segment import (
    FLAG_SATURATED,
    SATURATED_FRACTION,
    Segmentation,
    segment_pile,
    working_step,
)
from .surface import (
    FLAG_NO_PILE,
    FLAG_TAIL_CUT,
    Profile,
    extract_profile,
)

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
