"""TensoRF's vector-matrix (VM) radiance field (Chen et al., ECCV 2022).

A 3-D feature grid is factorised into three plane x line products, one per axis
pair: plane (x, y) x line z, plane (x, z) x line y, plane (y, z) x line x.
Density sums the density components; appearance concatenates the appearance
components, projects them with a shared basis matrix and decodes colour with a
small MLP on the features, the view direction and their positional encodings.

A run grows the grid (TensoRF upsamples it several times). The field is stored padded: its
planes and lines have a fixed *capacity* (the final grid) and the leaf ``reso`` says how many
grid points per axis are in use, so :meth:`TensoRFVM.upsample` changes values and ``reso``, not
shapes, and the jitted training step is compiled once for the whole run.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .grid import padded, positional_encoding, resample_line, resample_plane, sample_line, sample_plane
from .mlp import MLP

PLANE_AXES = ((0, 1), (0, 2), (1, 2))
LINE_AXES = (2, 1, 0)


def resolution_from_voxels(n_voxels: int, aabb) -> np.ndarray:
    """Per-axis grid resolution with ~n_voxels cubic voxels filling the box (TensoRF's N_to_reso)."""
    size = np.asarray(aabb[1]) - np.asarray(aabb[0])
    voxel = (np.prod(size) / n_voxels) ** (1.0 / 3.0)
    return np.maximum((size / voxel + 1e-6).astype(np.int64), 2)


def _init_vm(reso, capacity, components, key, scale=0.1):
    """Random planes and lines on ``reso`` points per axis, zero-padded to ``capacity``."""
    keys = jax.random.split(key, 6)
    planes = tuple(padded(scale * jax.random.normal(keys[i], (int(reso[a]), int(reso[b]), r)),
                          (int(capacity[a]), int(capacity[b]), r))
                   for i, ((a, b), r) in enumerate(zip(PLANE_AXES, components)))
    lines = tuple(padded(scale * jax.random.normal(keys[3 + i], (int(reso[c]), r)), (int(capacity[c]), r))
                  for i, (c, r) in enumerate(zip(LINE_AXES, components)))
    return planes, lines


def _vm_components(planes, lines, xn, reso):
    """Per-mode products plane(xn[a, b]) * line(xn[c]) on grids of ``reso`` points in use: list of (P, R_i)."""
    return [sample_plane(p, xn[:, list(ab)], size=(reso[ab[0]], reso[ab[1]])) * sample_line(l, xn[:, c], size=reso[c])
            for p, l, ab, c in zip(planes, lines, PLANE_AXES, LINE_AXES)]


def _plane_mask(shape, size):
    """(A, B, 1) True on the leading ``size`` (2,) corner of a padded plane of ``shape``."""
    return ((jnp.arange(shape[0]) < size[0])[:, None] & (jnp.arange(shape[1]) < size[1])[None, :])[..., None]


def masked_mean(x, mask):
    """Mean of ``x`` over the entries where ``mask`` (broadcast to x) is True."""
    mask = jnp.broadcast_to(mask, x.shape)
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


class TensoRFVM(eqx.Module):
    """The VM field. Call ``density(x)`` and ``rgb(x, d)``; all inputs world-space (P, 3)."""

    density_planes: tuple
    density_lines: tuple
    app_planes: tuple
    app_lines: tuple
    basis: jax.Array
    mlp: MLP
    aabb: jax.Array
    reso: jax.Array  # (3,) int32 grid points per axis in use (the arrays may be larger: see the module)
    density_shift: float = eqx.field(static=True)
    density_activation: str = eqx.field(static=True)
    distance_scale: float = eqx.field(static=True)
    view_pe: int = eqx.field(static=True)
    feat_pe: int = eqx.field(static=True)

    def __init__(self, aabb, reso, *, key, capacity=None, density_components=(16, 16, 16),
                 app_components=(48, 48, 48), app_dim=27, view_pe=2, feat_pe=2, mlp_width=128, density_shift=-10.0,
                 distance_scale=25.0, density_activation="softplus"):
        """Args:
            aabb: (2, 3) box the grid spans. reso: (3,) grid points per axis.
            key: PRNG key. capacity: (3,) points per axis the arrays hold, >= reso (default: reso),
                so that the grid can grow to it without changing shapes.
            Other arguments: TensoRF's names and defaults (Blender config).
        """
        reso = np.asarray(reso, dtype=np.int64)
        capacity = reso if capacity is None else np.asarray(capacity, dtype=np.int64)
        if np.any(capacity < reso):
            raise ValueError(f"capacity {capacity.tolist()} is smaller than the resolution {reso.tolist()}")
        k1, k2, k3, k4 = jax.random.split(key, 4)
        self.aabb = jnp.asarray(aabb, dtype=jnp.float32)
        self.reso = jnp.asarray(reso, dtype=jnp.int32)
        self.density_planes, self.density_lines = _init_vm(reso, capacity, density_components, k1)
        self.app_planes, self.app_lines = _init_vm(reso, capacity, app_components, k2)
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
        """(3,) grid points per axis in use (a NumPy array: not inside a traced function)."""
        return np.asarray(self.reso, dtype=np.int64)

    @property
    def capacity(self) -> np.ndarray:
        """(3,) grid points per axis the arrays hold (the largest resolution without new shapes)."""
        return np.array([self.density_lines[2].shape[0], self.density_lines[1].shape[0],
                         self.density_lines[0].shape[0]])

    def voxel_size(self):
        """Mean side of a voxel in world units (traced: the grid may grow inside a compiled step)."""
        aabb = jax.lax.stop_gradient(self.aabb)
        return jnp.mean((aabb[1] - aabb[0]) / (self.reso - 1).astype(aabb.dtype))

    def plane_masks(self, planes) -> tuple:
        """(A, B, 1) masks of the points in use of each of ``planes`` (this field's density or app planes)."""
        return tuple(_plane_mask(p.shape, (self.reso[a], self.reso[b])) for p, (a, b) in zip(planes, PLANE_AXES))

    def line_masks(self, lines) -> tuple:
        """(L, 1) masks of the points in use of each of ``lines``."""
        return tuple((jnp.arange(l.shape[0]) < self.reso[c])[:, None] for l, c in zip(lines, LINE_AXES))

    def normalize(self, x):
        """World points (P, 3) -> grid coordinates in [-1, 1]."""
        aabb = jax.lax.stop_gradient(self.aabb)
        return (x - aabb[0]) / (aabb[1] - aabb[0]) * 2.0 - 1.0

    def density(self, x):
        """Volume density (P,) per world unit: act(features [+ shift]) * distance_scale.

        ``act`` is softplus with the shift (Blender config) or relu without it (LLFF config).
        """
        comps = _vm_components(self.density_planes, self.density_lines, self.normalize(x), self.reso)
        feature = sum(c.sum(-1) for c in comps)
        if self.density_activation == "relu":
            return jax.nn.relu(feature) * self.distance_scale
        return jax.nn.softplus(feature + self.density_shift) * self.distance_scale

    def rgb(self, x, d):
        """Colour (P, 3) in [0, 1] at points x (P, 3) seen along unit directions d (P, 3)."""
        comps = _vm_components(self.app_planes, self.app_lines, self.normalize(x), self.reso)
        feat = jnp.concatenate(comps, -1) @ self.basis
        inputs = [feat, d]
        if self.feat_pe:
            inputs.append(positional_encoding(feat, self.feat_pe))
        if self.view_pe:
            inputs.append(positional_encoding(d, self.view_pe))
        return jax.nn.sigmoid(self.mlp(jnp.concatenate(inputs, -1)))

    def upsample(self, reso) -> "TensoRFVM":
        """Same field on a finer (or coarser) grid of (3,) points per axis, bilinearly resampled (corners
        aligned). Within the capacity the shapes stay, so a compiled step still serves; beyond it the
        arrays grow to ``reso`` (new shapes)."""
        reso = np.asarray(reso, dtype=np.int64)
        if np.any(reso < 2):
            raise ValueError(f"a grid needs at least 2 points per axis, not {reso.tolist()}")
        cap = np.maximum(self.capacity, reso)
        old, new = self.reso, jnp.asarray(reso, dtype=jnp.int32)
        def planes(ps):
            return tuple(resample_plane(padded(p, (int(cap[a]), int(cap[b]), p.shape[-1])), old[jnp.array((a, b))],
                                        new[jnp.array((a, b))]) for p, (a, b) in zip(ps, PLANE_AXES))
        def lines(ls):
            return tuple(resample_line(padded(l, (int(cap[c]), l.shape[-1])), old[c], new[c])
                         for l, c in zip(ls, LINE_AXES))
        return eqx.tree_at(lambda f: (f.density_planes, f.density_lines, f.app_planes, f.app_lines, f.reso), self,
                           (planes(self.density_planes), lines(self.density_lines),
                            planes(self.app_planes), lines(self.app_lines), new))

    def shrink(self, new_aabb, capacity=None) -> "TensoRFVM":
        """Crop the grid to the grid points covering ``new_aabb`` (exact: no resampling), in arrays of
        ``capacity`` (3,) points per axis (default: just the cropped grid; new shapes either way).

        The new box snaps outwards to grid points, so every value is kept as it was.
        """
        aabb = np.asarray(self.aabb, dtype=np.float64)
        reso = self.resolution
        unit = (aabb[1] - aabb[0]) / (reso - 1)
        lo = np.clip(np.floor((np.asarray(new_aabb[0]) - aabb[0]) / unit).astype(int), 0, reso - 2)
        hi = np.clip(np.ceil((np.asarray(new_aabb[1]) - aabb[0]) / unit).astype(int), lo + 1, reso - 1)
        cropped = hi - lo + 1
        cap = cropped if capacity is None else np.maximum(np.asarray(capacity, dtype=np.int64), cropped)
        def planes(ps):
            return tuple(padded(p[lo[a]:hi[a] + 1, lo[b]:hi[b] + 1], (int(cap[a]), int(cap[b]), p.shape[-1]))
                         for p, (a, b) in zip(ps, PLANE_AXES))
        def lines(ls):
            return tuple(padded(l[lo[c]:hi[c] + 1], (int(cap[c]), l.shape[-1])) for l, c in zip(ls, LINE_AXES))
        snapped = np.stack([aabb[0] + lo * unit, aabb[0] + hi * unit]).astype(np.float32)
        return eqx.tree_at(lambda f: (f.density_planes, f.density_lines, f.app_planes, f.app_lines, f.aabb, f.reso),
                           self, (planes(self.density_planes), lines(self.density_lines),
                                  planes(self.app_planes), lines(self.app_lines), jnp.asarray(snapped),
                                  jnp.asarray(cropped, dtype=jnp.int32)))


def density_l1(field: TensoRFVM):
    """TensoRF's density L1: mean |plane| + mean |line| summed over the three modes (points in use only)."""
    return sum(masked_mean(jnp.abs(p), pm) + masked_mean(jnp.abs(l), lm)
               for p, l, pm, lm in zip(field.density_planes, field.density_lines,
                                       field.plane_masks(field.density_planes), field.line_masks(field.density_lines)))


def plane_tv(planes, masks=None):
    """TensoRF's TVLoss on (A, B, R) planes: 2 (mean squared difference along A + along B), summed;
    with ``masks`` ((A, B, 1) each, :meth:`TensoRFVM.plane_masks`) over the points in use only."""
    if masks is None:
        masks = tuple(jnp.ones(p.shape[:2] + (1,), bool) for p in planes)
    return sum(2.0 * (masked_mean(jnp.square(p[1:] - p[:-1]), m[1:] & m[:-1])
                      + masked_mean(jnp.square(p[:, 1:] - p[:, :-1]), m[:, 1:] & m[:, :-1]))
               for p, m in zip(planes, masks))
