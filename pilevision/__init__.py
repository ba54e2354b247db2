"""pilevision: surface profiles, BCRE fits and v(H) tables from images of 2D granular piles.

Public API (see ``docs/architecture.md``).
"""

from ._version import __version__
from .calibrate import Calibration, find_cell, from_corners, from_scale
from .errors import CalibrationError, ImageReadError, PilevisionError, SegmentationError
from .fit import FitResult, Param, fit_flank, fit_profile
from .imageio import read_image, to_grey, to_linear
from .materials import Material, get_material
from .pipeline import FrameResult, analyze_image
from .profile import Profile, extract_profile
from .segment import Segmentation, segment_pile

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
    "read_image",
    "to_grey",
    "to_linear",
    "Calibration",
    "find_cell",
    "from_corners",
    "from_scale",
    "Segmentation",
    "segment_pile",
    "Profile",
    "extract_profile",
    "analyze_image",
    "FrameResult",
    "run_batch",
]


def __getattr__(name):
    # the batch layer pulls in the executors; import it only when asked for
    if name == "run_batch":
        from .batch import run_batch
        return run_batch
    raise AttributeError(f"module 'pilevision' has no attribute {name!r}")
