"""One photograph in, the fitted physics out: the pure per-frame function.

:func:`analyze_image` runs calibrate -> profile (segment inside) -> fit on one image and
returns a :class:`FrameResult`. It never raises for problems of the data (unreadable file,
no cell, no pile, fit failed): those give a result with ``status="failed"`` and a one-line
``message`` that names the source. Invalid *arguments* (an unknown model, a negative
gamma) raise ``ValueError`` up front. The batch layer calls it once per frame.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import PilevisionError
from .fit.materials import get_material
from .flags import codes, flag
from .io import response as _response
from .options import FrameOptions
from .tables import FLAG_SEPARATOR, FRAME_COLUMNS, STATUS_FAILED, STATUS_OK

__all__ = ["FrameOptions", "FrameResult", "analyze_image", "analyze_frame_row", "check_options",
           "frame_options", "with_outlet", "calibrate_frame", "ROW_COLUMNS"]

#: the columns of :meth:`FrameResult.to_row` (the batch layer adds source, frame, time_s and
#: the across-frame u_cm_s, u_over_v)
ROW_COLUMNS = tuple(c for c in FRAME_COLUMNS
                    if c not in ("source", "frame", "time_s", "u_cm_s", "u_over_v"))

_NAN = math.nan
#: a calibration whose corners are less certain than this (px) is flagged on each frame
CALIBRATION_UNCERTAIN_PX = 0.25


@dataclass(frozen=True)
class FrameResult:
    """Everything pilevision found in one image.

    Attributes
    ----------
    source : str
        File name or ``"<array>"``.
    status : {"ok", "failed"}
    message : str
        Empty when ok; else one line naming the source and what went wrong.
    calibration, profile, fit
        The stage results (None where the stage was not reached).
    H_cm : float
        Funnel drop height: outlet height above the floor minus h_m (cm).
    funnel_outlet_cm : float
        Outlet height used for H (cm).
    funnel_outlet_assumed : bool
        True when the outlet was taken at the cell's top edge (none given, none seen).
    h_m_err_cm, H_err_cm : float
        1-sigma of h_m and H from the calibration (the corners' errors, inferred corners'
        included, and the edge tracer's systematic), the measured outlet's own error
        (:func:`pilevision.calibrate.funnel.height_errors`) and the surface's own
        (``Profile.h_m_err_cm``: the apex read off the flanks); an outlet given or assumed
        counts as exact.
    gamma_per_s : float
        gamma used for v (NaN when unknown: then v is NaN, a and the tail length are not).
    material : str or None
    model : str
    options : dict
        The options of the call, for provenance.
    timings_s : dict
        Wall time per stage (s).
    flags : tuple of str
        Warnings from every stage (profile flags, fit flags).
    """

    source: str
    status: str
    message: str
    calibration: object = None
    profile: object = None
    fit: object = None
    H_cm: float = _NAN
    funnel_outlet_cm: float = _NAN
    funnel_outlet_assumed: bool = True
    h_m_err_cm: float = _NAN
    H_err_cm: float = _NAN
    gamma_per_s: float = _NAN
    material: str | None = None
    model: str = "bcre"
    options: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)
    flags: tuple = ()

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    def to_row(self) -> dict:
        """The frames-table columns :data:`ROW_COLUMNS` (NaN where not available)."""
        row = {c: _NAN for c in ROW_COLUMNS}
        row["status"] = self.status
        row["error"] = self.message if self.status != STATUS_OK else ""
        row["flags"] = FLAG_SEPARATOR.join(self.flags)
        row["flag_codes"] = " ".join(codes(self.flags))
        row["H_cm"] = self.H_cm
        row["h_m_err_cm"] = float(self.h_m_err_cm)
        row["H_err_cm"] = float(self.H_err_cm)
        row["gamma_per_s"] = float(self.gamma_per_s)
        if self.calibration is not None:
            row["px_per_cm"] = float(self.calibration.px_per_cm)
        if self.profile is not None:
            row["h_m_cm"] = float(self.profile.h_m_cm)
            row["x_peak_cm"] = float(self.profile.x_peak_cm)
        f = self.fit
        if f is not None:
            for c in ("angle_deg", "angle_err_deg", "tail_length_cm", "tail_length_err_cm",
                      "a_cm", "v_cm_s", "v_err_cm_s", "rms_residual_cm", "wedge_angle_deg",
                      "wedge_angle_err_deg"):
                row[c] = float(getattr(f, c))
            row["x_p_fit_cm"] = float(f.x_p_cm)
            row["direction"] = int(f.direction)
            row["n_points"] = int(f.n_points)
            row["has_tail"] = bool(f.has_tail) if f.success else _NAN
        return row

    def summary(self) -> dict:
        """JSON-ready dict: the row, the fit summary and provenance."""
        d = {"source": self.source, **self.to_row(), "message": self.message,
             "model": self.model, "material": self.material,
             "gamma_per_s": self.gamma_per_s, "funnel_outlet_cm": self.funnel_outlet_cm,
             "funnel_outlet_assumed": self.funnel_outlet_assumed,
             "flags": list(self.flags), "flag_codes": list(codes(self.flags)),
             "timings_s": self.timings_s,
             "options": self.options, "pilevision_version": __version__}
        d.pop("error", None)
        if self.fit is not None:
            d["fit"] = self.fit.summary()
        if self.calibration is not None:
            d["calibration"] = self.calibration.to_dict()
        return d


def check_options(**options) -> None:
    """Raise ``ValueError`` naming the option for options :func:`analyze_image` refuses
    (:class:`~pilevision.options.FrameOptions` does the checking; keywords that are not
    options, such as ``calibration``, are ignored)."""
    _known_options(options)


def _known_options(options: dict) -> FrameOptions:
    """The :class:`FrameOptions` of the keywords in ``options`` that are its fields."""
    known = {f.name for f in fields(FrameOptions)}
    return FrameOptions(**{k: v for k, v in options.items() if k in known})


def frame_options(options: FrameOptions | None = None, **kw) -> FrameOptions:
    """``options`` with the keyword options ``kw`` applied (``FrameOptions(**kw)`` when
    ``options`` is None); ``ValueError`` for an invalid value, ``TypeError`` for an unknown
    keyword."""
    if options is None:
        return FrameOptions(**kw)
    if not isinstance(options, FrameOptions):
        raise TypeError(f"options must be a FrameOptions, got {type(options).__name__}")
    return options.replace(**kw) if kw else options


def analyze_image(image_or_path, options: FrameOptions | None = None, *, calibration=None,
                  u_cm_s=0.0, source=None, **kw) -> FrameResult:
    """Calibrate, extract the surface profile and fit one image of a pile.

    Parameters
    ----------
    image_or_path : ndarray or str or Path
        The image (grey or RGB; uint8, uint16 or float) or its file.
    options : FrameOptions, optional
        The per-frame options; the keywords below (``**kw``, the fields of
        :class:`~pilevision.options.FrameOptions`) make one, or change the given one:
        ``analyze_image(img, material="sand", gamma_per_s=20)``.
    calibration : Calibration, optional
        Reuse a calibration (one serves every frame of a video); else ``corners`` are used,
        else the cell is found automatically.
    u_cm_s : float
        Front velocity for the "bcre-growth" model: v = gamma a + u. (The batch layer fits
        with u = 0, measures u across frames and then adds it to v.)
    source : str, optional
        Name for messages (default: the path, or "<array>").
    material : str, optional
        A preset of :mod:`pilevision.fit.materials`: its angle of repose is the starting value
        of the fit (not a truth), its gamma is used unless ``gamma`` is given.
    gamma : float, optional
        gamma (1/s) for v = a gamma. Unknown gamma: v is NaN with a reason.
    angle_deg : float, optional
        Fix the angle of repose (the paper's procedure); fitted when None.
    model : {"wedge", "alonso-herrmann", "bcre", "bcre-growth"}, optional
        Default: the material's natural model ("wedge" for a preset without a curved tail,
        such as spherical glass beads; "bcre" otherwise), "bcre" without a material.
    flank : {"away", "toward", "both"}
        Which flank to fit: "away" runs towards the farther wall (away from the pour
        point, which is near the other wall), "toward" towards the nearer one.
    funnel_outlet_cm : float, optional
        Height of the funnel outlet above the floor (cm), for H = outlet - h_m; default
        found in the image (:func:`pilevision.calibrate.funnel.find_outlet`, flag
        ``outlet_measured``; the calibration's ``funnel_outlet`` when it was looked for
        once, :func:`with_outlet`), else the cell's top edge (``funnel_outlet_assumed``,
        flag ``outlet_assumed``).
    response : {"auto", "linear", "srgb", "bt709"} or float
        The camera's tone curve, undone before edges are located. Most 8-bit JPEGs and
        videos from cameras and phones are "srgb" (video that follows Rec. 709: "bt709");
        raw/linear 16-bit data is "linear". "auto" (default): "srgb" for 8-bit images,
        "linear" for 16-bit and float ones; ``options["response"]`` says which was used.
    cell_size_cm : (float, float)
        Inner width and height of the cell (cm).
    corners : array (4, 2), optional
        Inner corners in px (TL, TR, BR, BL) instead of automatic detection.
    bootstrap : int
        Moving-block bootstrap refits for the uncertainties (0, default: the robust
        sandwich covariance); the same resamples every run (seed 0).
    lighting : {"back", "front", "auto"}
        How the cell is lit (:class:`~pilevision.options.FrameOptions`).
    exclude : sequence of (x0, y0, x1, y1)
        Rectangles (px) to ignore, besides the calibration's ``exclusions``: the columns
        they hide are dropped (flag ``excluded``), never traced.
    mask : ndarray or str, optional
        A mask of the image's size (or its file), non-zero = ignored.

    Returns
    -------
    FrameResult

    Raises
    ------
    ValueError
        An invalid option (named), before any work; an exclusion outside the image or a
        mask of another size (named), once the image is read.
    """
    opts = frame_options(options, **kw)
    material, gamma, angle_deg = opts.material, opts.gamma_per_s, opts.angle_deg
    model, flank, funnel_outlet_cm = opts.model, opts.flank, opts.funnel_outlet_cm
    response, cell_size_cm, corners = opts.response, opts.cell_size_cm, opts.corners
    bootstrap = opts.bootstrap
    if model is None:  # the material's natural model (unknown name: ValueError)
        model = get_material(material).model if material is not None else "bcre"
    if isinstance(image_or_path, (str, Path)):
        name = source or str(image_or_path)
    else:
        name = source or "<array>"
    record = {"material": material, "gamma_per_s": gamma, "angle_deg": angle_deg, "model": model,
              "flank": flank, "funnel_outlet_cm": funnel_outlet_cm,
              "response": response, "cell_size_cm": list(cell_size_cm),
              "corners": None if corners is None else np.asarray(corners).tolist(),
              "u_cm_s": u_cm_s, "bootstrap": bootstrap}
    if opts.exclude:
        record["exclude"] = [list(r) for r in opts.exclude]
    if opts.mask is not None:
        record["mask"] = opts.mask if isinstance(opts.mask, str) else "<array>"
    timings: dict[str, float] = {}
    partial = dict(source=name, model=model, material=material, options=record,
                   timings_s=timings)

    def failed(stage, exc, **kw):
        msg = str(exc)
        if name not in msg:
            msg = f"{name}: {msg}"
        return FrameResult(status=STATUS_FAILED, message=f"{stage}: {msg}", **partial, **kw)

    angle_guess, gamma_used = _material_start(material, gamma)
    partial["gamma_per_s"] = gamma_used

    t0 = time.perf_counter()
    try:
        image = _read(image_or_path, name)
    except PilevisionError as exc:
        return failed("read", exc)
    timings["decode"] = time.perf_counter() - t0
    response = record["response"] = _response.resolve(response, image)
    ignored = _ignored(image.shape, opts)     # ValueError naming --exclude / --mask

    t0 = time.perf_counter()
    try:
        calibration, cal_flags = _calibrate(image, calibration, corners, cell_size_cm,
                                            response, name, ignored)
    except (PilevisionError, ValueError) as exc:
        return failed("calibrate", exc)
    timings["calibrate"] = time.perf_counter() - t0
    partial["calibration"] = calibration
    partial["flags"] = tuple(cal_flags)

    outlet = funnel_outlet_cm
    partial["funnel_outlet_assumed"] = outlet is None
    outlet = float(calibration.cell_h_cm if outlet is None else outlet)
    partial["funnel_outlet_cm"] = outlet

    # --- profile (segmentation inside)
    t0 = time.perf_counter()
    from .profile.surface import extract_profile
    segs = []
    try:
        profile = extract_profile(image, calibration, response=response, source=name,
                                  lighting=opts.lighting, ignore=ignored,
                                  segmentation_out=segs)
    except PilevisionError as exc:
        return failed("profile", f"{exc} (tried {_tried(opts.lighting, None)}): "
                                 f"{_what_to_give(opts.lighting, None)}")
    timings["profile"] = time.perf_counter() - t0
    partial["profile"] = profile
    if not (math.isfinite(float(profile.h_m_cm)) and np.any(profile.valid)):
        return failed("profile", _no_pile_message(profile, segs[0] if segs else None,
                                                  opts.lighting))
    flags = (cal_flags + list(getattr(profile, "flags", ()))
             + _calibration_flags(calibration, cell_size_cm))
    _outlet(image, calibration, profile, funnel_outlet_cm, response, partial, flags)

    # --- fit
    t0 = time.perf_counter()
    from .fit.flank import fit_profile
    fit = fit_profile(profile, flank=flank, model=model,
                      gamma_per_s=None if math.isnan(gamma_used) else gamma_used,
                      angle_deg=angle_deg, angle_guess_deg=angle_guess, u_cm_s=u_cm_s,
                      bootstrap=bootstrap)
    timings["fit"] = time.perf_counter() - t0
    flags += [f for f in fit.flags if f not in flags]
    partial["flags"] = tuple(flags)
    if not fit.success:
        return FrameResult(status=STATUS_FAILED, message=f"fit: {name}: {fit.message}",
                           fit=fit, **partial)
    return FrameResult(status=STATUS_OK, message="", fit=fit, **partial)


def _outlet(image, calibration, profile, given_cm, response, partial, flags) -> None:
    """H and the errors of h_m and H into ``partial``: the outlet given, else found in the
    image (:func:`pilevision.calibrate.funnel.outlet_flag`, its flag into ``flags``),
    else the cell's top edge."""
    from .calibrate.funnel import height_errors, outlet_flag

    found = None
    outlet = partial["funnel_outlet_cm"]
    if given_cm is None:
        outlet, seen, text, found = outlet_flag(image, calibration, float(profile.h_m_cm),
                                                response)
        partial["funnel_outlet_assumed"] = not seen
        partial["funnel_outlet_cm"] = outlet
        flags.append(text)
    partial["H_cm"] = outlet - float(profile.h_m_cm)
    h_err, H_err = height_errors(calibration, float(profile.x_peak_cm),
                                 float(profile.h_m_cm), found)
    # the surface's own share (the apex read off rough flanks), which H shares with h_m
    own = float(getattr(profile, "h_m_err_cm", math.nan))
    if math.isfinite(own):
        h_err, H_err = math.hypot(h_err, own), math.hypot(H_err, own)
    partial["h_m_err_cm"], partial["H_err_cm"] = h_err, H_err


def with_outlet(image, calibration, *, response="auto", lighting="auto", ignore=None,
                source=None):
    """``calibration`` with the funnel's outlet looked for once in ``image``
    (``Calibration.funnel_outlet``, which every frame it serves then reuses: the search
    costs 17 ms of a 1080p frame): above the pile's peak, found by extracting the
    profile. Unchanged when no pile is measured in ``image`` (each frame then looks).

    Parameters
    ----------
    image : ndarray
        A frame the calibration fits (a source's first, or the calibration's own image).
    calibration : Calibration
    response, lighting, ignore, source
        As :func:`analyze_image` (``ignore``: a boolean mask of the pixels to ignore).
    """
    from .calibrate.funnel import find_outlet, outlet_tuple
    from .profile.surface import extract_profile

    image = np.asarray(image)
    response = _response.resolve(response, image)
    try:
        profile = extract_profile(image, calibration, response=response,
                                  source=source or "<array>", lighting=lighting,
                                  ignore=ignore)
    except PilevisionError:
        return calibration
    h_m = float(profile.h_m_cm)
    if not (math.isfinite(h_m) and np.any(profile.valid)):
        return calibration
    try:
        found = find_outlet(image, calibration, h_m, response=response)
    except ValueError:
        found = None
    return dataclasses.replace(calibration, H_cm2px=calibration.H_cm2px,
                               funnel_outlet=outlet_tuple(found))


def outlet_once(image, calibration, *, options: dict, source=None):
    """:func:`with_outlet` with a batch's frame options (``options``: the fields of
    :class:`FrameOptions`: the response, the lighting and the pixels to ignore, as the
    frames are measured): the funnel's outlet looked for on a source's first frame, for a
    calibration given without one."""
    image = np.asarray(image)
    opts = _known_options(options)
    return with_outlet(image, calibration, response=opts.response, lighting=opts.lighting,
                       ignore=_ignored(image.shape, opts), source=source)


def calibrate_frame(image, *, cell_size_cm=(45.0, 22.0), response="auto", lighting="auto",
                    funnel_outlet_cm=None, source=None, **_):
    """The calibration a batch finds on a source's first frame: the cell
    (:func:`pilevision.calibrate.detect.find_cell`) and, unless ``funnel_outlet_cm`` is
    given, the funnel's outlet (:func:`with_outlet`), for all the source's frames.
    Other keywords (the rest of the frame options) are ignored."""
    from .calibrate.detect import find_cell

    cal = find_cell(image, cell_size_cm=cell_size_cm, source=source, response=response)
    if funnel_outlet_cm is None:
        cal = with_outlet(image, cal, response=response, lighting=lighting, source=source)
    return cal


def _material_start(material, gamma) -> tuple[float | None, float]:
    """The fit's starting angle (the material's, else None) and the gamma v = a gamma is
    computed with (the given one, else the material's, else NaN)."""
    angle_guess, gamma_used = None, gamma
    if material is not None:
        mat = get_material(material)  # unknown name: ValueError listing the presets
        angle_guess = mat.angle_deg
        if gamma_used is None and math.isfinite(mat.gamma_per_s):
            gamma_used = mat.gamma_per_s
    return angle_guess, (_NAN if gamma_used is None else float(gamma_used))


def _read(image_or_path, name: str) -> np.ndarray:
    """The image from its file, or the array checked against the pipeline's contract."""
    if isinstance(image_or_path, (str, Path)):
        from .io.images import read_image
        return read_image(image_or_path)
    from .io.images import check_array
    return check_array(image_or_path, name)


def _ignored(shape, opts: FrameOptions):
    """The pixels ``opts`` ignores (``exclude`` and ``mask``) in an image of ``shape``
    (None: none); ``ValueError`` naming the option for a rectangle outside the image or a
    mask of another size."""
    if not opts.exclude and opts.mask is None:
        return None
    from .profile.exclude import check_fits, ignore_mask

    mask = opts.mask_array()
    check_fits(shape, opts.exclude, mask)
    return ignore_mask(shape, opts.exclude, mask)


#: what a frame in which no pile was told from its background may need
_GIVE = ("give --lighting {other} if the cell is lit from {side}, --exclude x0,y0,x1,y1 "
         "(or --mask) over what covers the cell (a timestamp, letterbox bands, a label), "
         "or its corners by hand (pilevision calibrate IMAGE --pick)")


def _tried(lighting: str, seg) -> str:
    used = getattr(seg, "lighting", None) or lighting
    return f"lighting {used}" + (" (chosen by auto)" if lighting == "auto" else "")


def _what_to_give(lighting: str, seg) -> str:
    """What to give after a profile-stage failure, for the lighting tried."""
    used = getattr(seg, "lighting", None) or lighting
    other, side = (("back", "behind (a lit panel)") if used == "front"
                   else ("front", "the camera's side"))
    return _GIVE.format(other=other, side=side)


def _no_pile_message(profile, seg, lighting: str) -> str:
    """One line: no pile told from its background, what was tried (the lighting, the
    contrast found in the cell), what the profile found and what to give."""
    found = "; ".join(f for f in profile.flags if getattr(f, "code", "") != "lighting_front")
    tried = _tried(lighting, seg)
    if seg is not None:
        vals = np.asarray(seg.normalised, float)[np.asarray(seg.interior, bool)]
        vals = vals[np.isfinite(vals)]
        if vals.size:
            lo, hi = np.percentile(vals, [5, 95])
            c = (hi - lo) / hi if hi > 0 else 0.0
            tried += f", contrast in the cell {100 * c:.0f} % (5th to 95th percentile)"
    return (f"no pile told from its background (tried {tried}; "
            f"{found or 'no surface point measured'}): {_what_to_give(lighting, seg)}")


def _calibrate(image, calibration, corners, cell_size_cm, response, name, ignored=None):
    """The frame's calibration (the given one checked against the image, else from
    ``corners``, else the cell found, the ignored pixels filled in first) and the flags
    it raises here."""
    from .calibrate import calibration as _cal

    flags = []
    if calibration is None:
        if corners is not None:
            calibration = _cal.from_corners(np.asarray(corners, float), cell_size_cm,
                                            image_size=(image.shape[1], image.shape[0]))
        else:
            seen = image
            if ignored is not None:
                from .profile.exclude import fill_columns
                seen = fill_columns(image, ignored)
            calibration = _cal.find_cell(seen, cell_size_cm=cell_size_cm, source=name,
                                         response=response)
    else:
        calibration.check_image(image.shape, source=name)
        cal_resp = getattr(calibration, "response", None)
        if cal_resp is not None and str(cal_resp) != str(response):
            flags.append(flag("response_mismatch", cal=cal_resp, frame=response))
    return calibration, flags


def _calibration_flags(calibration, cell_size_cm) -> list:
    """What the calibration says of the frame's set-up: the cell's orientation, the lens,
    the corners' uncertainty (:mod:`pilevision.flags`, stage calibrate)."""
    from .calibrate import calibration as _cal

    flags = []
    w_given, h_given = (float(v) for v in cell_size_cm)
    if w_given > h_given and calibration.cell_h_cm > calibration.cell_w_cm:
        # "longer" sizing put the given width on the image's vertical sides
        flags.append(flag("cell_taller_than_wide", w=h_given, h=w_given))
    bow = float(getattr(calibration, "bow_px", math.nan))
    k1 = float(getattr(calibration, "k1", 0.0))
    if k1:
        flags.append(flag("lens_corrected", bow=bow, k1=k1))
        lo, hi = _cal.K1_TESTED
        if not lo <= k1 <= hi:
            flags.append(flag("lens_strong", k1=k1, lo=lo, hi=hi))
        bow = float(getattr(calibration, "bow_after_px", math.nan))
    if bow > _cal.BOW_FLAG_PX:
        flags.append(flag("edges_bow", bow=bow))
    unc_px = float(getattr(calibration, "uncertainty_cm", math.nan)) * calibration.px_per_cm
    if unc_px > CALIBRATION_UNCERTAIN_PX:
        # (its effect on the heights is in the fit's errors; this says where they come from)
        flags.append(flag("calibration_uncertain", px=unc_px))
    inferred = [n for n, i in zip(("TL", "TR", "BR", "BL"),
                                  getattr(calibration, "corners_inferred", ())) if i]
    if inferred:
        err = np.asarray(calibration.corners_err_px)[[n in inferred for n in
                                                     ("TL", "TR", "BR", "BL")]]
        flags.append(flag("corner_inferred", which=" and ".join(inferred),
                          px=float(np.hypot(err[:, 0], err[:, 1]).max())))
    return flags


def analyze_frame_row(image, calibration=None, *, n_profile_points: int = 200,
                      **options) -> dict:
    """The batch layer's per-frame function: ``{"row": dict, "profile": ndarray | None}``.

    ``options``: those of :func:`analyze_image` (a ``FrameOptions`` as ``options=``, or its
    fields as keywords, which is how the batch layer passes them).

    ``row`` has :data:`ROW_COLUMNS`; ``profile`` is ``(n, 3)`` of x_cm, h_cm and the fitted
    h at x (decimated to about ``n_profile_points``; the batch layer keeps 200 of more),
    for the report's figures, rounded to
    1e-6 cm (10 nm, where a 1080p pixel is about 0.4 mm): profiles.csv then holds six
    decimals that read back exactly, written in a few hundredths of a millisecond instead
    of the ~0.8 ms of 17-digit text.
    """
    res = analyze_image(image, calibration=calibration, **options)
    prof = None
    if res.profile is not None:
        h = np.asarray(res.profile.h_cm, float)
        keep = np.flatnonzero(np.isfinite(h))
        if keep.size:
            step = max(1, keep.size // n_profile_points)
            keep = keep[::step]
            prof = np.full((keep.size, 3), np.nan)
            x = prof[:, 0] = np.asarray(res.profile.x_cm, float)[keep]
            prof[:, 1] = h[keep]
            fit = res.fit
            if fit is not None and fit.success:
                # the fitted curve only on the fitted flank's side of the peak (both
                # sides for flank="both")
                if fit.flank == "both":
                    prof[:, 2] = fit.h_fit(x)
                else:
                    d = int(getattr(fit, "direction", res.profile.away))
                    side = d * (x - fit.x_p_cm) >= 0
                    prof[side, 2] = fit.h_fit(x[side])
            np.round(prof, 6, out=prof)
    return {"row": res.to_row(), "profile": prof}
