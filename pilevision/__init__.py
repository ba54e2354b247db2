"""pilevision: surface profiles, BCRE fits and v(H) tables from images of 2D granular piles.

Public API: the names below; the reference is in the docs (``docs/reference``).
"""

from ._version import __version__
from .calibrate.calibration import Calibration, find_cell, from_corners, from_scale
from .errors import CalibrationError, ImageReadError, PilevisionError, SegmentationError
from .fit.flank import FitResult, Param, fit_flank, fit_profile
from .fit.materials import Material, get_material
from .io.images import read_image, to_grey, to_linear
from .pipeline import FrameResult, analyze_image
from .profile.segment import Segmentation, segment_pile
from .profile.surface import Profile, extract_profile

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
        from .batch.run import run_batch
        return run_batch
    raise AttributeError(f"module 'pilevision' has no attribute {name!r}")
