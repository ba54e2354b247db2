"""Stage 1: the cell found in the image and the map from pixels to cell-plane centimetres."""

from .calibration import (
    Calibration,
    find_cell,
    from_corners,
    from_scale,
)

__all__ = [
    "Calibration",
    "find_cell",
    "from_corners",
    "from_scale",
]
