"""The registry of every flag a frame or a fit can carry: a stable code, the stage that
raises it, what it means, and the text frames.csv shows.

A flag is a warning that leaves the result usable (a failed frame says why in ``error``
instead). Stages raise flags with :func:`flag` (``flag("peak_gap", width=2.5)``), which
returns a :class:`Flag`: the readable text, as a ``str``, that also carries its code. The
numbers live in the text only; what a flag *is* lives in its code, so that the report
counts flags by code and the docs list them from this table (:func:`table_markdown`),
never by picking the numbers out of the text.

frames.csv keeps the texts in ``flags`` (joined by ``" | "``) and the codes in
``flag_codes`` (joined by spaces).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

__all__ = ["FlagSpec", "Flag", "FLAGS", "STAGES", "flag", "code_of", "codes",
           "table_markdown"]

#: the stages that raise flags, in pipeline order
STAGES = ("calibrate", "segment", "profile", "fit", "growth")


@dataclass(frozen=True)
class FlagSpec:
    """One flag: ``code`` (stable, snake case), the ``stage`` that raises it, a
    ``description`` for the docs (what it means, what to do) and the ``text`` template
    (``str.format`` fields for the numbers) that frames.csv shows."""

    code: str
    stage: str
    description: str
    text: str


_SPECS = (
    # ---- calibrate (raised per frame, from the calibration it was measured with)
    FlagSpec("response_mismatch", "calibrate",
             "The calibration was found with another tone curve than the frame is read with; "
             "the cell's edges move with the curve. Give both the same --response.",
             "calibration found with response={cal}, frame analysed with response={frame}"),
    FlagSpec("cell_taller_than_wide", "calibrate",
             "The cell is taller than wide in the image: a camera on its side, or a tall "
             "cell. Turn the images upright, or give --cell-size for a tall cell.",
             "cell taller than wide in the image: taken as {w:g} cm wide x {h:g} cm tall; "
             "a camera on its side gives this (turn the image upright), a tall cell too "
             "(say so: --cell-size {w:g} {h:g})"),
    FlagSpec("lens_corrected", "calibrate",
             "The cell's edges bowed; the radial lens distortion k1 was measured from them "
             "(plumb-line) and mapped through.",
             "lens distortion corrected: the cell's edges bowed by {bow:.2f} px "
             "(radial k1 = {k1:+.4f})"),
    FlagSpec("lens_strong", "calibrate",
             "The measured k1 lies outside the range the correction was checked on. "
             "Undistort the images first.",
             "strong lens distortion (k1 = {k1:+.3f}): corrected, but checked only for k1 "
             "from {lo:+g} to {hi:+g} (v 1.6 % off at -0.08): undistort the images first"),
    FlagSpec("edges_bow", "calibrate",
             "The cell's edges bow in a way the radial model does not take away; the "
             "cell-plane mapping assumes straight edges.",
             "cell edges bow by {bow:.2f} px: lens distortion? (the cell-plane mapping "
             "assumes straight edges: v is off by a few % per px of bow; undistort the "
             "images first)"),
    FlagSpec("calibration_uncertain", "calibrate",
             "The corners' uncertainty is above 0.25 px (an edge largely hidden, crossed by "
             "the stream, or a long tail over the floor); it is in every error bar.",
             "calibration uncertain: corners to +-{px:.2f} px (an edge of the cell largely "
             "hidden or crossed by the stream, or a long tail over the floor)"),
    FlagSpec("corner_inferred", "calibrate",
             "Bottom corners hidden by the pile were inferred from the walls, the top edge "
             "and the cell's size (a camera with square pixels, roughly square-on); their "
             "uncertainty is in every error bar.",
             "corner inferred: {which} hidden by the pile, placed from the walls, the top "
             "edge and the cell's size (to +-{px:.2f} px)"),
    FlagSpec("outlet_measured", "calibrate",
             "The funnel's outlet was found in the image (where its spout ends above the "
             "pile) and H = outlet - h_m uses it.",
             "outlet measured: the funnel's outlet found at {h:.2f} +- {err:.2f} cm above "
             "the floor (H uses it; --funnel-outlet-cm overrides)"),
    FlagSpec("outlet_assumed", "calibrate",
             "No funnel outlet was seen in the lit part of the image and none was given: H "
             "takes the outlet at the cell's top edge.",
             "outlet assumed at the top edge ({h:g} cm): no funnel outlet seen in the "
             "image; give --funnel-outlet-cm for H"),
    # ---- segment
    FlagSpec("backlight_banded", "segment",
             "The backlight varies in bands from row to row (a PWM-dimmed LED panel filmed "
             "with a rolling shutter); edges move with the bands. Light the cell with DC.",
             "backlight banded across rows: {pct:.1f} % rms from row to row (LED flicker "
             "with a rolling shutter? the edges move with it: v may be a few % off; light "
             "the cell with DC or expose for whole PWM periods)"),
    FlagSpec("backlight_saturated", "segment",
             "Part of the backlight is clipped at full scale; a blurred edge's half-level "
             "crossing moves into the lit side. Lower the exposure.",
             "backlight saturated: {pct:.0f} % of the cell at full scale (edges move; "
             "lower the exposure)"),
    FlagSpec("no_pile", "segment",
             "Nothing dark rests on the floor of the cell.",
             "no pile found: the cell looks empty"),
    FlagSpec("obstructed", "segment",
             "The falling stream or the funnel hides some columns just above the surface; "
             "they are dropped, never traced.",
             "stream or funnel hides {n} of {of} columns"),
    FlagSpec("lighting_front", "segment",
             "The cell is lit from the camera's side: the pile was told from its background "
             "by its texture and its contrast to the background just above it.",
             "front light: the pile measured against the background above it"),
    # ---- profile
    FlagSpec("no_surface_column", "profile",
             "No column gave a clean step from background to pile.",
             "no measurable surface column"),
    FlagSpec("cloud_dropped", "profile",
             "Columns where a cloud of grains lighter than the packed pile rests on the "
             "surface were dropped.",
             "grains resting on the surface (lighter than the pile) not taken for it: "
             "{n} columns dropped"),
    FlagSpec("excluded", "profile",
             "Regions to ignore (--exclude, --mask, or the calibration's exclusions) hide "
             "some columns' surface: those columns are dropped, never traced.",
             "regions to ignore hide {n} of {of} columns"),
    FlagSpec("few_surface_points", "profile",
             "Fewer than 10 surface points were measured.",
             "fewer than 10 surface points measured"),
    FlagSpec("peak_hidden", "profile",
             "The stream hides the apex: x_p and h_m come from the flanks' intersection.",
             "peak hidden (stream): x_p, h_m from the flanks' intersection"),
    FlagSpec("peak_stream_one_side", "profile",
             "The stream hides the peak on one side (next to a wall): x_p at the stream's "
             "middle, h_m from the visible flank's line there.",
             "peak hidden by the stream on one side: x_p at the stream's middle, h_m from "
             "the visible flank's line there"),
    FlagSpec("peak_gap", "profile",
             "A wide gap hides the peak: x_p, h_m from the flanks' lines extrapolated "
             "across it.",
             "peak hidden over {width:.1f} cm: x_p, h_m from the flanks' lines "
             "extrapolated across it"),
    FlagSpec("one_flank", "profile",
             "Only one flank is measured near the peak: h_m is the highest measured point.",
             "only one flank near the peak: h_m is the highest measured point"),
    FlagSpec("plateau", "profile",
             "The top is level from a wall over a wide stretch (a bed, a flat-topped "
             "heap): x_p is the plateau's edge, where the flank begins.",
             "level top {width:.1f} cm wide from the wall: x_p at its edge"),
    FlagSpec("tail_cut_right", "profile",
             "The pile reaches the right wall: the away flank's tail is cut off.",
             "pile reaches the right wall: tail cut off"),
    FlagSpec("tail_cut_left", "profile",
             "The pile reaches the left wall: the away flank's tail is cut off.",
             "pile reaches the left wall: tail cut off"),
    # ---- fit (the text is the code: FitResult.flags holds codes)
    FlagSpec("no_convergence", "fit", "The fit stopped before converging.", "no_convergence"),
    FlagSpec("no_covariance", "fit", "No covariance: the errors are NaN.", "no_covariance"),
    FlagSpec("at_bound", "fit", "A parameter ended at its bound: its error is NaN.",
             "at_bound"),
    FlagSpec("few_points", "fit", "Too few points on the flank to fit.", "few_points"),
    FlagSpec("bad_input", "fit", "The flank's data are unusable (NaN, too short, flat).",
             "bad_input"),
    FlagSpec("no_gamma", "fit",
             "No gamma given or known for the material: v is n/a; a and the tail length are "
             "still reported.", "no_gamma"),
    FlagSpec("no_tail", "fit",
             "The flank is straight within the noise: a tail model does not fit (use the "
             "wedge).", "no_tail"),
    FlagSpec("model_misfit", "fit",
             "The tail model does not describe the flank (a deposit, a bed, a heap without "
             "a tail: the wedge fits as well): the result is the wedge's (its angle, no v), "
             "as wedge_angle_deg reports on every frame.", "model_misfit"),
    FlagSpec("noise_estimated", "fit",
             "The edge noise was estimated from the residuals.", "noise_estimated"),
    FlagSpec("dropped_points", "fit", "Non-finite points were dropped before the fit.",
             "dropped_points"),
    FlagSpec("bootstrap", "fit", "Errors from the moving-block bootstrap.", "bootstrap"),
    FlagSpec("bootstrap_failures", "fit", "Some bootstrap refits failed.",
             "bootstrap_failures"),
    FlagSpec("toward_flank_dropped", "fit",
             "The toward flank was too short to use in a both-flank fit.",
             "toward_flank_dropped"),
    FlagSpec("toward_flank_straight", "fit",
             "The toward flank was fitted straight at the shared angle (it ends at the wall, "
             "or its data prefer it).", "toward_flank_straight"),
    FlagSpec("toward_shape_undecided", "fit",
             "The toward flank's data do not decide between straight and tailed.",
             "toward_shape_undecided"),
    FlagSpec("toward_flank_at_wall", "fit",
             "The toward flank runs into its wall, which stops the grains: it has no tail.",
             "toward_flank_at_wall"),
)

#: every flag by its code
FLAGS: dict[str, FlagSpec] = {s.code: s for s in _SPECS}
assert len(FLAGS) == len(_SPECS), "flag codes must be unique"
assert all(s.stage in STAGES for s in _SPECS)


class Flag(str):
    """A flag's readable text (a ``str``: what frames.csv shows) that carries its ``code``."""

    __slots__ = ("code",)

    def __new__(cls, text: str, code: str):
        obj = super().__new__(cls, text)
        obj.code = code
        return obj

    def __reduce__(self):
        return (Flag, (str(self), self.code))


def flag(code: str, **values) -> Flag:
    """The flag ``code`` with its numbers filled into its text."""
    try:
        spec = FLAGS[code]
    except KeyError:
        raise KeyError(f"unknown flag code {code!r}") from None
    return Flag(spec.text.format(**values), code)


@cache
def _patterns() -> tuple[tuple[re.Pattern, str], ...]:
    out = []
    for s in sorted(_SPECS, key=lambda s: -len(s.text)):
        parts = re.split(r"\{[^}]*\}", s.text)
        out.append((re.compile(".+?".join(re.escape(p) for p in parts)), s.code))
    return tuple(out)


def code_of(text: str) -> str:
    """The code of a flag given as a :class:`Flag`, a code, or a text read back from
    frames.csv (matched against the templates; a text may go on past its template, as
    when a stage adds a hint). ``"other"`` for a text no flag has."""
    code = getattr(text, "code", None)
    if code:
        return code
    text = str(text).strip()
    if text in FLAGS:
        return text
    for pattern, c in _patterns():
        if pattern.match(text):
            return c
    return "other"


def codes(flags) -> tuple[str, ...]:
    """The codes of ``flags`` (texts or :class:`Flag` objects), in order, each once."""
    seen: dict[str, None] = {}
    for f in flags:
        seen.setdefault(code_of(f), None)
    return tuple(seen)


def table_markdown() -> str:
    """The registry as a Markdown table (code, stage, meaning), for the docs."""
    rows = ["| code | stage | meaning |", "|---|---|---|"]
    for stage in STAGES:
        rows += [f"| `{s.code}` | {s.stage} | {s.description} |" for s in _SPECS
                 if s.stage == stage]
    return "\n".join(rows)
