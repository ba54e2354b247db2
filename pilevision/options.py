"""The per-frame options: one frozen, validated object from the command line to the fit.

:class:`FrameOptions` holds what ``pilevision fit`` and ``pilevision batch`` ask of every
frame (material, model, flank, gamma, fixed angle, bootstrap, camera response, funnel
outlet, cell size, clicked corners, lighting, regions to ignore). It is validated once,
when made: an invalid value raises ``ValueError`` with one line that names the option as
the command line spells it (``--gamma``), and the keyword as Python spells it where the
two differ. ``to_dict`` / ``from_dict`` give the JSON form that ``run.json`` records and
``--resume`` compares.

The checks of cell sizes, corners and responses are also used on their own by the
command-line parsers (:func:`check_cell_size`, :func:`check_corners`,
:func:`check_response`), so each rule is written once.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace

__all__ = ["FrameOptions", "FLANKS", "LIGHTINGS", "check_cell_size", "check_corners",
           "check_response"]

FLANKS = ("away", "toward", "both")

#: the command-line flag of each field (the message names both where they differ)
_FLAGS = {"material": "--material", "gamma_per_s": "--gamma", "angle_deg": "--angle",
          "model": "--model", "flank": "--flank", "funnel_outlet_cm": "--funnel-outlet-cm",
          "response": "--response", "cell_size_cm": "--cell-size", "corners": "--corners",
          "bootstrap": "--bootstrap", "lighting": "--lighting", "exclude": "--exclude",
          "mask": "--mask"}


#: fields that :meth:`FrameOptions.to_dict` writes only when they differ from this value
_WHEN_SET = {"corners": None, "bootstrap": 0, "lighting": "back", "exclude": [],
             "mask": None}

LIGHTINGS = ("back", "front", "auto")


def _name(field_name: str) -> str:
    flag = _FLAGS[field_name]
    return flag if flag.lstrip("-") == field_name else f"{flag} ({field_name})"


def _is_number(v) -> bool:
    if isinstance(v, bool):
        return False
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def _positive_finite(v) -> bool:
    return _is_number(v) and math.isfinite(float(v)) and float(v) > 0


def check_response(response, option: str = "--response"):
    """``response`` as the analysis takes it (``"auto"``, a named curve or a positive,
    finite gamma); ``ValueError`` naming ``option`` otherwise."""
    from .io import response as _response

    try:
        checked = _response.check(response)
    except ValueError as exc:
        raise ValueError(f"{option}: {exc}") from None
    if not isinstance(checked, str) and not math.isfinite(checked):
        raise ValueError(f"{option} must be auto, linear, srgb, bt709 or a positive finite "
                         f"gamma such as 2.2 (got {response!r})")
    return checked


def check_cell_size(size, option: str = "--cell-size") -> tuple[float, float]:
    """``(width, height)`` in cm as two positive finite floats; ``ValueError`` otherwise."""
    try:
        w, h = (float(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"{option} must be a width and a height in cm such as 45x22 "
                         f"(got {size!r})") from None
    if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
        raise ValueError(f"{option} must be a positive finite width and height in cm such "
                         f"as 45x22 (got {w:g}x{h:g})")
    return w, h


def check_corners(corners, option: str = "--corners") -> tuple[tuple[float, float], ...]:
    """Four finite ``(u, v)`` pixel corners, TL, TR, BR, BL, that make a convex quadrangle
    (no two in one place, the sides not crossing); ``ValueError`` otherwise.

    Either turning sense is taken (a mirrored image lists them the other way round); a
    bow-tie (two corners swapped) or a dent is refused, as no cell looks like that.
    """
    try:
        pts = tuple((float(u), float(v)) for u, v in corners)
    except (TypeError, ValueError):
        raise ValueError(f"{option} must be four x,y pairs (TL;TR;BR;BL in px), got "
                         f"{corners!r}") from None
    if len(pts) != 4:
        raise ValueError(f"{option} must be four x,y pairs (TL;TR;BR;BL in px), got "
                         f"{len(pts)}")
    text = ";".join(f"{u:g},{v:g}" for u, v in pts)
    if not all(math.isfinite(c) for p in pts for c in p):
        raise ValueError(f"{option} must be finite pixel positions (got {text})")
    for i in range(4):
        for j in range(i + 1, 4):
            if math.dist(pts[i], pts[j]) < 1.0:
                raise ValueError(f"{option}: corners {i + 1} and {j + 1} are less than 1 px "
                                 f"apart (got {text}); give the cell's four distinct "
                                 "corners TL;TR;BR;BL")
    turns = []
    for i in range(4):
        (ax, ay), (bx, by), (cx, cy) = pts[i], pts[(i + 1) % 4], pts[(i + 2) % 4]
        turns.append((bx - ax) * (cy - by) - (by - ay) * (cx - bx))
    if not (all(t > 0 for t in turns) or all(t < 0 for t in turns)):
        raise ValueError(f"{option}: the corners do not make a convex quadrangle in the "
                         f"order TL;TR;BR;BL (sides crossing or a corner dented in; got "
                         f"{text})")
    return pts


def _check_mask(mask):
    """A mask's path (as a str; it must be a readable image) or a 2-D array (as bool);
    ``ValueError`` naming ``--mask`` otherwise."""
    if mask is None:
        return None
    if isinstance(mask, (str, os.PathLike)):
        from .profile.exclude import read_mask
        read_mask(mask, "--mask")          # readable now, not at the first frame
        return str(mask)
    import numpy as np
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m.any(axis=2)
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"--mask (mask) must be an image's path or a 2-D array of the "
                         f"image's size (got shape {m.shape})")
    m = m.astype(bool)
    m.setflags(write=False)
    return m


@dataclass(frozen=True)
class FrameOptions:
    """What every frame is analysed with; validated when made.

    Attributes
    ----------
    material : str or None
        A preset of :mod:`pilevision.fit.materials` (its angle starts the fit, its gamma is
        used unless ``gamma_per_s`` is given).
    gamma_per_s : float or None
        Exchange rate gamma (1/s) for v = a gamma; None: the material's, else unknown.
    angle_deg : float or None
        Fix the angle of repose (degrees, in (0, 90)); None: fitted.
    model : str or None
        One of :data:`pilevision.fit.models.MODEL_NAMES`; None: the material's.
    flank : {"away", "toward", "both"}
        Which flank to fit, relative to the pour point.
    funnel_outlet_cm : float or None
        Height of the funnel outlet above the floor (cm), for H; None: the cell's top edge.
    response : str or float
        Camera tone curve: "auto", "linear", "srgb", "bt709" or a positive finite gamma.
    cell_size_cm : (float, float)
        Inner width and height of the cell (cm).
    corners : tuple of four (u, v) or None
        Inner cell corners in px (TL, TR, BR, BL) instead of finding the cell.
    bootstrap : int
        Moving-block bootstrap refits for the uncertainties (0: the sandwich covariance).
    lighting : {"back", "front", "auto"}
        How the cell is lit: from behind (the pile dark against the light), from the
        camera's side (the pile told from what is behind it by its texture and contrast),
        or found from the image (:func:`pilevision.profile.front.detect_lighting`).
    exclude : tuple of (x0, y0, x1, y1)
        Rectangles of the image (px) to ignore: timestamps, letterbox bands, labels,
        rulers (:mod:`pilevision.profile.exclude`); the columns they hide are dropped.
    mask : str or ndarray or None
        A mask image's path, or the mask (an array of the image's size): non-zero pixels
        are ignored as ``exclude``'s are. (Not compared by ``==``: ``to_dict`` is.)

    Raises
    ------
    ValueError
        One line naming the option (``--gamma must be a positive finite number (got
        nan)``).
    """

    material: str | None = None
    gamma_per_s: float | None = None
    angle_deg: float | None = None
    model: str | None = None
    flank: str = "away"
    funnel_outlet_cm: float | None = None
    response: str | float = "auto"
    cell_size_cm: tuple[float, float] = (45.0, 22.0)
    corners: tuple | None = None
    bootstrap: int = 0
    lighting: str = "back"
    exclude: tuple = ()
    mask: object = field(default=None, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        if self.material is not None:
            from .fit.materials import get_material
            try:
                get_material(self.material)
            except ValueError as exc:
                raise ValueError(f"--material: {exc}") from None
        if self.model is not None:
            from .fit.names import MODEL_NAMES
            if self.model not in MODEL_NAMES:
                raise ValueError(f"--model must be one of {', '.join(MODEL_NAMES)} "
                                 f"(got {self.model!r})")
        if self.lighting not in LIGHTINGS:
            raise ValueError(f"--lighting must be one of {', '.join(LIGHTINGS)} (got "
                             f"{self.lighting!r})")
        if self.flank not in FLANKS:
            raise ValueError(f"--flank must be one of {', '.join(FLANKS)} (got "
                             f"{self.flank!r})")
        if self.gamma_per_s is not None and not _positive_finite(self.gamma_per_s):
            raise ValueError(f"{_name('gamma_per_s')} must be a positive finite number "
                             f"(got {self.gamma_per_s!r})")
        if self.angle_deg is not None and not (_is_number(self.angle_deg)
                                               and 0 < float(self.angle_deg) < 90):
            raise ValueError(f"{_name('angle_deg')} must be an angle of repose in (0, 90) "
                             f"degrees (got {self.angle_deg!r})")
        if self.funnel_outlet_cm is not None and not _positive_finite(self.funnel_outlet_cm):
            raise ValueError(f"{_name('funnel_outlet_cm')} must be a positive finite height "
                             f"above the floor in cm (got {self.funnel_outlet_cm!r})")
        b = self.bootstrap
        import numpy as np
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or b < 0 or b == 1:
            raise ValueError(f"--bootstrap must be 0 (none) or a number of resamples >= 2 "
                             f"(got {b!r})")
        set_(self, "bootstrap", int(b))
        check_response(self.response, _name("response"))
        set_(self, "cell_size_cm", check_cell_size(self.cell_size_cm, _name("cell_size_cm")))
        if self.corners is not None:
            set_(self, "corners", check_corners(self.corners, _name("corners")))
        from .profile.exclude import check_rects
        set_(self, "exclude", check_rects(self.exclude, "--exclude"))
        set_(self, "mask", _check_mask(self.mask))

    def mask_array(self):
        """The mask as a boolean array (read from its file), or None."""
        if self.mask is None:
            return None
        if isinstance(self.mask, str):
            from .profile.exclude import read_mask
            return read_mask(self.mask, "--mask")
        return self.mask

    # ------------------------------------------------------------------ conversions
    def as_kwargs(self) -> dict:
        """The fields as keyword arguments (``analyze_image(image, **o.as_kwargs())``;
        the batch layer hands these to its per-frame function)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def to_dict(self) -> dict:
        """JSON-ready form (lists for the tuples), as ``run.json`` records it.

        ``corners`` and ``bootstrap`` are written only when set (:data:`_WHEN_SET`): a
        record then reads the same as one from before they were options, and
        :meth:`from_dict` restores the defaults.
        """
        d = self.as_kwargs()
        d["cell_size_cm"] = list(self.cell_size_cm)
        d["corners"] = None if self.corners is None else [list(p) for p in self.corners]
        d["exclude"] = [list(r) for r in self.exclude]
        if self.mask is not None and not isinstance(self.mask, str):
            from .profile.exclude import mask_to_rects
            d["mask"] = {"shape": list(self.mask.shape),
                         "rects": [list(r) for r in mask_to_rects(self.mask)]}
        for name, off in _WHEN_SET.items():
            if d[name] == off:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> FrameOptions:
        """The options :meth:`to_dict` wrote; a missing key takes its default (a record
        of an earlier version), an unknown one is refused."""
        if not isinstance(d, dict):
            raise ValueError(f"options must be a mapping, got {type(d).__name__}")
        if "gamma" in d and "gamma_per_s" not in d:   # the key of records from 0.x
            d = {("gamma_per_s" if k == "gamma" else k): v for k, v in d.items()}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown option(s) {', '.join(map(str, unknown))} (known: "
                             f"{', '.join(sorted(known))})")
        if isinstance(d.get("mask"), dict):     # an array mask, as to_dict wrote it
            import numpy as np

            from .profile.exclude import ignore_mask
            m = d["mask"]
            got = ignore_mask(m["shape"], tuple(tuple(r) for r in m["rects"]))
            d = dict(d, mask=np.zeros(m["shape"], bool) if got is None else got)
        return cls(**d)

    def replace(self, **changes) -> FrameOptions:
        """A copy with ``changes`` (validated again)."""
        return replace(self, **changes)
