"""Stage 1: the cell found in the image and the map from pixels to cell-plane centimetres.

:mod:`.calibration` holds :class:`Calibration` (the homography and the lens model),
:mod:`.detect` finds the cell (:func:`find_cell`), :mod:`.thin` a transparent box whose
inner edges are thin lines (:func:`.thin.find_box`), :mod:`.hidden` the bottom corners a
pile hides, :mod:`.lines` the robust line fits of its edges, :mod:`.board` the calibration
from a printed chessboard (:func:`.board.from_board`), :mod:`.scale` one from a scale and
the floor line (:func:`.scale.from_scale_points`), :mod:`.funnel` the funnel's outlet
(:func:`.funnel.find_outlet`).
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
