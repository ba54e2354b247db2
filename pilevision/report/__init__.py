"""Stage 7: figures, tables and the self-contained HTML report."""

from .build import (
    FIGURE_NAMES,
    REQUIRED_FRAME_COLUMNS,
    atomic_write_bytes,
    atomic_write_text,
    build_report,
    choose_stages,
    read_frames,
    render_html,
)
from .overlay import (
    local_cot_alpha,
    plot_fit_overlay,
    rectify,
)
from .plots import (
    new_axes,
    plot_contours,
    plot_energy_vs_H,
    plot_profiles,
    plot_vs_time,
)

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
