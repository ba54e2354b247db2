"""pilevision: surface profiles, BCRE fits and v(H) tables from images of 2D granular piles.

Public API (see ``docs/architecture.md``).
"""

from ._version import __version__
from .errors import CalibrationError, ImageReadError, PilevisionError, SegmentationError
from .fit import FitResult, Param, fit_flank, fit_profile
from .materials import Material, get_material

__all__ = [
    "__version__",
    "PilevisionError",
    "ImageReadError",
    "CalibrationError",
    "SegmentationError",
    "fit_flank",
    "fit_profile",
    "FitResult",
    "Param",
    "Material",
    "get_material",
]
