"""Stage 6: across frames: the front velocity u and v^2/2 against H."""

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
