"""TensoRF's vector-matrix (VM) radiance field (Chen et al., ECCV 2022).

A 3-D feature grid is factorised into three plane x line products, one per axis
pair: plane (x, y) x line z, plane (x, z) x line y, plane (y, z) x line x.
Density sums the density components; appearance concatenates the appearance
components, projects them with a shared basis matrix and decodes colour with a
small MLP on the features, the view direction and their positional encodings.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .grid import positional_encoding, resize_line, resize_plane, sample_line, sample_plane
from .mlp import MLP

PLANE_AXES = ((0, 1), (0, 2), (1, 2))
LINE_AXES = (2, 1, 0)


def resolution_from_voxels(n_voxels: int, aabb) -> np.ndarray:
    """Per-axis grid resolution with ~n_voxels cubic voxels filling the box (TensoRF's N_to_reso)."""
    size = np.asarray(aabb[1]) - np.asarray(aabb[0])
    voxel = (np.prod(size) / n_voxels) ** (1.0 / 3.0)
    return np.maximum((size / voxel + 1e-6).astype(np.int64), 2)


def _init_vm(reso, components, key, scale=0.1):
    keys = jax.random.split(key, 6)
    planes = tuple(scale * jax.random.normal(keys[i], (int(reso[a]), int(reso[b]), r))
                   for i, ((a, b), r) in enumerate(zip(PLANE_AXES, components)))
    lines = tuple(scale * jax.random.normal(keys[3 + i], (int(reso[c]), r))
                  for i, (c, r) in enumerate(zip(LINE_AXES, components)))
    return planes, lines


def _vm_components(planes, lines, xn):
    """Per-mode products plane(xn[a, b]) * line(xn[c]): list of (P, R_i)."""
    return [sample_plane(p, xn[:, list(ab)]) * sample_line(l, xn[:, c])
            for p, l, ab, c in zip(planes, lines, PLANE_AXES, LINE_AXES)]


class TensoRFVM(eqx.Module):
    """The VM field. Call ``density(x)`` and ``rgb(x, d)``; all inputs world-space (P, 3)."""

    density_planes: tuple
    density_lines: tuple
    app_planes: tuple
    app_lines: tuple
    basis: jax.Array
    mlp: MLP
    aabb: jax.Array
    density_shift: float = eqx.field(static=True)
    density_activation: str = eqx.field(static=True)
    distance_scale: float = eqx.field(static=True)
    view_pe: int = eqx.field(static=True)
    feat_pe: int = eqx.field(static=True)

    def __init__(self, aabb, reso, *, key, density_components=(16, 16, 16), app_components=(48, 48, 48),
                 app_dim=27, view_pe=2, feat_pe=2, mlp_width=128, density_shift=-10.0, distance_scale=25.0, density_activation="softplus"):
        """Args:
            aabb: (2, 3) box the grid spans. reso: (3,) grid points per axis.
            key: PRNG key. Other arguments: TensoRF's names and defaults (Blender config).
        """
        k1, k2, k3, k4 = jax.random.split(key, 4)
        self.aabb = jnp.asarray(aabb, dtype=jnp.float32)
        self.density_planes, self.density_lines = _init_vm(reso, density_components, k1)
        self.app_planes, self.app_lines = _init_vm(reso, app_components, k2)
        n_app = sum(app_components)
        bound = 1.0 / np.sqrt(n_app)
        self.basis = jax.random.uniform(k3, (n_app, app_dim), minval=-bound, maxval=bound)
        mlp_in = 3 + app_dim + 2 * view_pe * 3 + 2 * feat_pe * app_dim
        self.mlp = MLP(mlp_in, mlp_width, 3, depth=3, key=k4)
        self.density_shift, self.distance_scale = float(density_shift), float(distance_scale)
        self.view_pe, self.feat_pe = int(view_pe), int(feat_pe)
        if density_activation not in ("softplus", "relu"):
            raise ValueError(f"density_activation must be 'softplus' or 'relu', not {density_activation!r}")
        self.density_activation = density_activation

    @property
    def resolution(self) -> np.ndarray:
        """(3,) grid points per axis."""
        return np.array([self.density_lines[2].shape[0], self.density_lines[1].shape[0],
                         self.density_lines[0].shape[0]])

    def normalize(self, x):
        """World points (P, 3) -> grid coordinates in [-1, 1]."""
        aabb = jax.lax.stop_gradient(self.aabb)
        return (x - aabb[0]) / (aabb[1] - aabb[0]) * 2.0 - 1.0

    def density(self, x):
        """Volume density (P,) per world unit: act(features [+ shift]) * distance_scale.

        ``act`` is softplus with the shift (Blender config) or relu without it (LLFF config).
        """
        comps = _vm_components(self.density_planes, self.density_lines, self.normalize(x))
        feature = sum(c.sum(-1) for c in comps)
        if self.density_activation == "relu":
            return jax.nn.relu(feature) * self.distance_scale
        return jax.nn.softplus(feature + self.density_shift) * self.distance_scale

    def rgb(self, x, d):
        """Colour (P, 3) in [0, 1] at points x (P, 3) seen along unit directions d (P, 3)."""
        comps = _vm_components(self.app_planes, self.app_lines, self.normalize(x))
        feat = jnp.concatenate(comps, -1) @ self.basis
        inputs = [feat, d]
        if self.feat_pe:
            inputs.append(positional_encoding(feat, self.feat_pe))
        if self.view_pe:
            inputs.append(positional_encoding(d, self.view_pe))
        return jax.nn.sigmoid(self.mlp(jnp.concatenate(inputs, -1)))

    def upsample(self, reso) -> "TensoRFVM":
        """Same field on a finer (or coarser) grid of (3,) points per axis, bilinearly resampled."""
        reso = [int(r) for r in reso]
        def planes(ps):
            return tuple(resize_plane(p, reso[a], reso[b]) for p, (a, b) in zip(ps, PLANE_AXES))
        def lines(ls):
            return tuple(resize_line(l, reso[c]) for l, c in zip(ls, LINE_AXES))
        return eqx.tree_at(lambda f: (f.density_planes, f.density_lines, f.app_planes, f.app_lines), self,
                           (planes(self.density_planes), lines(self.density_lines),
                            planes(self.app_planes), lines(self.app_lines)))

    def shrink(self, new_aabb) -> "TensoRFVM":
        """Crop the grid to the grid points covering ``new_aabb`` (exact: no resampling).

        The new box snaps outwards to grid points, so every value is kept as it was.
        """
        aabb = np.asarray(self.aabb, dtype=np.float64)
        reso = self.resolution
        unit = (aabb[1] - aabb[0]) / (reso - 1)
        lo = np.clip(np.floor((np.asarray(new_aabb[0]) - aabb[0]) / unit).astype(int), 0, reso - 2)
        hi = np.clip(np.ceil((np.asarray(new_aabb[1]) - aabb[0]) / unit).astype(int), lo + 1, reso - 1)
        def planes(ps):
            return tuple(p[lo[a]:hi[a] + 1, lo[b]:hi[b] + 1] for p, (a, b) in zip(ps, PLANE_AXES))
        def lines(ls):
            return tuple(l[lo[c]:hi[c] + 1] for l, c in zip(ls, LINE_AXES))
        snapped = np.stack([aabb[0] + lo * unit, aabb[0] + hi * unit]).astype(np.float32)
        return eqx.tree_at(lambda f: (f.density_planes, f.density_lines, f.app_planes, f.app_lines, f.aabb), self,
                           (planes(self.density_planes), lines(self.density_lines),
                            planes(self.app_planes), lines(self.app_lines), jnp.asarray(snapped)))


def density_l1(field: TensoRFVM):
    """TensoRF's density L1: mean |plane| + mean |line| summed over the three modes."""
    return sum(jnp.mean(jnp.abs(p)) + jnp.mean(jnp.abs(l))
               for p, l in zip(field.density_planes, field.density_lines))


def plane_tv(planes):
    """TensoRF's TVLoss on (A, B, R) planes: 2 (mean squared difference along A + along B), summed."""
    return sum(2.0 * (jnp.mean(jnp.square(p[1:] - p[:-1])) + jnp.mean(jnp.square(p[:, 1:] - p[:, :-1])))
               for p in planes)
