"""``pilevision calibrate IMAGE --out calib.json``: find (or take) the cell's corners."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from .._atomic import atomic_write_text
from ..errors import OutputExistsError, PilevisionError

log = logging.getLogger("pilevision")


def add_parser(sub) -> None:
    from .app import add_common
    from .common import add_calibration_options

    p = sub.add_parser(
        "calibrate", help="find the cell's inner corners and save the px -> cm calibration",
        description="Detect the four inner corners of the backlit cell (or take --corners), "
                    "save the calibration as JSON for `fit`/`batch --calibration`, and "
                    "optionally draw the found corners and cell outline on the image.")
    p.add_argument("image", metavar="IMAGE")
    p.add_argument("--out", required=True, metavar="CALIB.json", help="calibration file")
    p.add_argument("--plot", metavar="CHECK.png", help="the image with the found cell drawn")
    p.add_argument("--pick", action="store_true",
                   help="write --out as an HTML page (self-contained, no server) on which the "
                        "cell's corners (or a scale) are clicked by hand, with the 5 cm grid "
                        "and the traced surface drawn over the photo; it downloads the "
                        "calibration JSON for --calibration and gives the command line")
    p.add_argument("--board", type=_board_spec, metavar="chessboard:COLSxROWS:SQUARE_CM",
                   help="IMAGE shows a printed chessboard in the cell plane (inner corners as "
                        "OpenCV counts them, the square's side in cm, e.g. "
                        "chessboard:9x6:2.5): the homography and the lens distortion from it; "
                        "reuse the saved file with --calibration for the experiment's frames")
    p.add_argument("--board-origin", type=_origin, default=(0.0, 0.0), metavar="X,H",
                   help="where the board's bottom-left inner corner lies in the cell plane, "
                        "in cm from the inner left wall and the floor (default 0,0)")
    add_calibration_options(p)
    add_common(p)
    p.set_defaults(func=run)


def _pick(args, out: Path) -> int:
    """``--pick``: the page on which the corners are clicked, started from the cell found
    automatically (and its traced surface) when there is one."""
    from ..calibrate.pick import write_pick_page
    from ..errors import CalibrationError
    from ..io.images import read_image
    from .common import calibration_from_args

    if out.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"--pick writes an HTML page: give --out a .html name (got {out})")
    if out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists: use --force to overwrite")
    image = read_image(args.image)
    cal, surface = None, None
    try:
        cal = calibration_from_args(args, image, source=args.image)
    except (CalibrationError, ValueError) as exc:
        log.info("%s", exc)
    if cal is not None:
        try:
            from ..profile import extract_profile
            prof = extract_profile(image, cal, response=args.response, source=args.image)
            surface = np.c_[prof.u_px, prof.v_px]
        except PilevisionError as exc:
            log.info("%s", exc)
    w, h = args.cell_size_cm
    command = f"pilevision calibrate {args.image} --cell-size {w:g}x{h:g} --out calib.json"
    write_pick_page(image, out, cell_size_cm=args.cell_size_cm, source=args.image,
                    response=None, calibration=cal, surface_px=surface, command=command)
    if not args.quiet:
        print(f"{args.image}: wrote {out}" + (" (started from the cell found automatically)"
                                             if cal is not None else "")
              + ": open it in a browser, click the four inner corners, download the "
                "calibration and give it to fit or batch with --calibration")
    return 0


def _board_spec(text):
    import argparse

    from ..calibrate.board import parse_board_spec
    try:
        return parse_board_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _origin(text):
    import argparse

    try:
        x, h = (float(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give X,H in cm (e.g. 2.5,1)") from None
    if not (math.isfinite(x) and math.isfinite(h)):
        raise argparse.ArgumentTypeError(f"{text!r}: X and H must be finite numbers")
    return x, h


def draw_calibration(image, cal):
    """The image (RGB uint8) with the cell outline, corners and a 5 cm grid drawn on it."""
    import cv2

    img = np.asarray(image)
    if img.dtype == np.uint16:
        img = (img / 257).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = np.ascontiguousarray(img.copy())
    lw = max(1, int(round(img.shape[1] / 800)))
    W, C = cal.cell_w_cm, cal.cell_h_cm
    t = np.linspace(0.0, 1.0, 33)       # lines as polylines: a lens's distortion bends them

    def line(x, h, colour, width, closed=False):
        u, v = cal.cm_to_px(x, h)
        cv2.polylines(img, [np.round(np.c_[u, v] * 16).astype(np.int32)], closed, colour,
                      width, cv2.LINE_AA, 4)

    for x in np.arange(5.0, W, 5.0):
        line(np.full_like(t, x), t * C, (0, 160, 255), 1)
    for h in np.arange(5.0, C, 5.0):
        line(t * W, np.full_like(t, h), (0, 160, 255), 1)
    o = np.asarray(cal.outline_image_px)   # the four corners, or the bowed edges' points
    cv2.polylines(img, [np.round(o * 16).astype(np.int32)], True, (255, 40, 40), lw,
                  cv2.LINE_AA, 4)
    c = np.asarray(cal.corners_image_px)
    for (u, v), name in zip(c, ("TL", "TR", "BR", "BL")):
        cv2.circle(img, (int(round(u)), int(round(v))), 6 * lw, (255, 220, 0), lw)
        cv2.putText(img, name, (int(u) + 8 * lw, int(v) - 8 * lw), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5 * lw, (255, 220, 0), lw, cv2.LINE_AA)
    return img


def _outlet_words(cal) -> str:
    """What the calibration file says of the funnel's outlet, for the summary line."""
    o = cal.funnel_outlet
    if o is None:
        return ""
    if not math.isfinite(o[1]):
        return "funnel outlet not seen (H takes the top edge: give --funnel-outlet-cm); "
    return f"funnel outlet at {o[1]:.2f} +- {o[2]:.2f} cm; "


def run(args) -> int:
    from ..io.images import read_image
    from .common import IMAGE_SUFFIXES, calibration_from_args, check_suffix

    out = Path(args.out)
    if args.pick:
        return _pick(args, out)
    plot = Path(args.plot) if args.plot else None
    if plot is not None:
        check_suffix(plot, IMAGE_SUFFIXES)
    if not args.force:
        for p in (out, plot):
            if p is not None and p.exists():
                raise OutputExistsError(f"{p} exists: use --force to overwrite")
    if args.board is not None:
        from ..errors import ImageReadError
        try:
            image = read_image(args.image)
        except ImageReadError as exc:     # the board photo is what --board reads
            raise ValueError(f"--board: {exc}") from None
    else:
        image = read_image(args.image)
    if args.board is not None:
        if args.corners or getattr(args, "calibration", None):
            raise ValueError("--board and --corners: give one of them, not both")
        from ..calibrate.board import from_board
        cal = from_board(image, args.board, cell_size_cm=args.cell_size_cm,
                         origin_cm=args.board_origin, source=args.image)
    else:
        from ..pipeline import with_outlet
        cal = calibration_from_args(args, image, source=args.image)
        # the funnel's outlet looked for once, for every frame measured with the file
        cal = with_outlet(image, cal, response=getattr(args, "response", "auto"),
                          source=args.image)
    atomic_write_text(out, cal.to_json())
    if not args.quiet:
        print(f"{args.image}: cell found ({cal.method}); {cal.px_per_cm_x:.3f} px/cm along x,"
              f" {cal.px_per_cm_h:.3f} px/cm along h; "
              + (f"corner uncertainty {cal.uncertainty_cm * 10:.3f} mm; "
                 if math.isfinite(cal.uncertainty_cm) else "")
              + ("bottom corners hidden by the pile, inferred from the walls, the top edge "
                 "and the cell's size; " if any(cal.corners_inferred) else "")
              + _outlet_words(cal) + f"wrote {out}")
    if plot is not None:
        import cv2
        img = draw_calibration(image, cal)
        plot.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(plot), img[..., ::-1]):
            raise PilevisionError(f"cannot write {plot}")
    return 0
