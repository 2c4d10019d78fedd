"""WavePlanes (Azzarelli et al.): K-Planes whose planes are stored as 2-D wavelet coefficients.

Each plane's feature signal (F, n_a, n_b) is held as a :func:`frugal_jax.wavelets.wavedec2`
coefficient list ``[cA_J, (cH_J, cV_J, cD_J), ..., (cH_1, cV_1, cD_1)]``. Every array is stored
divided by its level's scale ``k`` and multiplied back when decoding, which scales that
level's effective learning rate by k^2 (the code's ``coef_scaler``: 1 for cA, then 0.8 / 0.6 /
0.4 / 0.2 from the coarsest detail level to the finest). Decoding by the inverse DWT gives
two feature planes per plane: the *fine* one from all levels and the *coarse* one
(half the size) without the finest detail level; their fused features are concatenated.

Space-time planes hold the coefficients of (plane - 1): zero coefficients decode to the
identity plane 1, so zeroing every space-time coefficient leaves what the space planes
explain (the paper's static split, :meth:`WavePlanes.static_only`), and an L1 penalty on them
prefers a static explanation. The split can also replace each decoded space-time plane by its
median over time, which is free of the product's gauge (:func:`.planes.time_reduced`).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import wavelets
from .planes import LinearDecoder, PlaneField, check_fusion, check_static_reduction, plane_axes, time_plane_ids

#: The code's ``coef_scaler`` for J detail levels, in wavedec2 order (cA, coarsest detail, ..., finest).
DEFAULT_LEVEL_SCALES = {1: (1.0, 0.4), 2: (1.0, 0.6, 0.4), 3: (1.0, 0.8, 0.6, 0.4), 4: (1.0, 0.8, 0.6, 0.4, 0.2)}


def level_scales(levels: int, scales=None) -> tuple[float, ...]:
    """Per-array scale k in wavedec2 order for ``levels`` detail levels (default: the code's)."""
    if scales is None:
        if levels not in DEFAULT_LEVEL_SCALES:
            raise ValueError(f"no default level scales for {levels} levels; pass level_scale "
                             f"(one per array, cA first): known {sorted(DEFAULT_LEVEL_SCALES)}")
        return DEFAULT_LEVEL_SCALES[levels]
    scales = tuple(float(s) for s in scales)
    if len(scales) != levels + 1 or min(scales) <= 0:
        raise ValueError(f"level_scale needs {levels + 1} positive values (cA, then coarsest to finest detail), "
                         f"got {scales}")
    return scales


def _quiet_wavedec2(x, wavelet: str, levels: int):
    """wavedec2 without the boundary-effect warning (planes smaller than the filter are fine under
    periodization; the code runs coif4 at 2 levels on 100-point time axes too)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wavelets.wavedec2(x, wavelet, level=levels)


def check_plane_size(n: int, levels: int, what: str) -> None:
    if n % (2 ** levels):
        raise ValueError(f"{what} resolution {n} must be divisible by 2^levels = {2 ** levels} "
                         "(each DWT level halves it)")


def encode_plane(signal, wavelet: str, levels: int, scales) -> list:
    """(F, n_a, n_b) signal -> stored coefficients: wavedec2 output, each level divided by its scale."""
    coeffs = _quiet_wavedec2(signal, wavelet, levels)
    out = [coeffs[0] / scales[0]]
    for k, detail in zip(scales[1:], coeffs[1:]):
        out.append(tuple(c / k for c in detail))
    return out


def true_coefficients(stored, scales) -> list:
    """Stored coefficients times their level scales (the wavedec2 layout of the signal)."""
    out = [stored[0] * scales[0]]
    for k, detail in zip(scales[1:], stored[1:]):
        out.append(tuple(c * k for c in detail))
    return out


def decode_plane(stored, wavelet: str, scales, offset: float) -> tuple:
    """Fine and coarse channels-last planes (n_a, n_b, F), (n_a / 2, n_b / 2, F) of one plane."""
    coeffs = true_coefficients(stored, scales)
    fine = wavelets.waverec2(coeffs, wavelet)
    coarse = wavelets.waverec2(coeffs[:-1], wavelet)
    return tuple(jnp.moveaxis(p, 0, -1) + offset for p in (fine, coarse))


class WavePlanes(eqx.Module):
    """The WavePlanes field. Call ``density(x, t)`` / ``rgb(x, d, t)``, or :meth:`decode` once and
    render the :class:`PlaneField` it returns (what the training step does).

    Attributes:
        coeffs: per plane, the stored coefficient list (each array (F, h, w)).
        decoder: LinearDecoder on 2 x F features (fine and coarse).
        aabb: (2, 3) box.
        axes, fusion, wavelet, scales: static settings (``scales``: k per array, wavedec2 order).
    """

    coeffs: tuple
    decoder: LinearDecoder
    aabb: jax.Array
    axes: tuple = eqx.field(static=True)
    fusion: str = eqx.field(static=True)
    wavelet: str = eqx.field(static=True)
    scales: tuple = eqx.field(static=True)

    def __init__(self, aabb, resolution, *, key, n_features: int = 64, levels: int = 2, wavelet: str = "coif4",
                 fusion: str = "hp", dynamic: bool = True, level_scale=None, decoder_width: int = 128,
                 decoder_layers: int = 4, density_shift: float = -1.0, space_range=(0.1, 0.5)):
        """Args:
            aabb: (2, 3) box. resolution: (4,) fine-plane points per coordinate (x, y, z, t), each
                divisible by 2^levels (t ignored when static).
            key: PRNG key. n_features: F. levels: DWT levels J. wavelet: a :mod:`frugal_jax.wavelets` name.
            fusion: "hp", "zmm" or "zam". dynamic: six planes (else the three space planes).
            level_scale: k per coefficient array (default :data:`DEFAULT_LEVEL_SCALES`).
            decoder_width, decoder_layers: the colour-basis MLP. density_shift: the decoder's density
                pre-activation shift. space_range: U(a, b) init of space planes.
        """
        self.axes = plane_axes(dynamic)
        self.fusion = check_fusion(fusion)
        self.wavelet = wavelets._check_name(wavelet)
        self.scales = level_scales(levels, level_scale)
        res = [int(r) for r in resolution]
        names = "xyzt"
        for i in range(4 if dynamic else 3):
            check_plane_size(res[i], levels, f"{names[i]}-axis")
        keys = jax.random.split(key, len(self.axes) + 1)
        coeffs = []
        for (a, b), k in zip(self.axes, keys[:-1]):
            shape = (n_features, res[a], res[b])
            if 3 in (a, b):  # identity plane: the signal (plane - 1) is zero
                signal = jnp.zeros(shape, jnp.float32)
            else:
                signal = jax.random.uniform(k, shape, jnp.float32, *space_range)
            coeffs.append(encode_plane(signal, self.wavelet, levels, self.scales))
        self.coeffs = tuple(coeffs)
        self.decoder = LinearDecoder(2 * n_features, width=decoder_width, hidden_layers=decoder_layers,
                                     density_shift=density_shift, key=keys[-1])
        self.aabb = jnp.asarray(aabb, jnp.float32)

    @property
    def levels(self) -> int:
        return len(self.scales) - 1

    @property
    def dynamic(self) -> bool:
        return len(self.axes) == 6

    def plane_offsets(self) -> tuple[float, ...]:
        """1 for space-time planes (coefficients of plane - 1), 0 for space planes."""
        ids = set(time_plane_ids(self.axes))
        return tuple(1.0 if i in ids else 0.0 for i in range(len(self.axes)))

    def decode(self) -> PlaneField:
        """The feature planes by inverse DWT: a two-scale PlaneField (fine, coarse)."""
        pairs = [decode_plane(c, self.wavelet, self.scales, off) for c, off in zip(self.coeffs, self.plane_offsets())]
        fine = tuple(p[0] for p in pairs)
        coarse = tuple(p[1] for p in pairs)
        return PlaneField((fine, coarse), self.decoder, self.aabb, self.axes, self.fusion)

    def density(self, x, t=None):
        return self.decode().density(x, t)

    def rgb(self, x, d, t=None):
        return self.decode().rgb(x, d, t)

    def feature_planes(self) -> tuple:
        return self.decode().planes

    def coefficients(self, plane: int) -> list:
        """The true (scaled back) wavedec2 coefficients of plane ``plane``."""
        return true_coefficients(self.coeffs[plane], self.scales)

    def time_l1(self):
        """L1 on the space-time coefficients: mean |c| per stored array, summed (the code's form)."""
        ids = time_plane_ids(self.axes)
        return sum(jnp.mean(jnp.abs(c)) for i in ids for c in jax.tree_util.tree_leaves(self.coeffs[i]))

    def time_detail_bands(self) -> list:
        """Every detail band (F, h, w) of the space-time planes (time along the last axis)."""
        ids = time_plane_ids(self.axes)
        return [c for i in ids for detail in self.coefficients(i)[1:] for c in detail]

    def static_only(self, reduce: str = "identity"):
        """The static part. ``"identity"``: the same WavePlanes with every space-time coefficient
        zeroed, so the space-time planes become the identity (the paper's split). ``"median"`` /
        ``"mean"``: the decoded :class:`PlaneField` with each space-time plane replaced by its
        median / mean over time (:func:`.planes.time_reduced`)."""
        if check_static_reduction(reduce) != "identity":
            return self.decode().static_only(reduce)
        ids = set(time_plane_ids(self.axes))
        coeffs = tuple(jax.tree_util.tree_map(jnp.zeros_like, c) if i in ids else c
                       for i, c in enumerate(self.coeffs))
        return eqx.tree_at(lambda f: f.coeffs, self, coeffs)

    def n_coefficients(self) -> int:
        return int(sum(np.prod(c.shape) for c in jax.tree_util.tree_leaves(self.coeffs)))
