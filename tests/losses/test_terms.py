"""Loss terms compose as a dict: totals are weighted sums, weights are traced, user terms plug in."""

import zlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.data import make_scene
from frugal_jax.losses import DensityL1, Photometric, as_weight, evaluate, reweight
from frugal_jax.losses.terms import term_key
from frugal_jax.methods.tensorf import TensoRFConfig, TensoRFRun


class OpacityPrior(eqx.Module):
    """A user's own term: pushes opacity towards 0 or 1."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params, key):
        return jnp.mean(out["opacity"] * (1.0 - out["opacity"]))


class Draw(eqx.Module):
    """A term that returns a uniform draw of its key."""

    weight: jax.Array = eqx.field(converter=as_weight, default=1.0)

    def __call__(self, out, batch, params, key):
        return jax.random.uniform(key)


class ThreeArguments(eqx.Module):
    """A term written for the old protocol (no key)."""

    weight: jax.Array = eqx.field(converter=as_weight, default=1.0)

    def __call__(self, out, batch, params):
        return jnp.asarray(0.0)


def test_total_is_the_weighted_sum_and_values_are_unweighted():
    out = {"rgb": jnp.array([[0.5, 0.5, 0.5]]), "opacity": jnp.array([0.25])}
    batch = {"rgb": jnp.array([[0.4, 0.7, 0.5]])}
    terms = {"rgb": Photometric(), "opacity": OpacityPrior(weight=0.5)}
    total, values = evaluate(terms, out, batch, None)
    mse = np.mean((np.array([0.5, 0.5, 0.5]) - [0.4, 0.7, 0.5]) ** 2)
    assert float(values["rgb"]) == pytest.approx(mse)
    assert float(values["opacity"]) == pytest.approx(0.25 * 0.75)
    assert float(total) == pytest.approx(mse + 0.5 * 0.1875)


def test_each_term_gets_its_own_key_from_its_name():
    key = jax.random.PRNGKey(7)
    _, a = evaluate({"x": Draw(), "y": Draw()}, {}, {}, None, key)
    _, b = evaluate({"y": Draw(), "z": Draw(), "x": Draw()}, {}, {}, None, key)
    assert float(a["x"]) == float(b["x"]) and float(a["y"]) == float(b["y"])  # other terms change nothing
    assert len({float(a["x"]), float(a["y"]), float(b["z"])}) == 3
    expected = jax.random.uniform(jax.random.fold_in(key, zlib.crc32(b"x") & 0x7FFFFFFF))
    assert float(a["x"]) == float(expected) == float(jax.random.uniform(term_key(key, "x")))
    _, c = evaluate({"x": Draw()}, {}, {}, None, jax.random.PRNGKey(8))
    assert float(c["x"]) != float(a["x"])


def test_a_term_without_a_key_argument_is_named_in_the_error():
    with pytest.raises(TypeError, match=r"loss term 'old' \(ThreeArguments\): __call__ must take \(out, batch, "
                                        r"params, key\)"):
        evaluate({"old": ThreeArguments()}, {}, {}, None, jax.random.PRNGKey(0))


def test_reweight_changes_one_weight_and_refuses_unknown_names():
    terms = {"rgb": Photometric(), "l1": DensityL1(weight=8e-5)}
    new = reweight(terms, l1=4e-5)
    assert float(new["l1"].weight) == pytest.approx(4e-5) and float(terms["l1"].weight) == pytest.approx(8e-5)
    with pytest.raises(KeyError, match="no loss terms named \\['tv'\\]"):
        reweight(terms, tv=1.0)


def test_weight_change_does_not_recompile():
    traces = []

    @eqx.filter_jit
    def total(terms, out, batch):
        traces.append(1)
        return evaluate(terms, out, batch, None)[0]

    out, batch = {"rgb": jnp.zeros((2, 3))}, {"rgb": jnp.ones((2, 3))}
    a = total({"rgb": Photometric(weight=1.0)}, out, batch)
    b = total({"rgb": Photometric(weight=2.0)}, out, batch)
    assert float(b) == pytest.approx(2 * float(a)) and len(traces) == 1


def test_a_user_term_trains_inside_a_method_and_survives_its_events():
    scene = make_scene("object", width=16, height=16, views=8, test_views=1, seed=1)
    cfg = TensoRFConfig.for_scene(scene, steps=8, preset="fast", batch_rays=256, upsample_steps=(3,),
                                  alpha_mask_steps=(6,), n_voxel_init=8 ** 3, n_voxel_final=12 ** 3)
    run = TensoRFRun(cfg, scene)
    run.objective = dict(run.objective, opacity=OpacityPrior(weight=1e-2))
    for _ in range(cfg.steps):
        logs = run.train_step()
    assert "opacity" in run.objective and "opacity" in logs
    assert 0.0 <= logs["opacity"] <= 0.25
    expected = logs["rgb"] + float(run.objective["l1"].weight) * logs["l1"] + 1e-2 * logs["opacity"]
    assert logs["loss"] == pytest.approx(expected, rel=1e-5)
