"""Volume rendering: sampling, occupancy grids and compaction, compositing."""

from .compositing import alpha_weights as alpha_weights, composite as composite
from .occupancy import OccupancyGrid as OccupancyGrid, compact as compact, evaluate_compacted as evaluate_compacted
from .sampling import march_box as march_box, ray_aabb as ray_aabb, stratified as stratified
from .volume import RenderSettings as RenderSettings, render_rays as render_rays

__all__ = ["OccupancyGrid", "RenderSettings", "alpha_weights", "compact", "composite", "evaluate_compacted",
           "march_box", "ray_aabb", "render_rays", "stratified"]
