"""Command-line options shared by the per-frame commands (``fit``, ``batch``).

``add_frame_options(parser)`` registers the fit options and the calibration options;
``frame_options_from_args(args)`` turns them into the keyword arguments of
``pilevision.pipeline.analyze_image``; ``add_calibration_options`` /
``calibration_from_args(args, image)`` serve ``pilevision calibrate`` (a JSON file, four
clicked corners or the cell found in the image).
"""

from __future__ import annotations

import argparse

__all__ = [
    "MODELS",
    "FLANKS",
    "add_calibration_options",
    "add_frame_options",
    "frame_options_from_args",
    "calibration_from_args",
    "parse_cell_size",
    "parse_corners",
    "parse_response",
]

MODELS = ("wedge", "alonso-herrmann", "bcre", "bcre-growth")
FLANKS = ("away", "toward", "both")


#: what ``--plot`` files may end with (matplotlib's writers; calibrate's drawing: OpenCV's)
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".tif", ".tiff", ".eps", ".webp")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


def check_suffix(path, allowed, option: str = "--plot") -> None:
    """Refuse an output name whose format is unknown before any work is done."""
    from pathlib import Path

    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"{option} {path}: the file name must end with one of "
                         f"{', '.join(allowed)} (it says which format to write)")


def parse_cell_size(text: str) -> tuple[float, float]:
    """``"45x22"`` -> ``(45.0, 22.0)`` (width x height, cm)."""
    try:
        w, h = (float(v) for v in str(text).lower().replace("*", "x").split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"cell size must look like 45x22 (width x height in cm), got {text!r}") from None
    if not (w > 0 and h > 0):
        raise argparse.ArgumentTypeError(f"cell size must be positive, got {text!r}")
    return w, h


def parse_corners(text: str) -> tuple[tuple[float, float], ...]:
    """``"x,y;x,y;x,y;x,y"`` (px, TL TR BR BL) -> four ``(u, v)`` pairs."""
    try:
        pts = tuple(tuple(float(v) for v in p.split(",")) for p in str(text).split(";"))
        if len(pts) != 4 or any(len(p) != 2 for p in pts):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"corners must be four x,y pairs separated by ';' (TL;TR;BR;BL in px), "
            f"got {text!r}") from None
    return pts


def parse_response(text: str) -> str | float:
    """``auto``, ``linear``, ``srgb``, ``bt709`` or a number (a power-law gamma such as
    2.2)."""
    from ..io.response import check

    try:
        return check(str(text).strip().lower())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return v


def add_calibration_options(parser: argparse.ArgumentParser) -> None:
    """Register ``--cell-size``, ``--corners`` and ``--response`` (what finding the cell
    needs; ``pilevision calibrate`` uses only these)."""
    c = parser.add_argument_group("calibration")
    c.add_argument("--cell-size", type=parse_cell_size, default=(45.0, 22.0),
                   dest="cell_size_cm", metavar="WxH", help="inner cell size in cm (45x22)")
    c.add_argument("--corners", type=parse_corners, metavar='"x,y;x,y;x,y;x,y"',
                   help="inner cell corners in px, TL;TR;BR;BL (default: found)")
    c.add_argument("--response", type=parse_response, default="auto",
                   metavar="{auto,linear,srgb,bt709,GAMMA}",
                   help="camera tone curve undone before edges are located; auto (the "
                        "default): srgb for 8-bit images and videos (ordinary cameras and "
                        "phones), linear for 16-bit ones (raw, scientific cameras); bt709 "
                        "for video that follows Rec. 709")


def add_frame_options(parser: argparse.ArgumentParser) -> None:
    """Register the per-frame fit options and the calibration options on ``parser``
    (the calibration options of :func:`add_calibration_options` plus ``--calibration``)."""
    g = parser.add_argument_group("per-frame options (the same in fit and batch)")
    g.add_argument("--material", metavar="NAME",
                   help="material preset from the paper's Table 1 (angle, gamma ...)")
    g.add_argument("--gamma", type=_positive, metavar="PER_S",
                   help="exchange rate gamma in 1/s (overrides the material's)")
    g.add_argument("--angle", type=float, dest="angle_deg", metavar="DEG",
                   help="fix the repose angle in degrees (default: fitted)")
    g.add_argument("--model", choices=MODELS, default=None,
                   help="surface-shape model (default: the material's, wedge for one "
                        "without a curved tail, else bcre)")
    g.add_argument("--flank", choices=FLANKS, default="away",
                   help="which flank to fit (relative to the pour point)")
    g.add_argument("--funnel-outlet-cm", type=float, dest="funnel_outlet_cm", metavar="Y",
                   help="height of the funnel outlet above the cell floor (cm), for H")
    g.add_argument("--bootstrap", type=_nonneg_int, default=0, metavar="N",
                   help="uncertainties from N moving-block bootstrap refits (default 0: "
                        "the robust sandwich covariance); about 1 ms a refit")
    add_calibration_options(parser)
    parser.add_argument("--calibration", metavar="FILE.json",
                        help="a saved calibration (pilevision calibrate) for every image")


def frame_options_from_args(args: argparse.Namespace) -> dict:
    """The keyword arguments of ``analyze_image`` (all but the image).

    ``calibration`` is the Calibration loaded from ``--calibration`` (or None) and
    ``corners`` the ``--corners`` pairs (or None), so ``analyze_image(path, **options)``
    honours both. The batch layer takes these two out and calibrates once per input.

    Raises
    ------
    CalibrationError
        ``--calibration`` cannot be read.
    ValueError
        ``--calibration`` and ``--corners`` both given.
    """
    corners = getattr(args, "corners", None)
    path = getattr(args, "calibration", None)
    if path and corners:
        raise ValueError("--calibration and --corners: give one of them, not both")
    calibration = None
    if path:
        from ..calibrate.calibration import Calibration
        calibration = Calibration.from_json(path)
    return {
        "material": args.material,
        "gamma": args.gamma,
        "angle_deg": args.angle_deg,
        "model": args.model,
        "flank": args.flank,
        "funnel_outlet_cm": args.funnel_outlet_cm,
        "response": args.response,
        "cell_size_cm": tuple(args.cell_size_cm),
        "corners": [list(p) for p in corners] if corners else None,
        "calibration": calibration,
        # only when asked for: a run's recorded options (which --resume compares) stay
        # those of earlier versions otherwise
        **({"bootstrap": args.bootstrap} if getattr(args, "bootstrap", 0) else {}),
    }


def calibration_from_args(args: argparse.Namespace, image=None, *, source=None):
    """The calibration the options ask for.

    ``--calibration FILE`` if given, else ``--corners`` (with ``--cell-size``), else the
    cell found in ``image`` (with ``--cell-size`` and ``--response``), else None.

    Raises
    ------
    CalibrationError
        The file cannot be read, or the cell is not found in ``image``.
    ValueError
        Both ``--calibration`` and ``--corners``, or corners that are not a convex
        TL, TR, BR, BL quadrangle.
    """
    path = getattr(args, "calibration", None)
    corners = getattr(args, "corners", None)
    if path and corners:
        raise ValueError("--calibration and --corners: give one of them, not both")
    size = tuple(getattr(args, "cell_size_cm", (45.0, 22.0)))
    if path:
        from ..calibrate.calibration import Calibration
        return Calibration.from_json(path)
    image_size = None if image is None else (image.shape[1], image.shape[0])
    if corners:
        from ..calibrate.calibration import from_corners
        return from_corners(corners, size, image_size, source=source)
    if image is not None:
        from ..calibrate.calibration import find_cell
        return find_cell(image, cell_size_cm=size, source=source,
                         response=getattr(args, "response", "auto"))
    return None
