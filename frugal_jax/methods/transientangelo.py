"""Transientangelo (Luo, Malik and Lindell, 2024) and the baselines of its benchmark.

All five share :class:`frugal_jax.methods.surface.SurfaceRun`; they differ in their field,
supervision and loss weights, taken from Transientangelo's configs for simulated scenes:

* **transientangelo** (``transient-neuralangelo-blender*.yaml``): NeuS SDF; HDR transient loss 1,
  reflectivity 3e-3 (2e-2, 6e-3, 5e-3, 5e-3 at 10, 50, 150, 300 photons per pixel), space carving
  7e-3, weight variance on unseen-pose patches 1e-3, sparsity 3e-7 with scale 100, eikonal 1e-5.
* **neuralangelo**: NeuS SDF on the integrated gamma-2.2 images, L1 colour loss and eikonal 0.1
  (the paper's baseline; Neuralangelo's curvature term and numerical gradients are left out).
* **regnerf** (``regnerf-baseline-blender.yaml``): neuralangelo plus RegNeRF's depth smoothness
  1e-3 on 8 x 8 patches of unseen cameras and sample-space annealing over the first 256 steps.
* **monosdf** (MonoSDF-M): neuralangelo plus depth (0.1, scale- and shift-invariant) and normal
  (0.05) priors from the transients: log-matched-filter depth, finite-difference normals, masked
  to pixels with signal.
* **transientnerf** (``transient-nerf-blender.yaml``): a hash-grid density field, the HDR transient
  loss and space carving 7e-3, AdamW lr 1e-3 (1e-2 in the fast preset); its mesh is the density's
  level 50. Its density starts near exp(-4) per metre, so the pulse reaches the surface at step 0.
"""

from __future__ import annotations

import dataclasses

from .surface import SurfaceConfig, SurfaceRun

#: Reflectivity weight at each photon level (the configs transient-neuralangelo-blender{10,50,150,300}.yaml).
LOW_PHOTON_REFLECTIVITY = {10: 2e-2, 50: 6e-3, 150: 5e-3, 300: 5e-3}

@dataclasses.dataclass(frozen=True)
class TransientangeloConfig(SurfaceConfig):
    """Transientangelo: the SurfaceConfig defaults are its settings."""

    @classmethod
    def reflectivity_weight(cls, cfg, photons: float) -> float:
        return LOW_PHOTON_REFLECTIVITY.get(int(photons), cfg.w_reflectivity) if photons else cfg.w_reflectivity


@dataclasses.dataclass(frozen=True)
class NeuralangeloConfig(SurfaceConfig):
    """Image-only NeuS: L1 on the integrated gamma images and eikonal 0.1; no transient terms."""

    supervision: str = "image"
    w_image: float = 1.0
    w_eikonal: float = 0.1
    w_reflectivity: float = 0.0
    w_space_carving: float = 0.0
    w_weight_variance: float = 0.0
    w_sparsity: float = 0.0


@dataclasses.dataclass(frozen=True)
class RegNeRFConfig(NeuralangeloConfig):
    """Neuralangelo plus unseen-patch depth smoothness and sample-space annealing."""

    w_depth_smoothness: float = 1e-3
    anneal_steps: int = 256


@dataclasses.dataclass(frozen=True)
class MonoSDFConfig(NeuralangeloConfig):
    """Neuralangelo plus depth and normal priors derived from the transients."""

    w_mono_depth: float = 0.1
    w_mono_normal: float = 0.05


@dataclasses.dataclass(frozen=True)
class TransientNeRFConfig(SurfaceConfig):
    """Density field with the transient loss and space carving."""

    field: str = "density"
    lr: float = 1e-3
    warmup_steps: int = 1
    w_reflectivity: float = 0.0
    w_weight_variance: float = 0.0
    w_sparsity: float = 0.0
    w_eikonal: float = 0.0
    # sigma starts near exp(-4) = 0.018 per metre. At the MLP's zero bias (sigma near 1) the 4 m between
    # near and far absorb the pulse before it reaches the surface, and the loss stays flat (built-in
    # scene, 2 views, 10 ppp, 500 fast steps at lr 1e-2: transient IoU 4e-6 at bias 0, 0.30 at -4).
    density_bias: float = -4.0

    @classmethod
    def fast_settings(cls, scene, steps: int) -> dict:
        """SurfaceConfig's CPU settings with Transientangelo's lr 1e-2: at the code's 1e-3 the density
        field hardly moves in a few hundred steps (same run as above: transient IoU 0.013 at 1e-3)."""
        return {**SurfaceConfig.fast_settings(scene, steps), "lr": 1e-2}


class TransientangeloRun(SurfaceRun):
    name = "transientangelo"


class NeuralangeloRun(SurfaceRun):
    name = "neuralangelo"


class RegNeRFRun(SurfaceRun):
    name = "regnerf"


class MonoSDFRun(SurfaceRun):
    name = "monosdf"


class TransientNeRFRun(SurfaceRun):
    name = "transientnerf"


#: The image baselines run Transientangelo's SurfaceRun code unchanged (steps, sharding, checkpoints);
#: only their configs differ. Tests of that code cover them through the method named here.
SAME_RUN_AS = {"neuralangelo": "transientangelo", "regnerf": "transientangelo", "monosdf": "transientangelo"}

#: name -> (config, run) of the methods of this module, for the registry.
SURFACE_METHODS = {"transientangelo": (TransientangeloConfig, TransientangeloRun),
                   "neuralangelo": (NeuralangeloConfig, NeuralangeloRun),
                   "regnerf": (RegNeRFConfig, RegNeRFRun),
                   "monosdf": (MonoSDFConfig, MonoSDFRun),
                   "transientnerf": (TransientNeRFConfig, TransientNeRFRun)}
