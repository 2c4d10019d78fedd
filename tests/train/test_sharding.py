"""Data parallelism over rays: with 4 forced host devices, a TensoRF-like step with the batch
sharded over rays gives the loss and parameters of the single-device step (within 1e-5)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import pytest

from frugal_jax.train.sharding import (
    constrain_batch,
    distributed_init,
    random_batch,
    ray_mesh,
    replicate,
    shard_rays,
)

SCRIPT = Path(__file__).with_name("_sharded_step.py")
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sharded():
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(SCRIPT)], check=False, env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_four_devices_seen(sharded):
    assert sharded["n_devices"] == 4
    assert sharded["replicated_devices"] == 4
    assert sharded["params_fully_replicated"]


def test_sharded_step_equals_single_device_step(sharded):
    assert len(sharded["steps"]) == 3
    assert sharded["grad_diff"] < 1e-6
    for i, s in enumerate(sharded["steps"]):
        assert s["loss_diff"] < 1e-5, (i, s)
        assert s["param_diff"] < 1e-5, (i, s)
        assert s["opt_state_diff"] < 1e-5, (i, s)
    assert sharded["loss_changed"]  # three different batches, three steps really taken


def test_batch_is_sharded_over_rays(sharded):
    assert sharded["batch_shards"] == 4
    assert sharded["batch_shard_shape"] == [16, 3]  # 64 rays / 4 devices
    assert "rays" in sharded["batch_spec"]
    assert sharded["ray_rgb_shards"] == 4 and sharded["ray_rgb_shard_shape"] == [16, 3]
    assert sharded["all_reduce"] and not sharded["all_reduce_single"]  # gradients reduced across devices


def test_refusals_name_the_fault(sharded):
    assert "leading size 6" in sharded["shard_rays_error"] and "4 devices" in sharded["shard_rays_error"]
    assert "leading size 10" in sharded["constrain_batch_error"]
    assert "8 devices" in sharded["ray_mesh_error"]
    assert sharded["shard_rays_ok_shards"] == 4


def test_single_process_helpers():
    mesh = ray_mesh(1)
    assert mesh.axis_names == ("rays",) and mesh.size == 1
    batch = {"rgb": jnp.ones((5, 3))}
    assert constrain_batch(batch, None) is batch
    tree = replicate({"a": jnp.arange(3.0), "b": 2.5, "f": jnp.sin}, mesh)
    assert tree["b"] == 2.5 and tree["f"] is jnp.sin and tree["a"].sharding.is_fully_replicated
    out = jax.jit(lambda b: constrain_batch(b, mesh))(shard_rays(batch, mesh))
    assert eqx.tree_equal(out, batch)
    with pytest.raises(ValueError, match="scalar"):
        shard_rays(jnp.ones(()), mesh)
    with pytest.raises(ValueError, match="devices"):
        ray_mesh(0)


def test_distributed_init_single_process_is_a_no_op(monkeypatch):
    for var in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        monkeypatch.delenv(var, raising=False)
    assert distributed_init() == {"process_id": 0, "num_processes": 1, "initialized": False}
    with pytest.raises(ValueError, match="coordinator"):
        distributed_init(num_processes=2, process_id=0)
    with pytest.raises(ValueError, match="outside"):
        distributed_init("localhost:1", num_processes=2, process_id=2)


def test_random_batch_draws_whole_rows():
    """The rows jax.random.randint draws, the same in every array; one leading length for all, or a clear error."""
    table = {"t": jnp.arange(10.0), "rgb": jnp.arange(30.0).reshape(10, 3)}
    key = jax.random.PRNGKey(4)
    batch = random_batch(key, table, 64)
    idx = jax.random.randint(key, (64,), 0, 10)
    assert (batch["t"] == idx).all() and (batch["rgb"] == 3 * idx[:, None] + jnp.arange(3)).all()
    with pytest.raises(ValueError, match="one leading length"):
        random_batch(key, {"t": jnp.arange(10.0), "rgb": jnp.zeros((9, 3))}, 4)
