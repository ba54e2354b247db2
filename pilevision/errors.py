"""Exceptions for user-facing errors.

A :class:`PilevisionError` is a problem with the user's input (a file that is not an
image, a cell that cannot be found ...). Its message is one line that names the file and
what is wrong; the command line prints it without a traceback and exits non-zero.
"""


class PilevisionError(Exception):
    """Base class of the errors a user can cause and fix."""


class ImageReadError(PilevisionError):
    """An input file cannot be read as an image or video frame."""


class CalibrationError(PilevisionError):
    """The cell cannot be found or the calibration is unusable."""


class SegmentationError(PilevisionError):
    """No pile can be separated from the backlit cell."""


class OutputExistsError(PilevisionError):
    """An output would be overwritten without ``--force`` (a usage error: exit code 2)."""
