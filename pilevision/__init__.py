"""pilevision: surface profiles, BCRE fits and v(H) tables from images of 2D granular piles.

Public API: the names below; the reference is in the docs (``docs/reference``).
"""

import importlib

from ._version import __version__
from .errors import CalibrationError, ImageReadError, PilevisionError, SegmentationError

#: where each public name lives; imported when first asked for, so that the command line
#: starts (and handles Ctrl-C) before numpy, OpenCV and the compiled kernels load
_LAZY = {
    "Calibration": "calibrate.calibration", "find_cell": "calibrate.calibration",
    "from_corners": "calibrate.calibration", "from_scale": "calibrate.calibration",
    "FitResult": "fit.flank", "Param": "fit.flank", "fit_flank": "fit.flank",
    "fit_profile": "fit.flank", "Material": "fit.materials", "get_material": "fit.materials",
    "read_image": "io.images", "to_grey": "io.images", "to_linear": "io.images",
    "FrameResult": "pipeline", "analyze_image": "pipeline",
    "Segmentation": "profile.segment", "segment_pile": "profile.segment",
    "Profile": "profile.surface", "extract_profile": "profile.surface",
    "run_batch": "batch.run",
}
_SUBPACKAGES = ("batch", "calibrate", "cli", "fit", "growth", "io", "profile", "report",
                "synth", "pipeline", "options", "tables", "flags", "errors")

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
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'pilevision' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
