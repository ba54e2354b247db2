"""Synthetic scenes with known truth: what a camera in front of a cell sees."""

from .._lazy import attributes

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

#: where each public name lives (imported on first use)
_NAMES = {
    "BACKGROUNDS": ".front",
    "FrontLight": ".front",
    "MATERIAL_LOOKS": ".scenes",
    "Camera": ".scenes",
    "GrowthLaw": ".scenes",
    "Render": ".scenes",
    "Scene": ".scenes",
    "Truth": ".scenes",
    "growth_states": ".scenes",
    "homography": ".scenes",
    "pile_height": ".scenes",
    "render": ".scenes",
    "render_growth": ".scenes",
    "Overlaid": ".overlays",
    "timestamp": ".overlays",
    "letterbox": ".overlays",
    "label": ".overlays",
    "ruler": ".overlays",
    "ShapedScene": ".shapes",
    "ShapedTruth": ".shapes",
    "render_shaped": ".shapes",
    "mirror": ".shapes",
    "mirror_x": ".shapes",
}
__getattr__, __dir__ = attributes(__name__, _NAMES)
