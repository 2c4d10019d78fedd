"""Plane-factorised fields (K-Planes, WavePlanes): a point's features fuse bilinear lookups in 2-D planes.

A static scene uses the three space planes xy, xz, yz; a dynamic one six planes over
(x, y, z, t) in the order of the K-Planes / WavePlanes code: xy, xz, xt, yz, yt, zt
(space planes 0, 1, 3; space-time planes 2, 4, 5). A plane over axes (a, b) is stored
channels-last as (n_a, n_b, F): its first axis samples coordinate a and its second
coordinate b, so a space-time plane is (n_space, n_time, F) and time runs along axis 1.
(The WavePlanes code allocates its space-time planes as (space, time) but samples them
with ``grid_sample``, whose x coordinate indexes the *last* axis, so the space
coordinate lands on the time axis; here the axes are explicit and tested.)

Features of each scale are fused across planes (:data:`FUSIONS`) and concatenated
across scales, then a linear decoder (K-Planes' ``linear_decoder``) maps them to
density and, with a view-dependent basis, to colour.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..math import trunc_exp
from .grid import sample_plane
from .mlp import MLP

#: Axis pairs of the dynamic planes (coordinate 3 is time), in the code's order.
DYNAMIC_AXES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
#: Axis pairs of the static planes.
STATIC_AXES = ((0, 1), (0, 2), (1, 2))
#: Feature fusion schemes (WavePlanes): Hadamard product, zero-value-masked and zero-value-averaged products.
FUSIONS = ("hp", "zmm", "zam")
#: How the static part replaces each space-time plane: by the identity (the WavePlanes paper: every
#: space-time coefficient zeroed) or by the plane's own median / mean over time (see :func:`time_reduced`).
STATIC_REDUCTIONS = ("identity", "median", "mean")


def plane_axes(dynamic: bool) -> tuple:
    """The axis pairs of a dynamic (6 planes) or static (3 planes) field."""
    return DYNAMIC_AXES if dynamic else STATIC_AXES


def time_plane_ids(axes) -> tuple[int, ...]:
    """Indices of the planes that involve time (coordinate 3)."""
    return tuple(i for i, ab in enumerate(axes) if 3 in ab)


def space_plane_ids(axes) -> tuple[int, ...]:
    """Indices of the space-only planes."""
    return tuple(i for i, ab in enumerate(axes) if 3 not in ab)


def _product(features):
    return math.prod(features[1:], start=features[0])


def fuse_hp(space, time):
    """Hadamard product of every plane's features (K-Planes, WavePlanes 'HP')."""
    return _product(list(space) + list(time))


def fuse_zmm(space, time):
    """Zero-value masked multiplication (WavePlanes 'ZMM').

    Space-time features that are exactly 0 act as the identity in the product, unless all
    space-time planes agree on 0 at that point, where the fused feature is 0.
    """
    zero = [f == 0.0 for f in time]
    gated = _product([jnp.where(z, 1.0, f) for z, f in zip(zero, time)])
    agreed = _product([z.astype(gated.dtype) for z in zero])
    return _product(list(space)) * gated * (1.0 - agreed)


def fuse_zam(space, time):
    """Zero-value averaged multiplication (WavePlanes 'ZAM'): the product of all planes times
    the mean of the space-time features."""
    return fuse_hp(space, time) * (sum(time) / len(time))


def fuse(scheme: str, space, time):
    """Fuse per-plane features (lists of (P, F)) with ``scheme``; static fields (no time planes) multiply."""
    if not time:
        return _product(list(space))
    if scheme == "hp":
        return fuse_hp(space, time)
    if scheme == "zmm":
        return fuse_zmm(space, time)
    if scheme == "zam":
        return fuse_zam(space, time)
    raise ValueError(f"unknown fusion {scheme!r}; use one of {FUSIONS}")


def check_fusion(scheme: str) -> str:
    if scheme not in FUSIONS:
        raise ValueError(f"unknown fusion {scheme!r}; use one of {FUSIONS}")
    return scheme


class LinearDecoder(eqx.Module):
    """K-Planes' linear decoder: density = trunc_exp(w . f + shift); colour = sigmoid(B(d) f).

    ``B(d)`` is a (3, D) basis predicted from the view direction (mapped to [0, 1]) by a ReLU
    MLP, so colour stays linear in the features. K-Planes' shift is -1 (``trunc_exp(x - 1)``).
    """

    sigma: eqx.nn.Linear
    basis: MLP
    n_features: int = eqx.field(static=True)
    density_shift: float = eqx.field(static=True)

    def __init__(self, n_features: int, *, width: int = 128, hidden_layers: int = 4, density_shift: float = -1.0,
                 key):
        """Args: n_features D; width and hidden_layers of the basis MLP (the code: 128, 4); the
        density pre-activation shift; key."""
        k1, k2 = jax.random.split(key)
        self.sigma = eqx.nn.Linear(n_features, 1, key=k1)
        self.basis = MLP(3, width, 3 * n_features, depth=hidden_layers + 1, key=k2)
        self.n_features = int(n_features)
        self.density_shift = float(density_shift)

    def density(self, feat):
        """(P, D) -> (P,) density per world unit."""
        return trunc_exp((feat @ self.sigma.weight.T + self.sigma.bias)[:, 0] + self.density_shift)

    def rgb(self, feat, d):
        """(P, D) features, (P, 3) unit directions -> (P, 3) colour in [0, 1]."""
        basis = self.basis((d + 1.0) * 0.5).reshape(-1, 3, self.n_features)
        return jax.nn.sigmoid(jnp.einsum("pcf,pf->pc", basis, feat))


def normalize_points(x, aabb, t=None):
    """World points (P, 3) (and times (P,) in [0, 1]) -> coordinates in [-1, 1], (P, 3) or (P, 4)."""
    box = jax.lax.stop_gradient(aabb)
    xn = (x - box[0]) / (box[1] - box[0]) * 2.0 - 1.0
    if t is None:
        return xn
    return jnp.concatenate([xn, (jnp.asarray(t, xn.dtype) * 2.0 - 1.0)[:, None]], axis=-1)


def plane_features(planes, axes, coords, fusion: str):
    """Fused features (P, F) of one scale: ``planes`` (n_a, n_b, F) per axis pair, ``coords`` (P, 3 or 4)."""
    feats = [sample_plane(p, coords[:, list(ab)]) for p, ab in zip(planes, axes)]
    space = [feats[i] for i in space_plane_ids(axes)]
    time = [feats[i] for i in time_plane_ids(axes)]
    return fuse(fusion, space, time)


class PlaneField(eqx.Module):
    """Planes at one or more scales with a linear decoder; call ``density(x, t)`` and ``rgb(x, d, t)``.

    Attributes:
        planes: per scale, a tuple of (n_a, n_b, F) planes in the order of ``axes``.
        decoder: the LinearDecoder on the scales' concatenated features.
        aabb: (2, 3) box the planes span.
        axes: static axis pairs (:data:`DYNAMIC_AXES` or :data:`STATIC_AXES`).
        fusion: static fusion scheme.
    """

    planes: tuple
    decoder: LinearDecoder
    aabb: jax.Array
    axes: tuple = eqx.field(static=True)
    fusion: str = eqx.field(static=True)

    @property
    def dynamic(self) -> bool:
        return len(self.axes) == 6

    def features(self, x, t=None):
        """Concatenated features (P, F x scales) at world points x (P, 3) and times t (P,) in [0, 1]."""
        if self.dynamic and t is None:
            raise ValueError("a dynamic plane field needs times t (P,) in [0, 1]")
        coords = normalize_points(x, self.aabb, t if self.dynamic else None)
        return jnp.concatenate([plane_features(s, self.axes, coords, self.fusion) for s in self.planes], -1)

    def density(self, x, t=None):
        """Density (P,) per world unit."""
        return self.decoder.density(self.features(x, t))

    def rgb(self, x, d, t=None):
        """Colour (P, 3) at points x seen along unit directions d."""
        return self.decoder.rgb(self.features(x, t), d)

    def density_and_features(self, x, t=None):
        """Density (P,) and the features (P, D) it came from (the renderer reuses them for colour)."""
        feat = self.features(x, t)
        return self.decoder.density(feat), feat

    def rgb_from_features(self, feat, d):
        """Colour (P, 3) from features (P, D) and unit directions (P, 3)."""
        return self.decoder.rgb(feat, d)

    def feature_planes(self) -> tuple:
        """The planes the regularisers act on (per scale, per axis pair)."""
        return self.planes

    def time_l1(self):
        """K-Planes' L1 on the space-time planes: mean |1 - plane| summed over planes and scales."""
        ids = time_plane_ids(self.axes)
        return sum(jnp.mean(jnp.abs(1.0 - s[i])) for s in self.planes for i in ids)

    def static_only(self, reduce: str = "identity") -> "PlaneField":
        """The static part: the same field with every space-time plane made constant in time by
        :func:`time_reduced` (``"identity"``: ones, the papers' split)."""
        ids = set(time_plane_ids(self.axes))
        planes = tuple(tuple(time_reduced(p, reduce) if i in ids else p for i, p in enumerate(s)) for s in self.planes)
        return eqx.tree_at(lambda f: f.planes, self, planes)


def check_static_reduction(reduce: str) -> str:
    if reduce not in STATIC_REDUCTIONS:
        raise ValueError(f"unknown static split {reduce!r}; use one of {STATIC_REDUCTIONS}")
    return reduce


def time_reduced(plane, reduce: str):
    """A space-time plane (n_space, n_time, F) replaced by a plane constant along time.

    ``"identity"`` gives ones. ``"median"`` and ``"mean"`` give each (space point, feature)'s
    median or mean over time. Why not only the identity: a product of planes has a gauge
    freedom. A space-time plane may carry a factor constant in time (say 0.7 on the xt plane
    at some x) that the space planes compensate (1 / 0.7 on xy at that x); the full field is the
    same, but setting that plane to 1 rescales every static point at that x. The temporal
    median is gauge-free: it keeps time-constant factors, so content that never moves renders
    as in the full field, and it takes the value a plane holds most of the time, so content that
    passes a point only briefly is dropped.
    """
    check_static_reduction(reduce)
    if reduce == "identity":
        return jnp.ones_like(plane)
    stat = jnp.median if reduce == "median" else jnp.mean
    return jnp.broadcast_to(stat(plane, axis=1, keepdims=True), plane.shape)


def init_planes(axes, resolution, n_features: int, key, space_range=(0.1, 0.5)):
    """One scale of planes: space planes U(space_range), space-time planes ones (the identity).

    Args:
        axes: axis pairs. resolution: (4,) points per coordinate (x, y, z, t). n_features: F. key.

    Returns:
        tuple of (n_a, n_b, F) float32 planes.
    """
    keys = jax.random.split(key, len(axes))
    planes = []
    for (a, b), k in zip(axes, keys):
        shape = (int(resolution[a]), int(resolution[b]), n_features)
        if 3 in (a, b):
            planes.append(jnp.ones(shape, jnp.float32))
        else:
            planes.append(jax.random.uniform(k, shape, jnp.float32, *space_range))
    return tuple(planes)


def kplanes_field(aabb, resolution, *, key, n_features: int = 32, multiscale=(1, 2, 4, 8), dynamic: bool = True,
                  decoder_width: int = 128, decoder_layers: int = 4, density_shift: float = -1.0) -> PlaneField:
    """The K-Planes field: planes stored directly, space resolution x each multiscale factor
    (time resolution unchanged), Hadamard product, features concatenated across scales.

    Args:
        aabb: (2, 3) box. resolution: (4,) base points per coordinate (x, y, z, t); t ignored if static.
        key: PRNG key. n_features: F per scale. multiscale: factors on the space resolution.
        dynamic: six planes (else three). decoder_width, decoder_layers: the basis MLP.
        density_shift: the decoder's density pre-activation shift.
    """
    axes = plane_axes(dynamic)
    keys = jax.random.split(key, len(multiscale) + 1)
    base = np.asarray(resolution, dtype=np.int64)
    scales = []
    for m, k in zip(multiscale, keys[:-1]):
        res = np.concatenate([base[:3] * int(m), base[3:]])
        scales.append(init_planes(axes, res, n_features, k))
    decoder = LinearDecoder(n_features * len(multiscale), width=decoder_width, hidden_layers=decoder_layers,
                            density_shift=density_shift, key=keys[-1])
    return PlaneField(tuple(scales), decoder, jnp.asarray(aabb, jnp.float32), axes, "hp")
