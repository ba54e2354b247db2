"""Synthetic scenes with known truth: what a camera in front of a cell sees."""

from .front import BACKGROUNDS, FrontLight
from .overlays import Overlaid, label, letterbox, ruler, timestamp
from .scenes import (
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
from .shapes import ShapedScene, ShapedTruth, mirror, mirror_x, render_shaped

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
    "MATERIAL_LOOKS",
    "FrontLight",
    "BACKGROUNDS",
    "Overlaid",
    "timestamp",
    "letterbox",
    "label",
    "ruler",
    "ShapedScene",
    "ShapedTruth",
    "render_shaped",
    "mirror",
    "mirror_x",
]
