"""FrugalNeRF end to end on a tiny forward-facing scene, plus its batch sampling and config rules."""

import json

import jax
import numpy as np
import pytest

from frugal_jax import cameras, runs
from frugal_jax.data import load_scene, make_scene, write_scene
from frugal_jax.io import read_curve, read_exr
from frugal_jax.losses.reprojection import patch_offsets
from frugal_jax.methods.frugalnerf import (FAST_SCALE_FACTORS, FrugalNeRFConfig, FrugalNeRFRun, effective_factors,
                                           novel_poses, sample_novel_batch, sample_train_batch)
from frugal_jax.train.rays import NDC_NEAR

STEPS = 30
OVERRIDES = {"batch_rays": 256, "novel_rays": 64, "ndc_samples": 32, "eval_chunk": 512}
SETTINGS = dict(views=2, steps=STEPS, preset="fast", overrides=OVERRIDES, progress=False, ckpt_every=10)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene") / "forward"
    write_scene(make_scene("forward", width=24, height=20, views=12, seed=1), "llff", folder)
    return folder


@pytest.fixture(scope="module")
def full_run(scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    return out, runs.train("frugalnerf", str(scene_dir), out, **SETTINGS)


def test_run_directory_has_per_scale_depth_and_acceptance(full_run):
    out, metrics = full_run
    assert metrics["method"] == "frugalnerf" and metrics["steps"] == STEPS
    assert metrics["lpips"] is None and "LPIPS" in metrics["lpips_note"]
    assert json.loads((out / "config.json").read_text())["config"]["scale_factors"] == list(FAST_SCALE_FACTORS)
    tests = metrics["test_views"]
    for v in tests:
        for f in FAST_SCALE_FACTORS:
            assert read_exr(out / "depth" / f"test_{v:03d}_x{f}.exr").shape == (20, 24)
            assert (out / "renders" / f"test_{v:03d}_depth_x{f}.png").is_file()
    curve = read_curve(out / "curve.csv")
    for col in ("rgb", "geo", "distortion", "smooth", "psnr_x2", "psnr_x4", "geo_accept", "geo_pick_0"):
        assert col in curve, col
    acc = np.asarray(curve["geo_accept"])
    assert np.all((acc >= 0) & (acc <= 1)) and acc[-1] > 0
    picks = sum(np.asarray(curve[f"geo_pick_{s}"]) for s in range(3))
    np.testing.assert_allclose(picks, 1.0, atol=1e-5)
    assert curve["psnr"][-1] > 16.0  # the untrained field is at ~12 dB on this scene


@pytest.fixture(scope="module")
def run(scene_dir):
    scene = load_scene(scene_dir, views=2)
    cfg = FrugalNeRFConfig.for_scene(scene, steps=10, preset="fast", **OVERRIDES)
    return FrugalNeRFRun(cfg, scene)


def test_training_patches_are_the_images_pixels(run):
    batch, o, d = jax.jit(lambda k: sample_train_batch(k, run.step_data(), run.plan))(jax.random.PRNGKey(3))
    p = batch["patch"]
    H, W = run.scene.height, run.scene.width
    ims = np.asarray(run.data["images"])
    uv = np.asarray(p["uv"])
    centre = uv[:, patch_offsets(5).shape[0] // 2]
    cols = np.clip(np.floor(uv[..., 0]).astype(int), 0, W - 1)
    rows = np.clip(np.floor(uv[..., 1]).astype(int), 0, H - 1)
    src = np.asarray(p["src"])
    np.testing.assert_allclose(np.asarray(p["rgb"]), ims[src[:, None], rows, cols], atol=1e-6)
    np.testing.assert_allclose(np.asarray(batch["rgb"]), ims[src, centre[:, 1].astype(int), centre[:, 0].astype(int)])
    assert np.all(np.asarray(p["dst"]) != src)  # the nearest *other* view
    # the rays are the centre pixels' NDC rays
    K, c2w = run.scene.intrinsics[run.scene.train_ids], run.scene.c2w[run.scene.train_ids]
    oo, dd = cameras.pixel_rays(K[src], c2w[src], centre.astype(np.float64))
    oo, dd = cameras.ndc_rays(oo, dd, K[src, 0, 0], K[src, 1, 1], W, H, NDC_NEAR)
    np.testing.assert_allclose(np.asarray(o), oo, atol=1e-4)
    np.testing.assert_allclose(np.asarray(d), dd, atol=1e-4)


def test_novel_patches_are_square_blocks_of_an_unseen_pose(run):
    batch, o, d = jax.jit(lambda k: sample_novel_batch(k, run.step_data(), run.plan))(jax.random.PRNGKey(5))
    p = batch["patch"]
    uv = np.asarray(p["uv"])[:, 0].reshape(-1, 4, 2)
    np.testing.assert_allclose(uv[:, 1] - uv[:, 0], [[1, 0]] * len(uv))
    np.testing.assert_allclose(uv[:, 2] - uv[:, 0], [[0, 1]] * len(uv))
    c2w = np.asarray(p["c2w_src"]).reshape(-1, 4, 4, 4)
    assert np.all(c2w == c2w[:, :1])  # one pose per patch
    K = run.scene.intrinsics[run.scene.train_ids[0]]
    oo, dd = cameras.pixel_rays(K, np.asarray(p["c2w_src"], np.float64), np.asarray(p["uv"])[:, 0].astype(np.float64))
    oo, dd = cameras.ndc_rays(oo, dd, K[0, 0], K[1, 1], run.scene.width, run.scene.height, NDC_NEAR)
    np.testing.assert_allclose(np.asarray(o), oo, atol=1e-4)
    np.testing.assert_allclose(np.asarray(d), dd, atol=1e-4)


def test_unseen_poses_look_at_the_focus_and_stay_near_the_cameras(run):
    scene = run.scene
    poses = novel_poses(scene, 50, seed=0)
    train = scene.c2w[scene.train_ids]
    avg = cameras.average_pose(train)
    focus = 1.0 / ((1.0 - 0.75) / (0.9 * scene.near) + 0.75 / (5.0 * scene.far))
    target = avg[:3, 3] + focus * avg[:3, 2]
    to_target = target - poses[:, :3, 3]
    to_target /= np.linalg.norm(to_target, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ni,ni->n", poses[:, :3, 2], to_target), 1.0, atol=1e-9)
    radii = np.abs((train[:, :3, 3] - avg[:3, 3]) @ avg[:3, :3]).max(0)
    local = np.abs((poses[:, :3, 3] - avg[:3, 3]) @ avg[:3, :3])
    assert np.all(local <= radii + 1e-9)
    # object scenes: poses look at the box centre
    obj = make_scene("object", width=8, height=8, views=6, test_views=1)
    p = novel_poses(obj, 20, seed=1)
    centre = np.asarray(obj.bbox).mean(0)
    fwd = (centre - p[:, :3, 3]) / np.linalg.norm(centre - p[:, :3, 3], axis=-1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ni,ni->n", p[:, :3, 2], fwd), 1.0, atol=1e-9)


def test_config_defaults_and_refusals(run):
    cfg = FrugalNeRFConfig.for_scene(run.scene)
    assert (cfg.patch_size, cfg.coarse_color_weight, cfg.geo_weight, cfg.geo_depth, cfg.steps) == (5, 10.0, 10.0, "ray", 5000)
    obj = make_scene("object", width=8, height=8, views=6, test_views=1)
    assert FrugalNeRFConfig.for_scene(obj).patch_size == 15
    with pytest.raises(ValueError, match="odd"):
        FrugalNeRFConfig(patch_size=4)
    with pytest.raises(ValueError, match="start with 1"):
        FrugalNeRFConfig(scale_factors=(4, 16))
    with pytest.raises(ValueError, match="downsample"):
        FrugalNeRFConfig(downsample="cubic")
    with pytest.raises(ValueError, match="mono"):
        FrugalNeRFRun(FrugalNeRFConfig.for_scene(run.scene, steps=5, preset="fast", mono_weight=0.1), run.scene)
    assert effective_factors(np.array([40, 12, 30]), (1, 4, 16)) == (1, 4, 11)
    one = load_scene(run.scene.path, views=1)
    with pytest.raises(ValueError, match="at least 2 training views"):
        FrugalNeRFRun(FrugalNeRFConfig.for_scene(one, steps=5, preset="fast"), one)
