"""Stage 1: the cell found in the image and the map from pixels to cell-plane centimetres.

:mod:`.calibration` holds :class:`Calibration` (the homography and the lens model),
:mod:`.detect` finds the cell (:func:`find_cell`), :mod:`.thin` a transparent box whose
inner edges are thin lines (:func:`.thin.find_box`), :mod:`.hidden` the bottom corners a
pile hides, :mod:`.lines` the robust line fits of its edges, :mod:`.board` the calibration
from a printed chessboard (:func:`.board.from_board`), :mod:`.scale` one from a scale and
the floor line (:func:`.scale.from_scale_points`), :mod:`.funnel` the funnel's outlet
(:func:`.funnel.find_outlet`).
"""

from .._lazy import attributes

__all__ = [
    "Calibration",
    "apply_h",
    "find_cell",
    "from_corners",
    "from_scale",
]

#: where each public name lives (imported on first use)
_NAMES = {
    "Calibration": ".calibration",
    "apply_h": ".calibration",
    "from_corners": ".calibration",
    "from_scale": ".calibration",
    "find_cell": ".detect",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
