"""Regularisers on feature grids: TensoRF-style planes and lines, hash grids."""

from __future__ import annotations

import equinox as eqx
import jax

from ..fields.tensorf import density_l1, plane_tv
from .terms import as_weight


class DensityL1(eqx.Module):
    """TensoRF's L1 on the density planes and lines (sparsity of the density grid)."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return density_l1(params)


class DensityTV(eqx.Module):
    """Total variation of the density planes."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return plane_tv(params.density_planes, params.plane_masks(params.density_planes))


class AppearanceTV(eqx.Module):
    """Total variation of the appearance planes."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return plane_tv(params.app_planes, params.plane_masks(params.app_planes))


class GridTV(eqx.Module):
    """Total variation of a field's hash grids (``params.total_variation()``: NeRF2Mesh's ``lambda_tv``)."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key=None):
        return params.total_variation()


def vm_regularisers(l1_weight: float, tv_density: float = 0.0, tv_app: float = 0.0) -> dict:
    """TensoRF's terms on a VM grid: density L1, and the TVs whose weight is not zero."""
    terms = {"l1": DensityL1(weight=l1_weight)}
    if tv_density:
        terms["tv_density"] = DensityTV(weight=tv_density)
    if tv_app:
        terms["tv_app"] = AppearanceTV(weight=tv_app)
    return terms
