"""Stage 1: the cell found in the image and the map from pixels to cell-plane centimetres.

:mod:`.calibration` holds :class:`Calibration` (the homography and the lens model),
:mod:`.detect` finds the cell (:func:`find_cell`), :mod:`.lines` the robust line fits of its
edges, :mod:`.board` the calibration from a printed chessboard (:func:`.board.from_board`).
"""

from .calibration import (
    Calibration,
    apply_h,
    from_corners,
    from_scale,
)
from .detect import find_cell

__all__ = [
    "Calibration",
    "apply_h",
    "find_cell",
    "from_corners",
    "from_scale",
]
