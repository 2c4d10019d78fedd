"""TensoRF end to end on a tiny built-in scene: it overfits and writes a full run directory (stopping
and resuming, for every method: tests/train/test_resume_equality.py)."""

import json

import jax
import numpy as np
import pytest

from frugal_jax import runs
from frugal_jax.data import make_scene, write_scene
from frugal_jax.io import read_curve, read_exr, read_png
from frugal_jax.losses import Photometric
from frugal_jax.train.calibrate import focal_loss, minimise

STEPS = 120
SETTINGS = dict(steps=STEPS, preset="fast", overrides={"batch_rays": 1024, "eval_chunk": 1024}, progress=False,
                ckpt_every=40)
TRAIN_PSNR_BOUND = 24.0  # dB on the training rays after 120 steps on 24x24 images


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene") / "object"
    write_scene(make_scene("object", width=24, height=24, views=40, test_views=4, seed=3), "blender", folder)
    return folder


@pytest.fixture(scope="module")
def full_run(scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    metrics = runs.train("tensorf", str(scene_dir), out, **SETTINGS)
    return out, metrics


def test_run_directory_is_complete(full_run):
    out, metrics = full_run
    for key in ("psnr", "ssim", "depth_l1", "train_seconds", "steps", "flops_per_pixel", "samples_per_ray",
                "n_params", "model_bytes"):
        assert metrics[key] is not None, key
    assert metrics["steps"] == STEPS
    assert json.loads((out / "metrics.json").read_text())["psnr"] == pytest.approx(metrics["psnr"])
    config = json.loads((out / "config.json").read_text())
    assert config["method"] == "tensorf" and config["config"]["steps"] == STEPS
    assert (out / "checkpoints" / "ckpt.eqx").is_file()
    pngs = sorted((out / "renders").glob("*.png"))
    exrs = sorted((out / "depth").glob("*.exr"))
    assert len(pngs) == len(exrs) == 4
    assert read_png(pngs[0]).shape == (24, 24, 3) and read_exr(exrs[0]).shape == (24, 24)
    # samples per ray after compaction is a small fraction of the box samples
    assert 0 < metrics["samples_per_ray"] < 40
    # the model bytes are those of float32 parameters
    assert metrics["model_bytes"] == 4 * metrics["n_params"]


def test_overfits_the_training_views(full_run):
    out, _ = full_run
    curve = read_curve(out / "curve.csv")
    assert curve["step"][-1] == STEPS
    assert curve["psnr"][-1] > TRAIN_PSNR_BOUND
    # still improving between the first logged step (50) and the end
    assert curve["psnr"][-1] > curve["psnr"][0] + 3.0
    # training PSNR is the closed form of the photometric MSE
    np.testing.assert_allclose(curve["psnr"], -10 * np.log10(curve["rgb"]), rtol=1e-4)


def test_eval_recomputes_the_same_metrics(full_run):
    out, metrics = full_run
    again = runs.evaluate(out)
    assert again["psnr"] == pytest.approx(metrics["psnr"], abs=1e-6)
    assert again["train_seconds"] == metrics["train_seconds"]


@pytest.fixture(scope="module")
def focal(full_run):
    """The trained run's photometric loss on training view 3, against its own render of that view, as a
    jitted function of the camera's focal length (a log scale of fx, fy): its minimum is at 0."""
    run, _ = runs.open_run(full_run[0])
    view = int(run.scene.train_ids[3])
    target = run.render_view(view)["rgb"]
    return jax.jit(focal_loss(run, view, target, terms={"rgb": Photometric()}))


@pytest.mark.parametrize("solver", ["optimistix", "jaxopt"])
def test_solvers_recover_a_cameras_focal_length_from_the_runs_loss(focal, solver):
    """The field held fixed, the loss is minimised from a focal length 6 % too long: both solvers land
    within 0.1 % of the truth."""
    x, info = minimise(focal, np.log(1.06), solver)
    assert abs(float(np.exp(x)) - 1.0) < 1e-3, (solver, float(np.exp(x)), info)
    assert info["value"] < 1e-3 * float(focal(np.float32(np.log(1.06))))
