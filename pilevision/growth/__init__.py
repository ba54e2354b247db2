"""Stage 6: across frames: the front velocity u, v^2/2 against H, the area, the pour rate
Q, the rolling layer R_m and the avalanches."""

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
    "AvalancheResult",
    "between_events_mask",
    "find_avalanches",
    "regime_summary",
    "add_rate_columns",
    "profile_areas",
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
    "AvalancheResult": ".avalanches",
    "between_events_mask": ".avalanches",
    "find_avalanches": ".avalanches",
    "regime_summary": ".avalanches",
    "add_rate_columns": ".rates",
    "profile_areas": ".rates",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
