"""Loss terms compose as a dict: totals are weighted sums, weights are traced, user terms plug in."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.data import make_scene
from frugal_jax.losses import DensityL1, Photometric, as_weight, evaluate, reweight
from frugal_jax.methods.tensorf import TensoRFConfig, TensoRFRun


class OpacityPrior(eqx.Module):
    """A user's own term: pushes opacity towards 0 or 1."""

    weight: jax.Array = eqx.field(converter=as_weight)

    def __call__(self, out, batch, params):
        return jnp.mean(out["opacity"] * (1.0 - out["opacity"]))


def test_total_is_the_weighted_sum_and_values_are_unweighted():
    out = {"rgb": jnp.array([[0.5, 0.5, 0.5]]), "opacity": jnp.array([0.25])}
    batch = {"rgb": jnp.array([[0.4, 0.7, 0.5]])}
    terms = {"rgb": Photometric(), "opacity": OpacityPrior(weight=0.5)}
    total, values = evaluate(terms, out, batch, None)
    mse = np.mean((np.array([0.5, 0.5, 0.5]) - [0.4, 0.7, 0.5]) ** 2)
    assert float(values["rgb"]) == pytest.approx(mse)
    assert float(values["opacity"]) == pytest.approx(0.25 * 0.75)
    assert float(total) == pytest.approx(mse + 0.5 * 0.1875)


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
