"""Loss terms (pytrees with a weight) and the objective that sums them."""

from .grid import AppearanceTV, DensityL1, DensityTV
from .terms import Photometric, as_weight, evaluate, reweight

__all__ = ["Photometric", "DensityL1", "DensityTV", "AppearanceTV", "evaluate", "reweight", "as_weight"]
