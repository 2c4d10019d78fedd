"""Small MLPs used as decoders by the fields."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


class MLP(eqx.Module):
    """ReLU MLP with a linear output; the output bias starts at zero (as TensoRF's renderer)."""

    layers: tuple[eqx.nn.Linear, ...]

    def __init__(self, in_size: int, width: int, out_size: int, depth: int, *, key):
        """Args: in_size, width, out_size; depth = number of linear layers (>= 1); key: PRNG key."""
        sizes = [in_size] + [width] * (depth - 1) + [out_size]
        keys = jax.random.split(key, depth)
        layers = [eqx.nn.Linear(a, b, key=k) for a, b, k in zip(sizes[:-1], sizes[1:], keys)]
        last = layers[-1]
        layers[-1] = eqx.tree_at(lambda l: l.bias, last, jnp.zeros_like(last.bias))
        self.layers = tuple(layers)

    def __call__(self, x):
        """x: (P, in_size) -> (P, out_size)."""
        for layer in self.layers[:-1]:
            x = jax.nn.relu(x @ layer.weight.T + layer.bias)
        last = self.layers[-1]
        return x @ last.weight.T + last.bias
