"""Data parallelism in every method: with 4 forced host devices, ``devices=4`` takes the steps of
``devices=1`` (loss and parameters within 1e-5), with the parameters replicated on the 4 devices.

All methods run in one fresh subprocess (``_sharded_methods.py``), which pays for the interpreter
and JAX start once. A method added to the registry needs an entry in the script's TINY table:
without one its test fails with the script's error, it is not skipped.
"""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from frugal_jax import cli
from frugal_jax.data import make_scene, write_scene
from frugal_jax.methods import METHODS
from frugal_jax.methods.transientangelo import SAME_RUN_AS
from frugal_jax.methods.tensorf import TensoRFConfig, TensoRFRun
from frugal_jax.train.sharding import method_mesh, on_mesh

SCRIPT = Path(__file__).with_name("_sharded_methods.py")
ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-5


@pytest.fixture(scope="module")
def sharded():
    # the subprocess inherits the tests' cheapest LLVM level (conftest.py) and adds the device count itself: with
    # FrugalNeRF's lowered learning rates every difference stays under 3e-6 at that level, and it compiles in half
    # the time
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(SCRIPT)], check=False, env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_methods_not_run_share_a_tested_run_class():
    """The methods left out of the subprocess run a tested method's step and checkpoint code unchanged."""
    for name, other in SAME_RUN_AS.items():
        a, b = METHODS[name][1], METHODS[other][1]
        for attr in ("train_step", "ray_batches", "render_view", "checkpoint_tree", "like_tree", "restore"):
            assert getattr(a, attr) is getattr(b, attr), (name, attr)


@pytest.mark.parametrize("method", sorted(set(METHODS) - set(SAME_RUN_AS)))
def test_sharded_steps_equal_single_device_steps(sharded, method):
    assert sharded["n_devices"] == 4
    result = sharded["methods"][method]
    assert "error" not in result, result.get("error")
    assert result["mesh_single"] and result["mesh_devices"] == 4  # devices=1 builds no mesh at all
    assert result["initial_param_diff"] == 0.0
    assert result["step_count"] == [2, 2]
    for i, step in enumerate(result["steps"]):
        assert step["loss_diff"] < TOL, (method, i, step)
        assert step["param_diff"] < TOL, (method, i, step)
        assert step["opt_state_rel_diff"] < TOL, (method, i, step)
    assert result["steps"][0]["loss_single"] != result["steps"][1]["loss_single"]  # two real steps
    assert result["params_devices"] == 4 and result["params_replicated"]
    assert result["rays_devices"] == 4


def test_devices_must_divide_every_ray_batch():
    scene = make_scene("object", width=8, height=8, views=2, test_views=1)
    cfg = TensoRFConfig.for_scene(scene, steps=4, preset="fast", batch_rays=66, devices=4)
    with pytest.raises(ValueError, match="batch_rays=66 is not divisible by devices=4"):
        TensoRFRun(cfg, scene)
    with pytest.raises(ValueError, match="novel_rays=6 is not divisible by devices=4"):
        method_mesh(4, batch_rays=64, novel_rays=6)
    with pytest.raises(ValueError, match="at least 1"):
        method_mesh(0, batch_rays=64)


def test_one_device_is_the_unsharded_run():
    assert method_mesh(1, batch_rays=66) is None
    tree = {"a": [1.0]}
    assert on_mesh(tree, None) is tree
    for config_cls, _ in METHODS.values():
        assert {f.name: f.default for f in dataclasses.fields(config_cls)}.get("devices") == 1, config_cls


def test_cli_devices_flag_reaches_the_config(tmp_path, capsys):
    scene = write_scene(make_scene("object", width=8, height=8, views=2, test_views=1), "blender", tmp_path / "s")
    status = cli.main(["train", "tensorf", "--data", str(scene), "--steps", "2", "--preset", "fast", "--no-progress",
                       "--set", "batch_rays=64", "--devices", "3", "--out", str(tmp_path / "run")])
    assert status == 2
    assert "batch_rays=64 is not divisible by devices=3" in capsys.readouterr().err
