"""Stage 7: figures, tables and the self-contained HTML report."""

from .._lazy import attributes

__all__ = [
    "FIGURE_NAMES",
    "REQUIRED_FRAME_COLUMNS",
    "atomic_write_bytes",
    "atomic_write_text",
    "build_report",
    "choose_stages",
    "read_frames",
    "render_html",
    "new_axes",
    "plot_contours",
    "plot_energy_vs_H",
    "plot_profiles",
    "plot_vs_time",
    "rectify",
    "plot_fit_overlay",
    "local_cot_alpha",
]

#: where each public name lives (imported on first use)
_NAMES = {
    "FIGURE_NAMES": ".build",
    "REQUIRED_FRAME_COLUMNS": ".build",
    "atomic_write_bytes": ".build",
    "atomic_write_text": ".build",
    "build_report": ".build",
    "choose_stages": ".build",
    "read_frames": ".build",
    "render_html": ".build",
    "local_cot_alpha": ".overlay",
    "plot_fit_overlay": ".overlay",
    "rectify": ".overlay",
    "new_axes": ".plots",
    "plot_contours": ".plots",
    "plot_energy_vs_H": ".plots",
    "plot_profiles": ".plots",
    "plot_vs_time": ".plots",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
