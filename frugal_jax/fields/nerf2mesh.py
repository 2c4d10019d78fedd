"""NeRF2Mesh's stage-1 field (Tang et al. 2023): separate hash grids for density and appearance.

- Density: a hash grid of 1-channel levels and a small MLP on ``[x, h(x)]`` (x in box
  coordinates [-1, 1]) giving ``sigma = trunc_exp(mlp)``.
- Appearance: a hash grid of 2-channel levels and an MLP on ``[x, h(x)]`` to 6 sigmoid
  features: 3 diffuse colours and 3 specular features. A specular MLP on ``[d, specular
  features]`` gives a sigmoid specular colour; the pixel colour is ``clip(diffuse + specular, 0, 1)``.

The appearance part is what gets baked onto the mesh: ``diffuse`` and ``specular_features``
become textures and ``specular_from_features`` the shader a mesh renderer runs
(:mod:`frugal_jax.mesh.bake`). ``specular_gain`` (0 or 1, not trained) switches the specular
term off for the code's diffuse-only warm-up. Unlike the code, the specular output starts near 0
(:data:`SPECULAR_BIAS`), so the clipped sum is not saturated when the specular term comes on.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..math import trunc_exp
from .hashgrid import HashGrid
from .mlp import MLP


#: Initial pre-sigmoid bias of the specular colour.
SPECULAR_BIAS = -3.0


class Nerf2MeshField(eqx.Module):
    """Density and diffuse + specular colour from two hash grids (see the module docstring)."""

    density_grid: HashGrid
    density_mlp: MLP
    color_grid: HashGrid
    color_mlp: MLP
    specular_mlp: MLP
    specular_gain: jax.Array

    def __init__(self, aabb, *, key, n_levels: int = 16, log2_table_size: int = 19, base_resolution: int = 16,
                 max_resolution: int = 2048, density_width: int = 32, density_layers: int = 2,
                 color_width: int = 64, color_layers: int = 3, specular_width: int = 32, specular_layers: int = 2,
                 specular_dim: int = 3, density_bias: float = 0.0):
        """Args: the (2, 3) box; key; the hash grids' levels, table size and resolutions (shared by
        both grids); widths and layer counts of the density, colour and specular MLPs; specular_dim;
        density_bias, the initial bias of the density MLP's output (sigma starts near exp(bias))."""
        keys = jax.random.split(key, 5)
        grid = dict(n_levels=n_levels, log2_table_size=log2_table_size, base_resolution=base_resolution,
                    max_resolution=max_resolution)
        self.density_grid = HashGrid(aabb, key=keys[0], features_per_level=1, **grid)
        self.color_grid = HashGrid(aabb, key=keys[1], features_per_level=2, **grid)
        density = MLP(3 + self.density_grid.out_size, density_width, 1, density_layers, key=keys[2])
        self.density_mlp = eqx.tree_at(lambda m: m.layers[-1].bias, density,
                                       density.layers[-1].bias + jnp.float32(density_bias))
        self.color_mlp = MLP(3 + self.color_grid.out_size, color_width, 3 + specular_dim, color_layers, key=keys[3])
        specular = MLP(3 + specular_dim, specular_width, 3, specular_layers, key=keys[4])
        # Specular starts dark (sigmoid(-3) = 0.05): with both terms near sigmoid(0) = 0.5 the sum sits
        # on the clip at 1, where the colour has no gradient.
        self.specular_mlp = eqx.tree_at(lambda m: m.layers[-1].bias, specular, jnp.full((3,), SPECULAR_BIAS))
        self.specular_gain = jnp.asarray(1.0, jnp.float32)

    @property
    def aabb(self):
        return self.density_grid.aabb

    def box_coords(self, x):
        """World points -> box coordinates in [-1, 1] (the code's ``x`` in [-bound, bound] over bound)."""
        aabb = jax.lax.stop_gradient(self.aabb)
        return 2.0 * (x - aabb[0]) / (aabb[1] - aabb[0]) - 1.0

    def density(self, x):
        """(P, 3) world points -> (P,) density."""
        h = jnp.concatenate([self.box_coords(x), self.density_grid(x)], axis=-1)
        return trunc_exp(self.density_mlp(h)[..., 0])

    def appearance(self, x):
        """(P, 3) -> (P, 3 + specular_dim) sigmoid features: diffuse colour first, then specular features."""
        h = jnp.concatenate([self.box_coords(x), self.color_grid(x)], axis=-1)
        return jax.nn.sigmoid(self.color_mlp(h))

    def diffuse(self, x):
        """(P, 3) -> (P, 3) diffuse colour."""
        return self.appearance(x)[..., :3]

    def specular_features(self, x):
        """(P, 3) -> (P, specular_dim) specular features (baked into the specular texture)."""
        return self.appearance(x)[..., 3:]

    def specular_from_features(self, features, d):
        """Specular colour (P, 3) from specular features (P, S) and unit view directions (P, 3)."""
        return self.specular_gain * jax.nn.sigmoid(self.specular_mlp(jnp.concatenate([d, features], axis=-1)))

    def shade(self, appearance, d):
        """Colour from appearance features (P, 3 + S) and view directions: clip(diffuse + specular, 0, 1)."""
        spec = self.specular_from_features(appearance[..., 3:], d)
        return jnp.clip(appearance[..., :3] + spec, 0.0, 1.0)

    def rgb(self, x, d):
        """(P, 3) points and unit view directions -> (P, 3) colour."""
        return self.shade(self.appearance(x), d)

    def frozen_leaves(self):
        """The array leaves no optimiser may move: both grids' boxes and the specular switch."""
        return self.density_grid.aabb, self.color_grid.aabb, self.specular_gain

    def total_variation(self):
        """Total variation of both hash grids' dense levels (the code's ``lambda_tv`` term)."""
        return self.density_grid.total_variation() + self.color_grid.total_variation()

    def with_specular(self, on: bool) -> "Nerf2MeshField":
        """The same field with the specular term switched on or off."""
        return eqx.tree_at(lambda f: f.specular_gain, self, jnp.asarray(1.0 if on else 0.0, jnp.float32))
