"""The transient / surface methods (Transientangelo, Neuralangelo, RegNeRF, MonoSDF, TransientNeRF) on a
tiny transient scene: their objectives, a few steps, renders, outputs, the CLI and bad settings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from frugal_jax.cli import main
from frugal_jax.data import load_scene, make_scene, write_scene
from frugal_jax.methods import get_method
from frugal_jax.methods.surface import measured_window
from frugal_jax.methods.transientangelo import LOW_PHOTON_REFLECTIVITY, SURFACE_METHODS
from frugal_jax.train.custom import add_rays, add_terms
from frugal_jax.train.loop import curve_terms

TINY = {"batch_rays": 64, "n_samples": 32, "n_patches": 1, "unseen_poses": 4, "mcubes_resolution": 24,
        "eval_chunk": 144, "n_levels": 4, "log2_table_size": 10, "max_resolution": 48, "start_level": 2}
STEPS = 3
OBJECTIVES = {
    "transientangelo": {"transient", "coarse_transient", "reflectivity", "space_carving", "weight_variance", "eikonal",
                        "sparsity"},
    "neuralangelo": {"rgb", "eikonal"},
    "regnerf": {"rgb", "eikonal", "depth_smoothness"},
    "monosdf": {"rgb", "eikonal", "mono_depth", "mono_normal"},
    "transientnerf": {"transient", "coarse_transient", "space_carving"},
}


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene") / "transient"
    return write_scene(make_scene("transient", width=12, height=12, views=2, test_views=1), "transient", folder)


@pytest.fixture(scope="module")
def scene(scene_dir):
    return load_scene(scene_dir)


def test_registry_holds_the_five_methods():
    assert set(OBJECTIVES) == set(SURFACE_METHODS)
    for name in OBJECTIVES:
        get_method(name)


def test_measured_window_is_the_bins_range_of_distances():
    assert measured_window(2.0, 6.0, 5.0, 128, 0.05) == pytest.approx((2.5, 5.7))  # path 5 to 11.4 m: r = path / 2
    assert measured_window(2.0, 4.0, 0.0, 100, 0.1) == (2.0, 4.0)  # the bins cover [0, 5]: near and far stay
    with pytest.raises(ValueError, match=r"\[near, far\] = \[2, 3\] holds no measured distance.*\[4, 4.25\]"):
        measured_window(2.0, 3.0, 8.0, 10, 0.05)


@pytest.mark.parametrize("name", sorted(OBJECTIVES))
def test_objective_steps_and_render(name, scene, user_terms):
    """Each method trains with its own terms and a user's three (``tests/user_terms.py``), renders and
    counts its FLOPs."""
    config_cls, run_cls = get_method(name)
    run = run_cls(config_cls.for_scene(scene, steps=STEPS, preset="fast", **TINY), scene)
    assert set(run.objective) == OBJECTIVES[name]
    add_terms(run, user_terms.terms())
    add_rays(run, user_terms.user_rays)
    for _ in range(STEPS):
        objective = run.step_objective()
        logs = run.train_step()
        user_terms.check_logs(logs, objective)
    assert set(user_terms.COLUMNS) <= set(curve_terms(run, logs))  # the columns fit writes to curve.csv
    assert run.step == STEPS
    for term in run.objective:
        assert np.isfinite(logs[term]), (name, term, logs[term])
    out = run.render_view(int(scene.test_ids[0]))
    assert out["rgb"].shape == (12, 12, 3) and np.all(np.isfinite(out["rgb"]))
    assert out["transient"].shape == (12, 12, scene.meta["n_bins"], 3)
    assert np.all((out["rgb"] >= 0) & (out["rgb"] <= 1))
    assert run.flops_per_pixel() > 0
    meta = scene.meta
    assert (run.geo.near, run.geo.far) == measured_window(scene.near, scene.far, meta["t0"], meta["n_bins"],
                                                          meta["bin_width"])


def test_photon_level_sets_the_reflectivity_weight_and_noisy_targets(scene):
    cls, run_cls = get_method("transientangelo")
    for ppp, w in LOW_PHOTON_REFLECTIVITY.items():
        assert cls.for_scene(scene, photons=ppp).w_reflectivity == w
    assert cls.for_scene(scene).w_reflectivity == 3e-3
    clean = run_cls(cls.for_scene(scene, steps=1, preset="fast", **TINY), scene)
    noisy = run_cls(cls.for_scene(scene, steps=1, preset="fast", photons=10, **TINY), scene)
    a, b = np.asarray(clean.rays["transient"]), np.asarray(noisy.rays["transient"])
    assert a.shape == b.shape and not np.allclose(a, b)
    train = scene.train_ids
    counts = b * noisy.transient_scale  # back to physical units: Poisson counts / scale
    assert counts.sum() / (len(train) * 144) == pytest.approx(np.asarray(
        scene.meta["transients"])[train].sum() / (len(train) * 144), rel=0.5)


def test_transientnerf_starts_transparent_and_trains_at_transientangelos_rate_when_fast(scene):
    import jax
    cls, run_cls = get_method("transientnerf")
    paper, fast = cls.for_scene(scene), cls.for_scene(scene, steps=10, preset="fast")
    assert (paper.lr, fast.lr, paper.density_bias) == (1e-3, 1e-2, -4.0)
    run = run_cls(cls.for_scene(scene, steps=1, preset="fast", **TINY), scene)
    x = jax.random.uniform(jax.random.PRNGKey(0), (256, 3), minval=-1.0, maxval=1.0)
    sigma = np.asarray(run.state.params.density(x))
    # the grid's features start near 0, so the density MLP's output sits near its bias: sigma ~ exp(-4)
    assert np.all(sigma > 0) and abs(float(np.median(np.log(sigma))) + 4.0) < 0.5


def test_regnerf_sample_space_annealing():
    from frugal_jax.methods.surface import annealed_bounds
    near, far = np.array([2.0]), np.array([6.0])
    for step, p in ((0, 0.5), (128, 0.5), (192, 0.75), (256, 1.0), (1000, 1.0)):
        lo, hi = annealed_bounds(near, far, step, 256, 0.5)
        assert float(lo[0]) == pytest.approx(4.0 - 2.0 * p) and float(hi[0]) == pytest.approx(4.0 + 2.0 * p)
    assert annealed_bounds(near, far, 0, 0, 0.5) == (near, far)


def test_methods_need_a_transient_scene():
    cls, run_cls = get_method("neuralangelo")
    plain = make_scene("object", width=8, height=8, views=2, test_views=1)
    with pytest.raises(ValueError, match="transient scene"):
        run_cls(cls.for_scene(plain), plain)
    with pytest.raises(ValueError, match="density field has no SDF"):
        get_method("transientnerf")[0].for_scene(plain, w_eikonal=0.1)


def test_cli_trains_with_photons_and_writes_mesh_transients_metrics(scene_dir, tmp_path, capsys):
    out = tmp_path / "ta"
    sets = [f"--set={k}={v}" for k, v in TINY.items()]
    code = main(["train", "transientangelo", "--data", str(scene_dir), "--views", "2", "--steps", str(STEPS),
                 "--preset", "fast", "--photons", "50", "--no-progress", "--out", str(out), *sets])
    assert code in (0, None), capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "transientangelo" and m["photons"] == 50
    assert 0.0 <= m["transient_iou"] <= 1.0 and np.isfinite(m["psnr"])
    assert (out / "renders" / "transients.png").is_file()
    if m["chamfer"] is not None:
        assert (out / "mesh.ply").is_file() and m["chamfer"] > 0 and m["chamfer_squared"] > 0
        assert 0 < m["seen_fraction"] < 1 and m["completeness_seen"] > 0 and m["completeness_unseen"] > 0
        assert main(["export-mesh", str(out), "--format", "ply"]) in (0, None)  # the SDF's zero level, culled
        assert json.loads((out / "mesh" / "mesh.json").read_text())["settings"]["kind"] == "sdf"
    else:
        assert "mesh_note" in m


def test_cli_refuses_photons_for_other_methods(scene_dir, tmp_path, capsys):
    code = main(["train", "tensorf", "--data", str(scene_dir), "--photons", "10", "--out", str(tmp_path / "x")])
    assert code == 2 or code == 1
    assert "--photons" in capsys.readouterr().err


def test_make_scene_transient_writes_the_layout(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["make-scene", "transient", "--format", "transient", "--out", str(out), "--width", "8", "--height",
                 "8", "--views", "3"]) in (0, None)
    names = sorted(p.name for p in out.iterdir())
    assert "transforms_train_v2.json" in names and "transforms_train_v3.json" in names and "gt_mesh.ply" in names
    assert load_scene(out, views=2).n_views == 2 + 3
