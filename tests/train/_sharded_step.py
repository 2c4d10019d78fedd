"""Run by test_sharding.py in a fresh process with 4 forced host devices; prints one JSON line.

A small TensoRF-like step (batch sampled inside the jitted step from a replicated ray
table, sharded over rays, rendered on a TensoRFVM without occupancy grid, photometric
MSE, Adam) taken 3 times with a 4-device mesh and 3 times without one, from the same state.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

jax.config.update("jax_compilation_cache_dir", os.environ.get("FRUGAL_JAX_TEST_CACHE", os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from frugal_jax.fields.tensorf import TensoRFVM
from frugal_jax.render.volume import RenderSettings, render_rays
from frugal_jax.train.sharding import constrain_batch, random_batch, ray_mesh, replicate, shard_rays
from frugal_jax.train.state import init_state, make_train_step

N_RAYS, BATCH, STEPS = 512, 64, 3
LR = 1e-3  # Adam divides by sqrt(v): an update amplifies the reduction-order noise of tiny gradients by ~lr/|g|
SETTINGS = RenderSettings(n_samples=24, near=0.0, far=4.0, sampling="box", step=0.15)


def ray_table(seed=0):
    rng = np.random.default_rng(seed)
    origins = rng.normal(size=(N_RAYS, 3))
    origins = 2.5 * origins / np.linalg.norm(origins, axis=-1, keepdims=True)
    targets = rng.uniform(-0.5, 0.5, size=(N_RAYS, 3))
    directions = targets - origins
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    rgb = rng.uniform(size=(N_RAYS, 3))
    return {k: jnp.asarray(v, jnp.float32) for k, v in
            {"origins": origins, "directions": directions, "rgb": rgb}.items()}


def sample_batch(rays, key, mesh):
    """batch_loss's sampling: random rays from the full table, then sharded over the mesh."""
    return random_batch(key, rays, BATCH, mesh)


def loss_fn(params, key, rays, mesh):
    k_idx, k_jit = jax.random.split(key)
    batch = sample_batch(rays, k_idx, mesh)
    out = render_rays(params, None, batch["origins"], batch["directions"], k_jit, SETTINGS, randomize=True)
    mse = jnp.mean(jnp.square(out["rgb"] - batch["rgb"]))
    return mse, {"rgb": mse, "ray_rgb": out["rgb"]}


def max_diff(a, b):
    la, lb = jax.tree_util.tree_leaves(eqx.filter(a, eqx.is_array)), jax.tree_util.tree_leaves(eqx.filter(b, eqx.is_array))
    assert len(la) == len(lb)
    return max(float(jnp.max(jnp.abs(jnp.asarray(x, jnp.float32) - jnp.asarray(y, jnp.float32))))
               for x, y in zip(la, lb))


def main():
    result = {"n_devices": jax.device_count()}
    mesh = ray_mesh(4)
    field = TensoRFVM(jnp.array([[-1.0] * 3, [1.0] * 3]), np.array([8, 8, 8]), key=jax.random.PRNGKey(1),
                      density_components=(2, 2, 2), app_components=(4, 4, 4), app_dim=6, view_pe=0, feat_pe=0,
                      mlp_width=16, density_shift=0.0, distance_scale=5.0)
    optimizer = optax.adam(LR)
    state0 = init_state(field, optimizer, jax.random.PRNGKey(2))
    rays = ray_table()
    step = make_train_step(loss_fn, optimizer)

    single, single_rays = state0, rays
    sharded, sharded_rays = replicate(state0, mesh), replicate(rays, mesh)
    result["replicated_devices"] = len(sharded_rays["rgb"].sharding.device_set)
    grad = eqx.filter_jit(lambda p, k, r, m: eqx.filter_grad(lambda q: loss_fn(q, k, r, m)[0])(p))
    g1 = grad(single.params, state0.key, single_rays, None)
    g4 = grad(sharded.params, state0.key, sharded_rays, mesh)
    result["grad_diff"] = max_diff(g1, g4)
    result["grad_scale"] = max(float(jnp.max(jnp.abs(g))) for g in jax.tree_util.tree_leaves(eqx.filter(g1, eqx.is_array)))
    per_step = []
    for i in range(STEPS):
        single, aux1 = step(single, single_rays, None)
        sharded, aux4 = step(sharded, sharded_rays, mesh)
        per_step.append({"loss_single": float(aux1["loss"]), "loss_sharded": float(aux4["loss"]),
                         "loss_diff": abs(float(aux1["loss"]) - float(aux4["loss"])),
                         "param_diff": max_diff(single.params, sharded.params),
                         "opt_state_diff": max_diff(single.opt_state, sharded.opt_state)})
    result["steps"] = per_step
    result["loss_changed"] = per_step[0]["loss_single"] != per_step[-1]["loss_single"]

    # the batch really is sharded: the constrained batch and the per-ray outputs live in 4 shards
    batch = jax.jit(sample_batch, static_argnums=2)(sharded_rays, jax.random.PRNGKey(3), mesh)
    result["batch_shards"] = len(batch["origins"].addressable_shards)
    result["batch_shard_shape"] = list(batch["origins"].addressable_shards[0].data.shape)
    result["batch_spec"] = str(batch["origins"].sharding.spec)
    result["ray_rgb_shards"] = len(aux4["ray_rgb"].sharding.device_set)
    result["ray_rgb_shard_shape"] = list(aux4["ray_rgb"].sharding.shard_shape(aux4["ray_rgb"].shape))
    result["params_fully_replicated"] = all(x.sharding.is_fully_replicated for x in
                                            jax.tree_util.tree_leaves(eqx.filter(sharded.params, eqx.is_array)))
    # ... and the gradients are reduced across devices in the compiled step
    hlo = step.lower(sharded, sharded_rays, mesh).compile().compiled.as_text()
    result["all_reduce"] = "all-reduce" in hlo
    hlo_single = step.lower(single, single_rays, None).compile().compiled.as_text()
    result["all_reduce_single"] = "all-reduce" in hlo_single

    # refusals
    for name, call in {"shard_rays": lambda: shard_rays(jnp.zeros((6, 3)), mesh),
                       "constrain_batch": lambda: jax.jit(lambda x: constrain_batch(x, mesh))(jnp.zeros((10, 3))),
                       "ray_mesh": lambda: ray_mesh(8)}.items():
        try:
            call()
            result[f"{name}_error"] = None
        except ValueError as err:
            result[f"{name}_error"] = str(err)
    result["shard_rays_ok_shards"] = len(shard_rays(jnp.zeros((8, 3)), mesh).addressable_shards)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
