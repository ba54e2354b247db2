"""Stage 6: across frames: the front velocity u, v^2/2 against H, the area, the pour rate
Q, the rolling layer R_m and the avalanches."""

from .analysis import (
    EnergyFit,
    add_growth_columns,
    fit_energy_vs_H,
    front_position,
    front_velocity,
    gammas_used,
    ok_mask,
    v_vs_H_table,
)
from .avalanches import AvalancheResult, between_events_mask, find_avalanches, regime_summary
from .rates import add_rate_columns, profile_areas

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
