"""Stage 4: the surface-shape models, the material presets and the flank fit."""

from .flank import (
    F_SCALE_SIGMA,
    H_CUT_SIGMA,
    MIN_POINTS,
    TAIL_DELTA_AIC,
    fit_flank,
    fit_profile,
)
from .materials import (
    MATERIAL_NAMES,
    MATERIALS,
    Material,
    get_material,
)
from .models import (
    MODEL_NAMES,
    MODELS,
    Model,
    ParamSpec,
    get_model,
    guess_shape,
    h_derivatives,
    h_of_s,
    h_of_x,
    s_of_h,
    shape_length,
    slope_of_s,
    slope_of_x,
    x_of_h,
)
from .result import FitFlag, FitResult, Param

__all__ = [
    "MODEL_NAMES",
    "ParamSpec",
    "Model",
    "MODELS",
    "get_model",
    "shape_length",
    "h_of_s",
    "s_of_h",
    "slope_of_s",
    "h_derivatives",
    "h_of_x",
    "x_of_h",
    "slope_of_x",
    "guess_shape",
    "Material",
    "MATERIALS",
    "MATERIAL_NAMES",
    "get_material",
    "FitFlag",
    "Param",
    "FitResult",
    "fit_flank",
    "fit_profile",
    "TAIL_DELTA_AIC",
    "H_CUT_SIGMA",
    "F_SCALE_SIGMA",
    "MIN_POINTS",
]
