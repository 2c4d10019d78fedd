"""frugal_jax: few-view scene reconstruction in JAX.

Subpackages are re-exported explicitly: ``cameras``, ``data``, ``fields``, ``render``,
``losses``, ``train``, ``methods``, ``metrics``, ``io``, ``wavelets`` (2-D DWT/IDWT) and
``runs`` (train / evaluate / render a run directory) and ``viz`` (pictures of model internals).
"""

from . import cameras as cameras
from . import data as data
from . import fields as fields
from . import io as io
from . import losses as losses
from . import math as math
from . import methods as methods
from . import metrics as metrics
from . import render as render
from . import runs as runs
from . import train as train
from . import viz as viz
from . import wavelets as wavelets
from .data import Scene as Scene, load_scene as load_scene

__version__ = "0.1.0"

__all__ = ["cameras", "data", "fields", "io", "losses", "math", "methods", "metrics", "render", "runs", "train", "viz", "wavelets",
           "Scene", "load_scene", "__version__"]
