"""K-Planes (Fridovich-Keil et al. 2023), the WavePlanes baseline: planes stored directly.

Defaults are the K-Planes D-NeRF config as kept in the WavePlanes fork (``configs/dnerf_kp``)
with the multiscale space resolutions of the K-Planes paper: 64^3 x 25 base planes of 32
features at space scales 1, 2, 4, 8 (time resolution unchanged), Hadamard product, the same
linear decoder, Adam 0.01 with warm-up and cosine decay, plane TV 1e-4, time smoothness
0.01 and L1 |1 - plane| 1e-4 on the space-time planes. The run is :class:`PlaneRun`.
"""

from __future__ import annotations

import dataclasses

from ..data.scene import Scene
from ..fields.planes import kplanes_field
from .waveplanes import PlaneRun, WavePlanesConfig


@dataclasses.dataclass(frozen=True)
class KPlanesConfig(WavePlanesConfig):
    """K-Planes hyper-parameters (the wavelet settings of the parent class are unused)."""

    resolution: tuple[int, ...] = (64, 64, 64, 25)
    n_features: int = 32
    multiscale: tuple[int, ...] = (1, 2, 4, 8)
    time_smoothness: float = 0.01
    time_l1: float = 1e-4

    @classmethod
    def fast_settings(cls, scene: Scene, steps: int) -> dict:
        """As WavePlanes' fast preset, the finest scale matching its planes: base = side / 8, 8 features
        per scale (the same 32 features in total as WavePlanes' 2 scales x 16)."""
        settings = WavePlanesConfig.fast_settings(scene, steps)
        side = settings["resolution"][0]
        settings.update(resolution=(side // 8, side // 8, side // 8, 32), n_features=8)
        return settings

    def objective(self, dynamic: bool) -> dict:
        if self.directional_sst:
            raise ValueError("directional_sst acts on wavelet bands; K-Planes stores its planes directly")
        return super().objective(dynamic)

    def build_field(self, scene: Scene, key):
        return kplanes_field(scene.bbox, self.resolution, key=key, n_features=self.n_features,
                             multiscale=self.multiscale, dynamic=scene.times is not None,
                             decoder_width=self.decoder_width, decoder_layers=self.decoder_layers,
                             density_shift=self.density_shift)


class KPlanesRun(PlaneRun):
    """A K-Planes run."""

    name = "kplanes"
