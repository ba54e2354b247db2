"""Command-line options shared by the per-frame commands (``fit``, ``batch``).

``add_frame_options(parser)`` registers the fit options and the calibration options;
``frame_options_from_args(args)`` turns them into a
:class:`~pilevision.options.FrameOptions` (``calibration_file_from_args`` loads
``--calibration``); ``add_calibration_options`` /
``calibration_from_args(args, image)`` serve ``pilevision calibrate`` (a JSON file, four
clicked corners or the cell found in the image).
"""

from __future__ import annotations

import argparse
import math

__all__ = [
    "FLANKS",
    "add_calibration_options",
    "add_frame_options",
    "frame_options_from_args",
    "calibration_file_from_args",
    "calibration_from_args",
    "parse_cell_size",
    "parse_corners",
    "parse_rect",
    "parse_response",
]

from ..options import FLANKS

#: what ``--plot`` files may end with (matplotlib's writers; calibrate's drawing: OpenCV's)
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".tif", ".tiff", ".eps", ".webp")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")


#: advice in library messages that names a Python function, and what a command-line user
#: does instead
_CLI_ADVICE = (("give the corners with from_corners", "give the corners with --corners"),)


def cli_words(message: str) -> str:
    """``message`` with advice for Python callers (``from_corners``) put as the command
    line's flag (``--corners``)."""
    for python, flag in _CLI_ADVICE:
        message = message.replace(python, flag)
    return message


def check_suffix(path, allowed, option: str = "--plot") -> None:
    """Refuse an output name whose format is unknown before any work is done."""
    from pathlib import Path

    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"{option} {path}: the file name must end with one of "
                         f"{', '.join(allowed)} (it says which format to write)")


def _type_error(exc: ValueError) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(str(exc))


def parse_cell_size(text: str) -> tuple[float, float]:
    """``"45x22"`` -> ``(45.0, 22.0)`` (width x height, cm; positive and finite)."""
    from ..options import check_cell_size

    try:
        w, h = (float(v) for v in str(text).lower().replace("*", "x").split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"cell size must look like 45x22 (width x height in cm), got {text!r}") from None
    try:
        return check_cell_size((w, h), "cell size")
    except ValueError as exc:
        raise _type_error(exc) from None


def parse_corners(text: str) -> tuple[tuple[float, float], ...]:
    """``"x,y;x,y;x,y;x,y"`` (px, TL TR BR BL) -> four ``(u, v)`` pairs (finite, distinct,
    a convex quadrangle: :func:`pilevision.options.check_corners`)."""
    from ..options import check_corners

    try:
        pts = tuple(tuple(float(v) for v in p.split(",")) for p in str(text).split(";"))
        if len(pts) != 4 or any(len(p) != 2 for p in pts):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"corners must be four x,y pairs separated by ';' (TL;TR;BR;BL in px), "
            f"got {text!r}") from None
    try:
        return check_corners(pts, "corners")
    except ValueError as exc:
        raise _type_error(exc) from None


def parse_response(text: str) -> str | float:
    """``auto``, ``linear``, ``srgb``, ``bt709`` or a number (a power-law gamma such as
    2.2)."""
    from ..options import check_response

    try:
        return check_response(str(text).strip().lower(), "response")
    except ValueError as exc:
        raise _type_error(exc) from None


def _nonneg_int(text: str) -> int:
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    """A positive, finite number (``inf`` and ``nan`` refused)."""
    v = _finite(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return v


def _finite(text: str) -> float:
    """A finite number (``inf`` and ``nan`` refused)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def _nonneg(text: str) -> float:
    """A finite number >= 0."""
    v = _finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def _angle(text: str) -> float:
    """An angle of repose in degrees, in (0, 90)."""
    v = _finite(text)
    if not 0 < v < 90:
        raise argparse.ArgumentTypeError(f"must be an angle in (0, 90) degrees, got {text!r}")
    return v


def _pos_int(text: str) -> int:
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def _image_size(text: str) -> tuple[int, int]:
    """``"1920x1080"`` -> ``(1920, 1080)`` (px, both >= 1)."""
    try:
        w, h = (int(t) for t in str(text).lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"image size must look like 1920x1080 (width x height in px), got {text!r}"
        ) from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"image size must be at least 1x1 px, got {text!r}")
    return w, h


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def parse_rect(text: str) -> tuple[float, float, float, float]:
    """``"x0,y0,x1,y1"`` (px, two opposite corners) -> a rectangle to ignore
    (:func:`pilevision.profile.exclude.check_rects`)."""
    from ..profile.exclude import check_rects

    try:
        vals = tuple(float(v) for v in str(text).split(","))
        if len(vals) != 4:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be x0,y0,x1,y1 in px (two opposite corners of a rectangle to ignore), "
            f"got {text!r}") from None
    try:
        return check_rects([vals], "rectangle")[0]
    except ValueError as exc:
        raise _type_error(exc) from None


def _scale(text: str):
    from ..calibrate.scale import parse_scale
    try:
        return parse_scale(text)
    except ValueError as exc:
        raise _type_error(exc) from None


def _scale_calibration(args: argparse.Namespace, image=None, source=None):
    """``--scale``: the calibration from the scale and the floor line of ``image`` (else
    of the first frame of the inputs); None without the flag."""
    scale = getattr(args, "scale", None)
    if scale is None:
        return None
    if getattr(args, "calibration", None) or getattr(args, "corners", None):
        raise ValueError("--scale with --calibration or --corners: give one of them")
    from ..calibrate.scale import from_scale_points
    if image is None:
        from ..io.sources import iter_frames
        inputs = getattr(args, "images", None) or getattr(args, "inputs", None) or []
        item = next(iter(iter_frames(inputs, stop=1)), None)
        if item is None or item.image is None:
            raise ValueError("--scale: no frame to find the floor line in"
                             + (f" ({item.error})" if item is not None and item.error
                                else ""))
        image, source = item.image, item.source
    return from_scale_points(image, scale, cell_size_cm=tuple(args.cell_size_cm),
                             response=getattr(args, "response", "auto"),
                             source=None if source is None else str(source))


def add_calibration_options(parser: argparse.ArgumentParser) -> None:
    """Register ``--cell-size``, ``--corners``, ``--response``, ``--exclude`` and
    ``--mask`` (what finding the cell needs; ``pilevision calibrate`` uses only these)."""
    c = parser.add_argument_group("calibration")
    c.add_argument("--cell-size", type=parse_cell_size, default=(45.0, 22.0),
                   dest="cell_size_cm", metavar="WxH", help="inner cell size in cm (45x22)")
    c.add_argument("--corners", type=parse_corners, metavar='"x,y;x,y;x,y;x,y"',
                   help="inner cell corners in px, TL;TR;BR;BL (default: found)")
    c.add_argument("--scale", type=_scale, metavar='"x1,y1;x2,y2=CM"',
                   help="a camera square-on to the cell: two image points CM apart in the "
                        "cell plane give px/cm, the floor line found gives the level (the "
                        "first image's, for every image)")
    c.add_argument("--response", type=parse_response, default="auto",
                   metavar="{auto,linear,srgb,bt709,GAMMA}",
                   help="camera tone curve undone before edges are located; auto (the "
                        "default): srgb for 8-bit images and videos (ordinary cameras and "
                        "phones), linear for 16-bit ones (raw, scientific cameras); bt709 "
                        "for video that follows Rec. 709")
    c.add_argument("--exclude", type=parse_rect, action="append", default=None,
                   metavar="x0,y0,x1,y1",
                   help="a rectangle of the image (px) to ignore: a burned-in timestamp, "
                        "letterbox bands, a label, a ruler (repeat for several); the "
                        "columns it hides are dropped, never traced; calibrate saves it "
                        "with the calibration, for every frame")
    c.add_argument("--mask", metavar="FILE.png",
                   help="an image of the photo's size whose non-zero pixels are ignored, "
                        "as --exclude's rectangles are")


def add_frame_options(parser: argparse.ArgumentParser) -> None:
    """Register the per-frame fit options and the calibration options on ``parser``
    (the calibration options of :func:`add_calibration_options` plus ``--calibration``)."""
    from ..fit.names import MODEL_NAMES

    g = parser.add_argument_group("per-frame options (the same in fit and batch)")
    g.add_argument("--material", metavar="NAME",
                   help="material preset from the paper's Table 1 (angle, gamma ...)")
    # values are parsed here and checked by FrameOptions (one rule, one message each)
    g.add_argument("--gamma", type=float, metavar="PER_S",
                   help="exchange rate gamma in 1/s (overrides the material's)")
    g.add_argument("--angle", type=float, dest="angle_deg", metavar="DEG",
                   help="fix the repose angle in degrees (default: fitted)")
    g.add_argument("--model", choices=MODEL_NAMES, default=None,
                   help="surface-shape model (default: the material's, wedge for one "
                        "without a curved tail, else bcre)")
    g.add_argument("--flank", choices=FLANKS, default="away",
                   help="which flank to fit (relative to the pour point)")
    g.add_argument("--funnel-outlet-cm", type=float, dest="funnel_outlet_cm", metavar="Y",
                   help="height of the funnel outlet above the cell floor (cm), for H")
    g.add_argument("--lighting", choices=("back", "front", "auto"), default="back",
                   help="how the cell is lit: back (default: the pile dark against a lit "
                        "panel), front (lamps on the camera's side: the pile told from the "
                        "background behind it by its texture and contrast), auto (found "
                        "from the image; the flags say which)")
    g.add_argument("--bootstrap", type=_int, default=0, metavar="N",
                   help="uncertainties from N moving-block bootstrap refits (default 0: "
                        "the robust sandwich covariance); about 1 ms a refit")
    add_calibration_options(parser)
    parser.add_argument("--calibration", metavar="FILE.json",
                        help="a saved calibration (pilevision calibrate) for every image")


def frame_options_from_args(args: argparse.Namespace):
    """The :class:`~pilevision.options.FrameOptions` the per-frame flags ask for.

    Raises
    ------
    ValueError
        An invalid value (one line naming the flag), or ``--calibration`` and
        ``--corners`` both given.
    """
    from ..options import FrameOptions

    corners = getattr(args, "corners", None)
    if getattr(args, "calibration", None) and corners:
        raise ValueError("--calibration and --corners: give one of them, not both")
    return FrameOptions(
        material=args.material, gamma_per_s=args.gamma, angle_deg=args.angle_deg,
        model=args.model, flank=args.flank, funnel_outlet_cm=args.funnel_outlet_cm,
        response=args.response, cell_size_cm=tuple(args.cell_size_cm),
        corners=corners or None, bootstrap=getattr(args, "bootstrap", 0),
        lighting=getattr(args, "lighting", "back"),
        exclude=tuple(getattr(args, "exclude", None) or ()),
        mask=getattr(args, "mask", None))


def check_exclusions_fit(options, inputs) -> None:
    """``ValueError`` naming ``--exclude`` / ``--mask`` when they do not fit the first
    frame of ``inputs`` (a usage error before any work; the frames of a run share a size).
    Nothing is read without exclusions."""
    if not options.exclude and options.mask is None:
        return
    from ..io.sources import iter_frames
    from ..profile.exclude import check_fits

    for item in iter_frames(inputs, stop=1):
        if item.image is not None:
            check_fits(item.image.shape, options.exclude, options.mask_array())
            return


def calibration_file_from_args(args: argparse.Namespace):
    """The Calibration saved in ``--calibration FILE``, or made from ``--scale`` and the
    first frame's floor line (None without either flag).

    Raises
    ------
    CalibrationError
        The file cannot be read.
    """
    path = getattr(args, "calibration", None)
    if getattr(args, "scale", None) is not None:
        return _scale_calibration(args)
    if not path:
        return None
    cal = _read_calibration(path)
    _check_calibration_size(cal, path, args)
    return cal


def _read_calibration(path):
    """The Calibration in ``path``; a file that cannot be read is a usage error
    (``ValueError`` naming ``--calibration``)."""
    from ..calibrate.calibration import Calibration
    from ..errors import CalibrationError
    try:
        return Calibration.from_json(path)
    except CalibrationError as exc:
        raise ValueError(f"--calibration: {exc} (make one with pilevision calibrate "
                         f"IMAGE --out FILE.json)") from None


def _check_calibration_size(cal, path, args) -> None:
    """``ValueError`` naming ``--calibration`` when the first input's frames are not of the
    size the calibration was made for."""
    if cal.image_size is None:
        return
    inputs = getattr(args, "images", None) or getattr(args, "inputs", None) or []
    from ..io.sources import iter_frames
    try:
        item = next(iter(iter_frames(inputs[:1], stop=1)), None)
    except Exception:       # an input that cannot be read: the run says so, frame by frame
        return
    if item is None or item.image is None:
        return
    h, w = item.image.shape[:2]
    if (w, h) != tuple(cal.image_size):
        cw, ch = cal.image_size
        raise ValueError(f"--calibration {path}: made for {cw}x{ch} px images, but "
                         f"{inputs[0]} is {w}x{h} px: calibrate on a frame of this camera "
                         "set-up (pilevision calibrate FRAME --out calib.json)")


def calibration_from_args(args: argparse.Namespace, image=None, *, source=None):
    """The calibration the options ask for.

    ``--scale`` (with the floor line of ``image``) if given, else ``--calibration FILE``,
    else ``--corners`` (with ``--cell-size``), else the cell found in ``image`` (with
    ``--cell-size`` and ``--response``), else None.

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
    rects, ignored = _exclusions_from_args(args, image)
    if getattr(args, "scale", None) is not None and image is not None:
        return _with_exclusions(_scale_calibration(args, image, source), rects)
    if path:
        return _with_exclusions(_read_calibration(path), rects)
    image_size = None if image is None else (image.shape[1], image.shape[0])
    if corners:
        from ..calibrate.calibration import from_corners
        return _with_exclusions(from_corners(corners, size, image_size, source=source),
                                rects)
    if image is not None:
        from ..calibrate.calibration import find_cell
        from ..errors import CalibrationError
        from ..profile.exclude import fill_columns
        seen = image if ignored is None else fill_columns(image, ignored)
        try:
            cal = find_cell(seen, cell_size_cm=size, source=source,
                            response=getattr(args, "response", "auto"))
        except CalibrationError as exc:
            raise CalibrationError(cli_words(str(exc))) from None
        return _with_exclusions(cal, rects)
    return None


def _exclusions_from_args(args, image):
    """The rectangles ``--exclude`` and ``--mask`` (as rectangles,
    :func:`pilevision.profile.exclude.mask_to_rects`) give, and the ignored pixels of
    ``image`` (None: none, or no image); ``ValueError`` naming the option for one that
    does not fit the image."""
    from ..profile import exclude as _ex

    rects = tuple(getattr(args, "exclude", None) or ())
    mask_path = getattr(args, "mask", None)
    mask = _ex.read_mask(mask_path, "--mask") if mask_path else None
    if image is None:
        return rects + (_ex.mask_to_rects(mask) if mask is not None else ()), None
    _ex.check_fits(image.shape, rects, mask)
    ignored = _ex.ignore_mask(image.shape, rects, mask)
    return rects + (_ex.mask_to_rects(mask) if mask is not None else ()), ignored


def _with_exclusions(cal, rects):
    """``cal`` carrying ``rects`` besides its own exclusions (the frames measured with it
    ignore them)."""
    if not rects:
        return cal
    import dataclasses
    return dataclasses.replace(cal, exclusions=tuple(cal.exclusions) + tuple(rects),
                               H_cm2px=cal.H_cm2px)
