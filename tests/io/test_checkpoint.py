"""Checkpoint round trips, corruption detection and fallback."""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from frugal_jax.io import (
    CheckpointError,
    inspect_checkpoint,
    load_checkpoint,
    load_latest,
    previous_path,
    save_checkpoint,
)


class Linear(eqx.Module):
    weight: jax.Array
    bias: jax.Array


class Field(eqx.Module):
    grid: jax.Array
    layers: list
    scale: float = eqx.field(static=True)
    act: object = eqx.field(static=True)


OPT = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(1e-2))


@eqx.filter_jit
def _one_step(params):
    # one Adam step so that the moments and the count are non-trivial
    opt_state = OPT.init(params)
    grads = jax.tree_util.tree_map(jnp.ones_like, params)
    return OPT.update(grads, opt_state, params)[1]


def make_state(seed=0, width=8):
    """A field (arrays + static settings), its optax state, a PRNG key and extras."""
    rng = np.random.default_rng(seed)
    sizes = [(3, width), (width, 2)]
    field = Field(
        grid=jnp.asarray(rng.standard_normal((4, 5, 3)), jnp.float32),
        layers=[Linear(jnp.asarray(rng.standard_normal((o, i)), jnp.float32), jnp.zeros(o)) for i, o in sizes],
        scale=2.0,
        act=jax.nn.relu,
    )
    opt_state = _one_step(eqx.filter(field, eqx.is_array))
    return {"field": field, "opt": opt_state, "key": jax.random.key(seed + 7), "note": "hello",
            "np": np.arange(4, dtype=np.int32)}


def assert_trees_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        if eqx.is_array(x):
            if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
                x, y = jax.random.key_data(x), jax.random.key_data(y)
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        else:
            assert x == y


def test_round_trip(tmp_path):
    state = make_state(0)
    path = save_checkpoint(tmp_path / "ckpt.eqx", state, step=123, meta={"lr": np.float32(0.5)})
    like = make_state(1)  # same structure, other values
    loaded, step, meta = load_checkpoint(path, like)
    assert step == 123 and meta == {"lr": 0.5}
    assert_trees_equal(loaded, state)
    assert inspect_checkpoint(tmp_path)["step"] == 123
    assert [f for f in os.listdir(tmp_path)] == ["ckpt.eqx"]


def test_keeps_previous(tmp_path):
    save_checkpoint(tmp_path, make_state(0), step=1)
    save_checkpoint(tmp_path, make_state(1), step=2)
    save_checkpoint(tmp_path, make_state(2), step=3)
    assert sorted(os.listdir(tmp_path)) == ["ckpt.eqx", "ckpt.prev.eqx"]
    assert inspect_checkpoint(tmp_path / "ckpt.eqx")["step"] == 3
    assert inspect_checkpoint(previous_path(tmp_path / "ckpt.eqx"))["step"] == 2


def _flip(path, offset):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x40
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "damage, reason",
    [
        (lambda p: _flip(p, 3), "magic"),
        (lambda p: _flip(p, 60), "header checksum"),
        (lambda p: _flip(p, -10), "payload checksum"),
        (lambda p: p.write_bytes(p.read_bytes()[:-100]), "truncated"),
        (lambda p: p.write_bytes(p.read_bytes()[:30]), "truncated"),
        (lambda p: p.write_bytes(p.read_bytes()[:200]), "truncated"),
    ],
)
def test_damage_is_detected(tmp_path, damage, reason):
    path = save_checkpoint(tmp_path, make_state(0), step=5)
    damage(path)
    with pytest.raises(CheckpointError, match=reason) as info:
        load_checkpoint(path, make_state(0))
    assert "ckpt.eqx" in str(info.value) and info.value.path == path


def test_fallback_to_previous(tmp_path):
    save_checkpoint(tmp_path, make_state(0), step=10)
    save_checkpoint(tmp_path, make_state(1), step=20)
    _flip(tmp_path / "ckpt.eqx", -5)
    with pytest.warns(UserWarning, match="ckpt.prev.eqx"):
        loaded, step, _ = load_latest(tmp_path, make_state(3))
    assert step == 10
    assert_trees_equal(loaded, make_state(0))
    # a save over a damaged newest keeps the good previous one
    with pytest.warns(UserWarning, match="damaged"):
        save_checkpoint(tmp_path, make_state(2), step=30)
    assert inspect_checkpoint(previous_path(tmp_path / "ckpt.eqx"))["step"] == 10
    # newest missing (crash between the two renames): the previous one is used
    os.remove(tmp_path / "ckpt.eqx")
    with pytest.warns(UserWarning):
        assert load_latest(tmp_path, make_state(0))[1] == 10


def test_load_latest_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_latest(tmp_path, make_state(0))
    save_checkpoint(tmp_path, make_state(0), step=1)
    save_checkpoint(tmp_path, make_state(0), step=2)
    for name in ("ckpt.eqx", "ckpt.prev.eqx"):
        _flip(tmp_path / name, -1)
    with pytest.raises(CheckpointError, match="no loadable checkpoint"):
        load_latest(tmp_path, make_state(0))


def test_mismatched_structure_refused(tmp_path):
    path = save_checkpoint(tmp_path, make_state(0, width=8), step=1)
    with pytest.raises(CheckpointError, match="structure differs.*layers"):
        load_checkpoint(path, make_state(0, width=16))
    other = {"field": make_state(0)["field"]}
    with pytest.raises(CheckpointError, match="missing from checkpoint|not in like"):
        load_checkpoint(path, other)
    wrong_dtype = make_state(0)
    wrong_dtype["np"] = wrong_dtype["np"].astype(np.float32)
    with pytest.raises(CheckpointError, match=r"\['np'\]"):
        load_checkpoint(path, wrong_dtype)
