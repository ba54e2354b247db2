"""Stage 6: across frames: the front velocity u and v^2/2 against H."""

from .._lazy import attributes

__all__ = [
    "EnergyFit",
    "add_growth_columns",
    "fit_energy_vs_H",
    "front_position",
    "front_velocity",
    "ok_mask",
    "v_vs_H_table",
    "gammas_used",
]

#: where each public name lives (imported on first use)
_NAMES = {
    "EnergyFit": ".analysis",
    "add_growth_columns": ".analysis",
    "fit_energy_vs_H": ".analysis",
    "front_position": ".analysis",
    "front_velocity": ".analysis",
    "gammas_used": ".analysis",
    "ok_mask": ".analysis",
    "v_vs_H_table": ".analysis",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
