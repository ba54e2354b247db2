"""Pages generated from the package itself, so that they cannot drift from the code.

Directives:

``.. pv-cli::``
    every ``pilevision`` command, from the argparse parser
    (:func:`pilevision.cli.app.build_parser`): usage, description and one ``option``
    entry per argument, grouped as ``--help`` groups them.
``.. pv-flags::``
    the flag registry :data:`pilevision.flags.FLAGS` (code, stage, meaning), in pipeline
    order; ``:stage: NAME`` limits it to one stage.
``.. pv-columns:: FRAME_COLUMNS``
    a column set of :mod:`pilevision.tables` with the ``#:`` comment written above it and
    one line per column from :data:`COLUMN_DOCS` below. A column the package writes that
    has no line here (or a line for a column it no longer writes) is a build warning, so
    ``sphinx -W`` fails until the page says what the new column means.
``.. pv-materials::``
    the material presets :data:`pilevision.fit.MATERIALS` (the paper's Table 1).
"""

from __future__ import annotations

import argparse
import math
import re

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.pycode import ModuleAnalyzer
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

log = logging.getLogger(__name__)

#: what each column means (units are in the names); the tables' own order is kept
COLUMN_DOCS = {
    "source": "the input the frame came from (video file, image folder or glob)",
    "frame": "the frame's index: its position in presentation order (videos) or in natural "
             "name order (image folders)",
    "time_s": "the container's timestamp from frame 0's (``--fps`` overrides: frame / fps; "
              "image folders without ``--fps``: the frame index)",
    "status": "``ok`` (fitted) or ``failed`` (decode, calibration, segmentation or fit "
              "failed: see ``error``)",
    "error": "why a failed frame failed, one line (``decode: ...``, ``calibration: ...``, "
             "``damaged: ...``, the fit's message); empty for ok frames",
    "flags": "the frame's warnings from every stage, joined by ``\" | \"`` (see "
             ":doc:`flags`); empty when none",
    "flag_codes": "the same flags' registry codes, joined by spaces",
    "h_m_cm": "the pile's peak height, measured from the profile (the flanks' "
              "intersection where the stream hides the apex)",
    "h_m_err_cm": "its 1-sigma error from the calibration: the corners' errors (inferred "
                  "corners' included) and the edge tracer's systematic",
    "x_peak_cm": "the measured peak's position",
    "x_p_fit_cm": "the fitted curve's offset x_p (one flank cannot fix both h_m and x_p: "
                  "h_m is measured, x_p fitted)",
    "direction": "+1 when the fitted flank runs towards larger x, -1 otherwise (the away "
                 "flank's for a both-flank fit)",
    "angle_deg": "the angle of repose theta_c (fitted, or the value ``--angle`` fixed)",
    "angle_err_deg": "its 1-sigma error (NaN when fixed)",
    "wedge_angle_deg": "the straight wedge's angle on the same flank(s), beside a tail "
                       "model's ``angle_deg`` (the same value for the wedge model, and where "
                       "the tail model did not fit: flag ``model_misfit``)",
    "wedge_angle_err_deg": "its 1-sigma error",
    "tail_length_cm": "the tail's length l_e = a / tan(theta_c)",
    "tail_length_err_cm": "its 1-sigma error",
    "a_cm": "the shape's length a = v / gamma (BCRE) or l_e tan(theta_c) "
            "(Alonso & Herrmann)",
    "v_cm_s": "the rolling velocity v = a gamma (with ``bcre-growth``: gamma a + u once u "
              "is measured); NaN without a gamma",
    "v_err_cm_s": "its 1-sigma error (the fit's, the edge systematic and the calibration's "
                  "uncertainty included)",
    "gamma_per_s": "the gamma v was computed with (v scales with it)",
    "H_cm": "the funnel drop height: the outlet's height above the floor minus h_m",
    "H_err_cm": "its 1-sigma error: h_m's and, for an outlet found in the image (flag "
                "``outlet_measured``), the outlet's own; an outlet given or assumed counts "
                "as exact",
    "u_cm_s": "the front velocity: how fast the fitted flank advances, from a linear fit "
              "of its position against time over 5 frames",
    "u_over_v": "u / v, the check of the quasi-static assumption (u << v)",
    "rms_residual_cm": "the fit's rms residual",
    "n_points": "the surface points the fit used",
    "has_tail": "whether the tail model beats the straight wedge (by AIC)",
    "px_per_cm": "the calibration's mean scale",
    "area_cm2": "the pile's area: the measured profile (with its peak) above the floor, "
                "from profiles.csv, across frames",
    "area_err_cm2": "its 1-sigma error",
    "Q_cm2_s": "the pour rate dA/dt: a weighted straight line of the area against time over "
               "u's window",
    "Q_err_cm2_s": "its 1-sigma error",
    "mass_rate_g_s": "the mass flow Q x gap x bulk density (``--gap-cm``, "
                     "``--bulk-density-g-cm3``); NaN without them",
    "mass_rate_err_g_s": "its 1-sigma error",
    "u_err_cm_s": "the front velocity's standard error (scatter about the window's line)",
    "R_m_cm": "the rolling layer's maximum thickness h_m u / (v - u) (the paper's "
              "h_m = (v - u) R_m / u)",
    "R_m_err_cm": "its 1-sigma error (from those of u, v and h_m)",
    "R_m_reason": "why R_m is NaN (u or v unknown, u <= 0, v <= u); empty otherwise",
    "event_id": "the avalanche's number within its source, from 0",
    "start_frame": "the last frame at or before the avalanche's start",
    "end_frame": "the first frame at or after its end",
    "start_time_s": "its start t_s: the knot of the fitted stick and fall lines",
    "end_time_s": "its end t_e",
    "duration_s": "t_e - t_s",
    "angle_before_deg": "the fitted angle at t_s",
    "angle_before_err_deg": "its 1-sigma error",
    "angle_after_deg": "the fitted angle at t_e",
    "angle_after_err_deg": "its 1-sigma error",
    "drop_deg": "angle before - angle after",
    "drop_err_deg": "its 1-sigma error",
    "area_moved_cm2": "the area the surface lost from t_s to t_e (material leaving the upper "
                      "flank)",
    "area_moved_err_cm2": "its 1-sigma error",
    "front_advance_cm": "how far the flank's foot (at a tenth of the peak height) advanced",
    "waiting_time_s": "the time since the previous avalanche's end (NaN for the first)",
    "edges": "``ok``, or the edge(s) a gap between frames leaves uncertain: ``start``, "
             "``end``, ``both``",
    "half_v2_cm2_s2": "v^2/2, the kinetic energy per unit mass of the rolling layer",
    "x_cm": "position along the floor from the cell's left inner wall",
    "h_cm": "the measured surface height above the inner floor (NaN where not measured)",
    "h_fit_cm": "the fitted curve at x_cm",
}


def _escape(text: str) -> str:
    """Plain text made safe to hand to the reStructuredText parser."""
    return re.sub(r"([\\*`|_\[\]])", r"\\\1", " ".join(str(text).split()))


def _parse(directive: SphinxDirective, lines: list[str]) -> list[nodes.Node]:
    node = nodes.section()
    node.document = directive.state.document
    source = directive.get_source_info()[0]
    content = StringList(lines, source=source)
    nested_parse_with_titles(directive.state, content, node)
    return node.children


def _list_table(header: list[str], rows: list[list[str]], widths: str) -> list[str]:
    out = [".. list-table::", "   :header-rows: 1", f"   :widths: {widths}", ""]
    for row in [header, *rows]:
        out.append(f"   * - {row[0]}")
        out += [f"     - {cell}" for cell in row[1:]]
    return out + [""]


def _option_signature(action: argparse.Action) -> str:
    if not action.option_strings:
        return action.metavar or action.dest
    if action.nargs == 0:
        return ", ".join(action.option_strings)
    metavar = action.metavar or action.dest.upper()
    if isinstance(metavar, tuple):
        metavar = " ".join(metavar)
    if action.choices is not None and action.metavar is None:
        metavar = "{" + ",".join(map(str, action.choices)) + "}"
    return ", ".join(f"{opt} {metavar}" for opt in action.option_strings)


def _option_help(action: argparse.Action) -> str:
    text = action.help or ""
    if "%(" in text:
        text = text % {**vars(action), "prog": "pilevision"}
    if action.choices is not None and action.metavar is not None:
        text += " (one of " + ", ".join(map(str, action.choices)) + ")"
    if action.required and action.option_strings:
        text += " (required)"
    return _escape(text)


class CliDirective(SphinxDirective):
    """Every ``pilevision`` command, from its argparse parser."""

    def run(self):
        from pilevision.cli.app import build_parser

        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        lines: list[str] = []
        for name, p in sub.choices.items():
            prog = f"pilevision {name}"
            title = f"``{prog}``"
            lines += [title, "-" * len(title), "", _escape(p.description or ""), "",
                      ".. code-block:: text", ""]
            p.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=78)
            lines += ["   " + u for u in p.format_usage().rstrip().splitlines()] + [""]
            lines += [f".. program:: {prog}", ""]
            for group in p._action_groups:
                actions = [a for a in group._group_actions if a.help != argparse.SUPPRESS]
                if not actions:
                    continue
                lines += [f".. rubric:: {_escape(group.title)}", ""]
                for action in actions:
                    lines += [f".. option:: {_option_signature(action)}", "",
                              f"   {_option_help(action)}", ""]
        return _parse(self, lines)


class FlagsDirective(SphinxDirective):
    """The flag registry as a table."""

    option_spec = {"stage": str}

    def run(self):
        from pilevision.flags import FLAGS, STAGES

        stages = [self.options["stage"]] if "stage" in self.options else list(STAGES)
        rows = [[f"``{s.code}``", s.stage, _escape(s.description)]
                for stage in stages for s in FLAGS.values() if s.stage == stage]
        return _parse(self, _list_table(["code", "stage", "meaning"], rows, "25 12 63"))


class ColumnsDirective(SphinxDirective):
    """One column set of :mod:`pilevision.tables`, each column with its meaning."""

    required_arguments = 1

    def run(self):
        import pilevision.tables as tables

        name = self.arguments[0]
        columns = getattr(tables, name, None)
        if not isinstance(columns, tuple):
            log.warning("pilevision.tables has no column set %r", name,
                        location=self.get_location())
            return []
        comment = ModuleAnalyzer.for_module("pilevision.tables").find_attr_docs()
        comment = comment.get(("", name), [])
        # a column set stored with types (``X_COLUMNS`` beside ``X_TYPES``): a type column
        types = getattr(tables, name.removesuffix("_COLUMNS") + "_TYPES", None)
        types = types if isinstance(types, dict) else None
        rows = []
        for col in columns:
            if col not in COLUMN_DOCS:
                log.warning("column %r of pilevision.tables.%s is not described in "
                            "docs/_ext/pv_docs.py COLUMN_DOCS", col, name,
                            location=self.get_location())
            rows.append([f"``{col}``", *([f"``{types.get(col, '')}``"] if types else []),
                         COLUMN_DOCS.get(col, "")])
        lines = [ln.rstrip() for ln in comment] + [""] if comment else []
        header, widths = ((["column", "type", "meaning"], "22 12 66") if types
                          else (["column", "meaning"], "22 78"))
        return _parse(self, lines + _list_table(header, rows, widths))


class MaterialsDirective(SphinxDirective):
    """The material presets (the paper's Table 1)."""

    def run(self):
        from pilevision.fit import MATERIALS

        def num(x):
            return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:g}"

        rows = []
        for m in MATERIALS.values():
            lo, hi = m.grain_size_range_mm
            size = f"{lo:g}-{hi:g}" if lo != hi else f"{lo:g}"
            rows.append([f"``{m.name}``", m.shape, num(m.angle_deg), size,
                         "yes" if m.has_tail else "no", m.surface, num(m.gamma_per_s)])
        header = ["preset", "shape", "theta_c (deg)", "grain size (mm)", "curved tail",
                  "surface", "gamma (1/s)"]
        return _parse(self, _list_table(header, rows, "22 14 12 14 10 10 10"))


def _check_columns(app, env):
    """Warn about described columns that no table writes any more."""
    import pilevision.tables as tables

    written = {c for v in vars(tables).values() if isinstance(v, tuple) for c in v}
    for col in sorted(set(COLUMN_DOCS) - written - {"flag_codes"}):
        log.warning("COLUMN_DOCS describes %r, which no table in pilevision.tables has", col)


def setup(app):
    app.add_directive("pv-cli", CliDirective)
    app.add_directive("pv-flags", FlagsDirective)
    app.add_directive("pv-columns", ColumnsDirective)
    app.add_directive("pv-materials", MaterialsDirective)
    app.connect("env-check-consistency", _check_columns)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
