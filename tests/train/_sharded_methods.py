"""Run by test_sharding_methods.py in a fresh process with 4 forced host devices; prints one JSON line.

For every method of the registry: build the run on a tiny built-in scene with ``devices=1``
and with ``devices=4`` (same config otherwise, so the same initial state and key), take
STEPS steps with each and record the largest differences of the losses, parameters and
optimiser states, and where the sharded run's arrays live.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()

import dataclasses
import json
import traceback

import equinox as eqx
import jax
import numpy as np

jax.config.update("jax_compilation_cache_dir", os.environ.get("FRUGAL_JAX_TEST_CACHE", os.path.join(os.path.dirname(__file__), "..", "..", ".jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from frugal_jax.data import make_scene
from frugal_jax.methods import METHODS
from frugal_jax.methods.transientangelo import SAME_RUN_AS

STEPS, DEVICES, SIZE = 2, 4, 16
NO_EVENTS_TENSORF = {"upsample_steps": (), "alpha_mask_steps": (), "n_voxel_init": 12 ** 3, "n_voxel_final": 12 ** 3}
NO_EVENTS_PLANES = {"occupancy_steps": (), "resolution": (8, 8, 8, 4), "n_samples": 16}
#: method -> (built-in scene, its arguments, config overrides): tiny runs without grid events.
#: FrugalNeRF's learning rates are lowered: Adam's update of a near-zero gradient is ~lr whatever its
#: rounding, so at lr 0.04 the reduction order of the sharded step alone moves a parameter by ~1e-4.
TINY = {"tensorf": ("object", {"views": 4, "test_views": 1}, {"batch_rays": 64, **NO_EVENTS_TENSORF}),
        "frugalnerf": ("forward", {"views": 2, "test_views": 1},
                       {"batch_rays": 64, "novel_rays": 16, "ndc_samples": 16, "novel_poses": 8, "patch_size": 3,
                        "scale_factors": (1, 4), "lr_grid": 1e-3, "lr_net": 1e-3, **NO_EVENTS_TENSORF}),
        "waveplanes": ("dynamic", {"views": 4, "test_views": 1}, {"batch_rays": 64, "wavelet": "db2",
                                                                   **NO_EVENTS_PLANES}),
        "kplanes": ("dynamic", {"views": 4, "test_views": 1}, {"batch_rays": 64, **NO_EVENTS_PLANES,
                                                                "resolution": (4, 4, 4, 4)}),
        "nerf2mesh": ("object", {"views": 4, "test_views": 1},
                      {"batch_rays": 64, "n_levels": 4, "log2_table_size": 10, "max_resolution": 32, "n_samples": 16,
                       "occupancy_steps": ()})}
#: the transient / surface methods: one 8 x 8 unseen-pose patch per step (64 rays, like the batch)
SURFACE = {"batch_rays": 64, "n_samples": 16, "n_patches": 1, "unseen_poses": 4, "n_levels": 4, "log2_table_size": 10,
           "max_resolution": 32, "eval_chunk": 256}
TINY.update({name: ("transient", {"views": 2, "test_views": 1}, SURFACE)
             for name in ("transientangelo", "neuralangelo", "regnerf", "monosdf", "transientnerf")})


def tiny_run(name: str, devices: int):
    """The method's run on its tiny scene with ``devices`` devices; an unknown method is an error."""
    if name not in TINY:
        raise KeyError(f"no tiny scene for method {name!r}: add it to TINY in {__file__}")
    kind, scene_args, overrides = TINY[name]
    config_cls, run_cls = METHODS[name]
    scene = make_scene(kind, width=SIZE, height=SIZE, seed=0, **scene_args)
    cfg = config_cls.for_scene(scene, steps=8, preset="fast", **overrides)
    return run_cls(dataclasses.replace(cfg, devices=devices), scene)


def max_diff(a, b, relative: bool = False) -> float:
    """Largest absolute difference between the array leaves of two pytrees (in NumPy: no compiles);
    ``relative``: each leaf's difference divided by 1 + its largest magnitude (Adam's second moments
    are squared gradients, far above 1 for large losses)."""
    la = jax.tree_util.tree_leaves(eqx.filter(a, eqx.is_array))
    lb = jax.tree_util.tree_leaves(eqx.filter(b, eqx.is_array))
    assert len(la) == len(lb)
    diffs = []
    for x, y in zip(la, lb):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        if x.size:
            diffs.append(np.max(np.abs(x - y)) / (1.0 + np.max(np.abs(x)) if relative else 1.0))
    return float(max(diffs, default=0.0))


def compare(name: str) -> dict:
    """STEPS steps of the single-device and the 4-device run of ``name``, step by step."""
    single, sharded = tiny_run(name, 1), tiny_run(name, DEVICES)
    result = {"mesh_single": single.mesh is None, "mesh_devices": sharded.mesh.size,
              "initial_param_diff": max_diff(single.state.params, sharded.state.params), "steps": []}
    for _ in range(STEPS):
        logs1, logs4 = single.train_step(), sharded.train_step()
        result["steps"].append({"loss_single": logs1["loss"], "loss_diff": abs(logs1["loss"] - logs4["loss"]),
                                "param_diff": max_diff(single.state.params, sharded.state.params),
                                "opt_state_rel_diff": max_diff(single.state.opt_state, sharded.state.opt_state,
                                                               relative=True)})
    leaves = jax.tree_util.tree_leaves(eqx.filter(sharded.state.params, eqx.is_array))
    result["params_devices"] = min(len(x.sharding.device_set) for x in leaves)
    result["params_replicated"] = all(x.sharding.is_fully_replicated for x in leaves)
    result["rays_devices"] = len(sharded.rays["rgb"].sharding.device_set)
    result["step_count"] = [single.step, sharded.step]
    return result


def main():
    out = {"n_devices": jax.device_count(), "methods": {}}
    for name in sorted(set(METHODS) - set(SAME_RUN_AS)):
        try:
            out["methods"][name] = compare(name)
        except Exception:  # reported per method by the test
            out["methods"][name] = {"error": traceback.format_exc()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
