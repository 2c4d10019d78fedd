"""WavePlanes and K-Planes end to end on a tiny dynamic D-NeRF scene, plus the static split score."""

import dataclasses
import json

import equinox as eqx
import jax
import numpy as np
import pytest

from frugal_jax import runs
from frugal_jax.data import load_scene, make_scene, write_scene
from frugal_jax.data.synthetic import make_dynamic_rig
from frugal_jax.fields.moving import MaskedDensity
from frugal_jax.fields.waveplanes import WavePlanes
from frugal_jax.io import read_curve, read_png
from frugal_jax.losses.planes import total_plane_tv
from frugal_jax.metrics.split import depth_absent, moving_left, opaque_depth, own_reference_scores, static_split_scores
from frugal_jax.methods import waveplanes
from frugal_jax.methods.static_refit import residual_round
from frugal_jax.methods.view_agreement import ImageRays
from frugal_jax.methods.waveplanes import WavePlanesConfig, WavePlanesRun, warmup_cosine

STEPS = 8
TINY = {"batch_rays": 128, "resolution": (16, 16, 16, 8), "n_samples": 32, "occupancy_resolution": 16,
        "occupancy_times": 2, "occupancy_steps": (4,), "eval_chunk": 576, "wavelet": "db2"}
SETTINGS = dict(steps=STEPS, preset="fast", progress=False, ckpt_every=4)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene") / "dynamic"
    write_scene(make_scene("dynamic", width=24, height=24, views=10, test_views=2, seed=0), "dnerf", folder)
    return folder


@pytest.fixture(scope="module")
def wave_run(scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "wave"
    return out, runs.train("waveplanes", str(scene_dir), out, overrides=dict(TINY, fusion="zam"), **SETTINGS)


def test_waveplanes_run_directory(wave_run):
    out, m = wave_run
    assert m["method"] == "waveplanes" and m["steps"] == STEPS
    assert json.loads((out / "config.json").read_text())["config"]["fusion"] == "zam"
    curve = read_curve(out / "curve.csv")
    for col in ("rgb", "plane_tv", "time_smooth", "time_l1"):
        assert col in curve and np.isfinite(curve[col]).all(), col
    for v in m["test_views"]:
        for suffix in ("", "_static", "_dynamic"):
            assert read_png(out / "renders" / f"test_{v:03d}{suffix}.png").shape[:2] == (24, 24)
    assert (out / "renders" / "coefficients.png").is_file()
    # compression: the file is what was measured, and its render was scored
    assert (out / "compressed" / "field.xz").stat().st_size == pytest.approx(m["model_mb_compressed"] * 2 ** 20)
    assert m["model_mb_raw"] * 2 ** 20 == m["model_bytes"]
    assert 0 < m["kept_coefficients"] <= 1 and np.isfinite(m["psnr_compressed"])


def test_static_render_differs_from_full_one(wave_run, scene_dir, monkeypatch):
    out, m = wave_run
    run, _ = runs.open_run(out)
    v = int(run.scene.test_ids[0])
    full = run.render_view(v)["rgb"]
    still = run.render_view(v, field=run.static_field())["rgb"]
    np.testing.assert_allclose(read_png(out / "renders" / f"test_{v:03d}.png"), np.clip(full, 0, 1), atol=1 / 255)
    assert np.abs(full - still).max() > 0  # the space-time part contributes after training
    masked = run.static_field("masked")  # the median planes without the moving voxels
    assert isinstance(masked, MaskedDensity) and masked.removed.mask.shape == (96, 96, 96)
    assert masked.away.shape == (96, 96, 96) and masked.dynamic.dynamic  # the full field around the mask
    assert run.moving_content() is run.moving_content()  # alpha over time: once per set of parameters
    assert np.isfinite(run.render_view(v, field=masked)["rgb"]).all()
    run.cfg = dataclasses.replace(run.cfg, refit_steps=2)  # the same voxels, the space planes trained again
    refit = run.static_field("refit")
    assert isinstance(refit, MaskedDensity) and refit.dynamic is None
    np.testing.assert_array_equal(np.asarray(refit.removed.mask), np.asarray(masked.removed.mask))
    assert run.static_field("refit") is refit  # trained once per set of parameters
    run.cfg = dataclasses.replace(run.cfg, seed=run.cfg.seed + 1)  # and per setting it reads
    reseeded = run.static_field("refit")
    assert reseeded is not refit
    run.state = eqx.tree_at(lambda s: s.params, run.state, jax.tree_util.tree_map(lambda x: x, run.state.params))
    assert run.static_field("refit") is not reseeded  # other parameters at the same step
    given = run.refit(keep=np.arange(len(run.rays["rgb"])) % 2 == 0)  # rays chosen elsewhere: not kept
    assert isinstance(given, MaskedDensity) and given is not run.static_field("refit")
    np.testing.assert_array_equal(np.asarray(given.removed.mask), np.asarray(masked.removed.mask))
    keep = run.kept_rays(refit_residual_rounds=0)  # the weight and agreement tests' rays
    assert keep.shape == (len(run.rays["rgb"]),)
    seen = {}  # the selection settings reach still_rays (tests/methods/test_static_refit.py tests it)
    monkeypatch.setattr(waveplanes, "still_rays", lambda *a, **kw: seen.update(kw) or np.ones(len(a[3]["rgb"]), bool))
    run.kept_rays(refit_outline_mse=2e-3, refit_agree_rounds=3)
    monkeypatch.undo()
    assert (seen["outline_mse"], seen["agree_rounds"], seen["agree_mse"]) == (2e-3, 3, run.cfg.refit_agree_mse)
    assert seen["layout"].n_rays == len(run.rays["rgb"]) and run.cfg.refit_outline_mse is None
    # by default one residual round revises them by a refit on them (test_static_refit.py tests it)
    revised = residual_round(keep, run.refit(keep=keep), run.grid, run.rays, run.settings, run.cfg.eval_chunk,
                             ImageRays.of(run.scene, run.scene.train_ids))
    np.testing.assert_array_equal(run.kept_rays(), revised)
    smooth = run.refit(keep=np.arange(len(run.rays["rgb"])) % 2 == 0, static=run.moving_content()[1],
                       refit_plane_tv=1e4)  # the refit's own TV weight, from a given start, for this refit only
    assert float(total_plane_tv(smooth.field)) < float(total_plane_tv(given.field))
    assert run.cfg.refit_plane_tv is None
    elsewhere = eqx.tree_at(lambda f: f.aabb, run.moving_content()[1], run.moving_content()[1].aabb + 1.0)
    with pytest.raises(ValueError, match="start field spans"):
        run.refit(static=elsewhere)
    assert np.isfinite(run.render_view(v, field=refit)["rgb"]).all()
    # the paper's split zeroes every space-time coefficient: the identity planes, a WavePlanes again
    zeroed = run.static_field("identity")
    assert isinstance(zeroed, WavePlanes) and all(
        float(np.abs(c).max()) == 0.0 for i in (2, 4, 5) for c in jax.tree_util.tree_leaves(zeroed.coeffs[i]))
    assert np.abs(run.render_view(v, field=zeroed)["rgb"] - still).max() > 0
    with pytest.raises(ValueError, match="time must be in"):
        run.render_view(v, time=1.5)
    # the box is frozen: rays are clipped to it, so an optimised box would drift and shrink
    np.testing.assert_array_equal(run.state.params.aabb, np.asarray(run.scene.bbox, np.float32))


def test_render_over_time_and_at_a_time(wave_run):
    out, _ = wave_run
    video = runs.render(out, "time", frames=3)
    assert video.name == "time.mp4" and video.is_file()
    assert len(list((out / "videos" / "time").glob("*.png"))) == 3
    fixed = runs.render(out, "test", frames=2, time=0.25)
    assert fixed.name == "test_t0.250.mp4"


def test_interrupted_and_resumed_equals_uninterrupted(scene_dir, wave_run, tmp_path):
    from frugal_jax.train.loop import Interrupted
    out = tmp_path / "resumed"
    with pytest.raises(Interrupted):
        runs.train("waveplanes", str(scene_dir), out, overrides=dict(TINY, fusion="zam"), stop_after=5, **SETTINGS)
    m = runs.train("waveplanes", str(scene_dir), out, overrides=dict(TINY, fusion="zam"), resume=True, **SETTINGS)
    assert m["psnr"] == pytest.approx(wave_run[1]["psnr"], abs=1e-4)


def test_kplanes_and_static_scenes(scene_dir, tmp_path):
    m = runs.train("kplanes", str(scene_dir), tmp_path / "kp", overrides=dict(TINY, resolution=(4, 4, 4, 8)),
                   **SETTINGS)
    assert m["method"] == "kplanes" and np.isfinite(m["psnr"])
    assert m["kept_coefficients"] == 1.0  # nothing is thresholded in a K-Planes model
    static_dir = tmp_path / "forward"
    write_scene(make_scene("forward", width=24, height=20, views=10, seed=1), "llff", static_dir)
    m = runs.train("waveplanes", str(static_dir), tmp_path / "wp_static",
                   overrides=dict(TINY, ndc_samples=16), **SETTINGS)
    curve = read_curve(tmp_path / "wp_static" / "curve.csv")
    assert "time_smooth" not in curve and "plane_tv" in curve and np.isfinite(m["psnr"])
    assert not (tmp_path / "wp_static" / "renders" / "test_000_static.png").exists()
    still, _ = runs.open_run(tmp_path / "wp_static")
    for split in ("masked", "refit"):
        with pytest.raises(ValueError, match="needs a dynamic run"):
            still.static_field(split)
    for call in (still.moving_content, still.kept_rays, still.refit):
        with pytest.raises(ValueError, match=f"{call.__name__}.* needs a dynamic run: a static scene has no moving"):
            call()


def test_waveplanes_trains_on_multiview_video(tmp_path):
    """DyNeRF layout (forward-facing rig videos, NDC rays): cam00's frames test."""
    folder = tmp_path / "rig"
    write_scene(make_dynamic_rig(width=24, height=24, cameras=3, frames=4), "dynerf", folder)
    m = runs.train("waveplanes", str(folder), tmp_path / "run", overrides=dict(TINY, ndc_samples=16), **SETTINGS)
    scene = load_scene(folder)
    assert scene.ndc and m["test_views"] == [int(v) for v in scene.test_ids] and np.isfinite(m["psnr"])


def test_config_defaults_schedule_and_refusals(scene_dir):
    cfg = WavePlanesConfig()
    assert (cfg.warmup_steps, cfg.levels, cfg.wavelet, cfg.fusion, cfg.lr) == (512, 2, "coif4", "hp", 0.01)
    assert (cfg.plane_tv, cfg.time_smoothness, cfg.time_l1) == (1e-4, 0.1, 1e-5)
    scene = load_scene(scene_dir)
    short = WavePlanesConfig.for_scene(scene, steps=300)
    assert short.warmup_steps == 30 and short.occupancy_steps == (20, 40, 80)
    lr = warmup_cosine(short)
    np.testing.assert_allclose([lr(0), lr(15), lr(30), lr(165), lr(300)], [0, 0.005, 0.01, 0.005, 0], atol=1e-7)
    with pytest.raises(ValueError, match="unknown fusion"):
        WavePlanes(np.array([[-1.0] * 3, [1.0] * 3]), (8, 8, 8, 8), key=jax.random.PRNGKey(0), fusion="add")
    with pytest.raises(ValueError, match="unknown preset"):
        WavePlanesConfig.for_scene(scene, preset="quick")
    assert cfg.static_split == "median"
    with pytest.raises(ValueError, match="unknown static split"):
        WavePlanesRun(WavePlanesConfig.for_scene(scene, steps=2, preset="fast", static_split="zero"), scene)
    with pytest.raises(ValueError, match="refit_residual_rounds must be 0 or more, got -1"):
        WavePlanesConfig(refit_residual_rounds=-1)


def test_split_scores_on_exact_images():
    s = make_scene("dynamic", width=24, height=24, views=4, test_views=1, seed=0)
    full, still, mask = s.images, s.meta["static_images"], s.meta["moving_mask"]
    ok = static_split_scores(still, full, still, full, mask)
    assert ok["still_psnr"] == np.inf and ok["moving_absent"] == 1.0 and ok["moving_psnr_static_gt"] == np.inf
    wrong = static_split_scores(full, full, still, full, mask)  # moving objects left in the "static" render
    assert wrong["moving_absent"] == 0.0 and wrong["moving_psnr_full_gt"] == np.inf
    assert ok["moving_rendered"] == wrong["moving_rendered"] == 1.0
    assert ok["moving_absent_where_rendered"] == 1.0 and wrong["moving_absent_where_rendered"] == 0.0
    blind = static_split_scores(still, still, still, full, mask)  # a full render that never shows the objects
    assert blind["moving_rendered"] == 0.0 and blind["moving_absent_where_rendered"] is None
    assert 0 < ok["moving_fraction"] < 0.5
    far = s.far
    full_d, still_d = (opaque_depth(d, d > 0, far) for d in (s.depth, s.meta["static_depth"]))
    np.testing.assert_array_equal(opaque_depth(np.array([2.5, 0.0, 3.0]), np.array([1.0, 0.0, 0.5]), 6.0),
                                  [2.5, 6.0, 4.5])
    ok_d, wrong_d = (depth_absent(d, full_d, still_d, full_d, mask) for d in (still_d, full_d))
    assert ok_d["depth_absent_where_rendered"] == 1.0 and wrong_d["depth_absent_where_rendered"] == 0.0
    front = mask & (s.depth != s.meta["static_depth"])  # centre ray on a moving object (the mask counts sub-pixels)
    assert ok_d["depth_rendered"] == front.sum() / mask.sum() > 0.5
    shown = mask & (np.abs(full - still).sum(-1) > 0)
    half = still.copy()
    half[..., : still.shape[-2] // 2, :] = np.nan  # no reference on the left half
    own_ok = own_reference_scores(still, full, half, still, full, mask)
    assert own_ok["absent_own"] == 1.0 and own_ok["reference_absent"] == 1.0
    left = np.zeros(mask.shape, bool)
    left[..., : still.shape[-2] // 2] = True
    assert own_ok["with_reference"] == pytest.approx((shown & ~left).sum() / shown.sum())
    assert 0 < own_ok["with_reference"] < 1
    own_wrong = own_reference_scores(full, full, full, still, full, mask)  # the objects left in, and in the reference
    assert own_wrong["absent_own"] == 0.0 and own_wrong["reference_absent"] == 0.0 and own_wrong["with_reference"] == 1.0
    none_seen = own_reference_scores(still, full, still, still, full, mask, seen=np.zeros_like(mask))
    assert none_seen["absent_own"] == 1.0 and none_seen["reference_absent"] is None
    assert not moving_left(still, full, still, full, mask).any()
    np.testing.assert_array_equal(moving_left(full, full, still, full, mask), shown)
    mixed = np.where(left[..., None], still, full)  # the objects left in on the right half only
    failed = moving_left(mixed, full, still, full, mask)
    np.testing.assert_array_equal(failed, shown & ~left)
    m = static_split_scores(mixed, full, still, full, mask)  # the map is what the colour test counts
    assert failed.sum() == pytest.approx((1 - m["moving_absent_where_rendered"]) * m["moving_rendered"] * mask.sum())


def test_cli_fusion_and_time_refusals(wave_run, tmp_path, capsys):
    from frugal_jax.cli import main
    assert main(["train", "tensorf", "--data", "object", "--fusion", "zmm", "--out", str(tmp_path / "x")]) == 2
    assert "--fusion is a waveplanes setting" in capsys.readouterr().err
    out, _ = wave_run
    assert main(["render", str(out), "--trajectory", "time", "--frames", "2", "--time", "2.0"]) == 2
    assert "time must be in [0, 1]" in capsys.readouterr().err
