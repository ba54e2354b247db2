"""Synthetic scenes with known truth: what a camera in front of a cell sees."""

from .covering import floor_covering_scene
from .front import BACKGROUNDS, FrontLight
from .scenes import (
    FUNNEL_SHAPES,
    MATERIAL_LOOKS,
    Camera,
    GrowthLaw,
    Render,
    Scene,
    Truth,
    growth_states,
    homography,
    pile_height,
    render,
    render_growth,
)

__all__ = [
    "Scene",
    "Camera",
    "Truth",
    "Render",
    "render",
    "homography",
    "pile_height",
    "GrowthLaw",
    "growth_states",
    "render_growth",
    "floor_covering_scene",
    "MATERIAL_LOOKS",
    "FUNNEL_SHAPES",
    "FrontLight",
    "BACKGROUNDS",
]
