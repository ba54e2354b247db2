"""pilevision: surface profiles, BCRE fits and v(H) tables from images of 2D granular piles.

Public API: the names below; the reference is in the docs (``docs/reference``).
"""

from ._lazy import attributes
from ._version import __version__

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


#: where each public name lives (imported on first use: ``import pilevision`` loads no
#: stage, so a command pays only for the stages it runs)
_NAMES = {
    "PilevisionError": ".errors",
    "ImageReadError": ".errors",
    "CalibrationError": ".errors",
    "SegmentationError": ".errors",
    "fit_flank": ".fit.flank",
    "fit_profile": ".fit.flank",
    "FitResult": ".fit.flank",
    "Param": ".fit.flank",
    "Material": ".fit.materials",
    "get_material": ".fit.materials",
    "read_image": ".io.images",
    "to_grey": ".io.images",
    "to_linear": ".io.images",
    "Calibration": ".calibrate.calibration",
    "find_cell": ".calibrate.detect",
    "from_corners": ".calibrate.calibration",
    "from_scale": ".calibrate.calibration",
    "Segmentation": ".profile.segment",
    "segment_pile": ".profile.segment",
    "Profile": ".profile.surface",
    "extract_profile": ".profile.surface",
    "analyze_image": ".pipeline",
    "FrameResult": ".pipeline",
    "run_batch": ".batch.run",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
