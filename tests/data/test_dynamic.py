"""Dynamic scenes: the procedural "dynamic" scene (exact at every time), D-NeRF and DyNeRF round trips,
format detection, and bad input refused naming the file."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from frugal_jax.cli import main
from frugal_jax.data import (
    SceneFormatError,
    detect_format,
    load_scene,
    make_dynamic_rig,
    make_scene,
    resolve_data,
    write_scene,
)
from frugal_jax.data.builtin import NATIVE_FORMAT
from frugal_jax.data.synthetic import MOVING_LABELS, Box, Sphere
from frugal_jax.data.synthetic.dynamic import dynamic_layout, flying_center, pulse_radius
from frugal_jax.data.synthetic.writers import write_video_lossless

W = H = 24
VIEWS, TEST_VIEWS = 7, 3
CAMS, FRAMES = 3, 4
QUANT = 1.0 / 255.0  # 8-bit PNG / video quantisation


@pytest.fixture(scope="module")
def dyn():
    return make_scene("dynamic", width=W, height=H, views=VIEWS, test_views=TEST_VIEWS, seed=3)


@pytest.fixture(scope="module")
def rig():
    return make_dynamic_rig(width=W, height=H, cameras=CAMS, frames=FRAMES, seed=1)


@pytest.fixture(scope="module")
def dnerf_dir(dyn, tmp_path_factory):
    return write_scene(dyn, "dnerf", tmp_path_factory.mktemp("dnerf") / "scene")


@pytest.fixture(scope="module")
def dynerf_dir(rig, tmp_path_factory):
    return write_scene(rig, "dynerf", tmp_path_factory.mktemp("dynerf") / "scene")


def _copy(src, tmp_path):
    return shutil.copytree(src, tmp_path / "scene")


# ----------------------------------------------------------------------------- the procedural scene


def test_times_in_unit_interval_and_ordered(dyn):
    assert dyn.times.dtype == np.float32 and dyn.times.shape == (VIEWS + TEST_VIEWS,)
    assert np.all((dyn.times >= 0) & (dyn.times <= 1))
    np.testing.assert_array_equal(dyn.train_ids, np.arange(VIEWS))
    np.testing.assert_array_equal(dyn.test_ids, np.arange(VIEWS, VIEWS + TEST_VIEWS))
    train_t = dyn.times[dyn.train_ids]
    np.testing.assert_allclose(train_t, np.arange(VIEWS) / (VIEWS - 1), rtol=0, atol=1e-7)  # i / (views - 1)
    assert np.all(np.diff(train_t) > 0)
    np.testing.assert_allclose(dyn.times[dyn.test_ids], np.linspace(0, 1, TEST_VIEWS), rtol=0, atol=1e-7)
    np.testing.assert_array_equal(dyn.subset(train_ids=[0, 2]).times, dyn.times)  # subset keeps every view's time
    # teleporting camera: every frame its own pose, on the radius-4 upper hemisphere, looking at the origin
    eyes = dyn.c2w[:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(eyes, axis=-1), 4.0, atol=1e-12)
    assert np.all(eyes[:, 2] > 0) and len(np.unique(eyes.round(6), axis=0)) == dyn.n_views
    np.testing.assert_allclose(dyn.c2w[:, :3, 2], -eyes / 4.0, atol=1e-12)
    assert dyn.masks is not None and dyn.depth is not None
    assert {"moving_mask", "static_images", "static_depth", "spec_at", "seed"} <= set(dyn.meta)
    assert dyn.meta["moving_mask"].shape == (dyn.n_views, H, W) and dyn.meta["moving_mask"].dtype == bool


def test_motion_is_the_analytic_function_of_time(dyn):
    spec_at, layout = dyn.meta["spec_at"], dynamic_layout(3)
    specs = {t: spec_at(t) for t in (0.0, 0.25, 0.5, 1.0)}
    for t, spec in specs.items():
        shapes = dict(zip(spec.labels, spec.shapes))
        assert set(MOVING_LABELS) <= set(shapes)
        a = layout.fly_phase + np.pi * t  # half circle, bobbing by b sin(2 pi t)
        want = [layout.fly_radius * np.cos(a), layout.fly_radius * np.sin(a),
                layout.fly_height + layout.fly_bob * np.sin(2 * np.pi * t)]
        np.testing.assert_allclose(shapes["flying_sphere"].center, want, atol=1e-12)
        np.testing.assert_allclose(flying_center(layout, t), want, atol=1e-12)
        angle = layout.spin_angle + 2 * np.pi * layout.spin_turns * t
        np.testing.assert_allclose(shapes["spinning_box"].rotation[:, 0], [np.cos(angle), np.sin(angle), 0.0],
                                   atol=1e-12)
        r = layout.pulse_r0 * (1 + layout.pulse_amp * np.sin(2 * np.pi * t))
        assert shapes["pulsing_sphere"].radius == pytest.approx(r, abs=1e-12) == pulse_radius(layout, t)
        assert isinstance(shapes["spinning_box"], Box) and isinstance(shapes["pulsing_sphere"], Sphere)
        # the static part never moves
        for label in ("slab", "sphere", "box"):
            s0 = dict(zip(specs[0.0].labels, specs[0.0].shapes))[label]
            np.testing.assert_array_equal(shapes[label].center, s0.center)
        # no two objects overlap: sample the union of the bounding balls and test the SDFs
        rng = np.random.default_rng(0)
        for i in range(len(spec.shapes)):
            c, rad = spec.shapes[i].bounding_sphere()
            pts = c + rad * rng.uniform(-1, 1, (4000, 3))
            inside = [s.sdf(pts) < 0 for s in spec.shapes]
            assert (np.sum(inside, axis=0) <= 1).all(), f"{spec.labels[i]} overlaps another shape at t={t}"
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        spec_at(1.5)


def test_moving_mask_is_where_the_static_render_differs(dyn):
    full, static, moving = dyn.images, dyn.meta["static_images"], dyn.meta["moving_mask"]
    diff = np.abs(full - static).max(axis=-1)
    assert 0.01 < moving.mean() < 0.5 and moving.any(axis=(1, 2)).all()  # every frame sees a moving object
    np.testing.assert_array_equal(full[~moving], static[~moving])  # exactly the static content elsewhere
    assert not (diff > 0)[~moving].any()
    # where a moving object is first hit the colours differ; a supersampled edge could in principle
    # coincide with the colour behind it: measured 100% at these settings, asserted >= 98%
    assert (diff[moving] > 1e-6).mean() >= 0.98
    # the static content's depth is the scene's off the mask; on it a moving object stands in front
    depth, still = dyn.depth, dyn.meta["static_depth"]
    np.testing.assert_array_equal(depth[~moving], still[~moving])
    front = moving & (depth != still)
    assert front.sum() >= 0.6 * moving.sum()  # the rest: edges the centre ray misses (73 % at 24 x 24)
    assert np.all((still[front] == 0) | (still[front] > depth[front]))  # behind it, or nothing (background)
    # the moving objects really move: the static renders alone would not change with time
    assert np.abs(full[0] - full[VIEWS - 1]).max() > 0.1


def test_frames_are_rendered_at_their_own_time(dyn):
    from frugal_jax.data.synthetic import render_view

    for i in (0, VIEWS // 2, VIEWS + 1):
        spec = dyn.meta["spec_at"](float(dyn.times[i]))
        out = render_view(spec, dyn.intrinsics[i], dyn.c2w[i], H, W, 2)
        np.testing.assert_allclose(dyn.images[i], out["rgb"], atol=1e-6)
        np.testing.assert_allclose(dyn.masks[i], out["alpha"], atol=1e-6)


# ----------------------------------------------------------------------------- D-NeRF


def test_dnerf_round_trip(dyn, dnerf_dir):
    assert detect_format(dnerf_dir) == "dnerf"
    doc = json.loads((dnerf_dir / "transforms_train.json").read_text())
    assert set(doc["frames"][0]) == {"file_path", "rotation", "time", "transform_matrix"}
    assert "camera_angle_x" in doc
    loaded = load_scene(dnerf_dir)
    assert loaded.fmt == "dnerf" and loaded.n_views == dyn.n_views
    np.testing.assert_array_equal(loaded.train_ids, dyn.train_ids)
    np.testing.assert_array_equal(loaded.test_ids, dyn.test_ids)
    np.testing.assert_array_equal(loaded.val_ids, dyn.val_ids)
    np.testing.assert_array_equal(loaded.times, dyn.times)
    np.testing.assert_allclose(loaded.c2w, dyn.c2w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(loaded.intrinsics, dyn.intrinsics, rtol=1e-6, atol=1e-6)
    assert np.abs(loaded.images - dyn.images).max() <= QUANT
    assert np.abs(loaded.masks - dyn.masks).max() <= 0.5 * QUANT + 1e-6
    np.testing.assert_allclose(loaded.depth, dyn.depth, atol=1e-6)
    # views are in the same order: make_scene's per-view meta lines up with the loaded views
    for i in range(dyn.n_views):
        m = dyn.meta["moving_mask"][i]
        assert np.abs(loaded.images[i][~m] - dyn.meta["static_images"][i][~m]).max(initial=0) <= QUANT
    assert load_scene(dnerf_dir, fmt="dnerf", views=3).times[load_scene(dnerf_dir, views=3).train_ids].tolist() == \
        [0.0, 0.5, 1.0]


def test_detection_dnerf_vs_blender(dnerf_dir, tmp_path):
    obj = write_scene(make_scene("object", width=8, height=8, views=2, test_views=1), "blender", tmp_path / "obj")
    assert detect_format(obj) == "blender" and load_scene(obj).times is None
    root = _copy(dnerf_dir, tmp_path)
    for split in ("train", "val", "test"):  # without any time it is a plain Blender scene
        p = root / f"transforms_{split}.json"
        doc = json.loads(p.read_text())
        for fr in doc["frames"]:
            del fr["time"]
        p.write_text(json.dumps(doc))
    assert detect_format(root) == "blender"
    assert load_scene(root).times is None
    with pytest.raises(SceneFormatError, match="transforms_train.json: missing key 'time' in frame 0"):
        load_scene(root, fmt="dnerf")


def test_dynerf_detection_and_llff(dynerf_dir, tmp_path):
    assert detect_format(dynerf_dir) == "dynerf"
    root = _copy(dynerf_dir, tmp_path)
    for v in root.glob("cam*.mp4"):
        v.unlink()
    assert detect_format(root) == "llff"


# ----------------------------------------------------------------------------- DyNeRF


def test_dynerf_round_trip(rig, dynerf_dir):
    assert sorted(p.name for p in dynerf_dir.glob("*.mp4")) == [f"cam{c:02d}.mp4" for c in range(CAMS)]
    assert np.load(dynerf_dir / "poses_bounds.npy").shape == (CAMS, 17)
    loaded = load_scene(dynerf_dir)
    assert loaded.fmt == "dynerf" and loaded.ndc and loaded.n_views == CAMS * FRAMES
    # lossless H.264 RGB: only the 8-bit rounding of the frames remains
    assert np.abs(loaded.images - rig.images).max() <= 0.5 * QUANT + 1e-6
    np.testing.assert_array_equal(loaded.times, rig.times)
    np.testing.assert_allclose(loaded.times[:FRAMES], np.arange(FRAMES) / (FRAMES - 1), atol=1e-7)
    np.testing.assert_array_equal(loaded.test_ids, np.arange(FRAMES))  # cam00's frames
    np.testing.assert_array_equal(loaded.train_ids, np.arange(FRAMES, CAMS * FRAMES))
    np.testing.assert_array_equal(loaded.meta["camera_ids"], rig.meta["camera_ids"])
    np.testing.assert_allclose(loaded.intrinsics, rig.intrinsics, rtol=1e-9)
    # poses: undo the LLFF normalisation (recentring, bounds scale) and compare in the file's frame
    c2w = np.linalg.inv(loaded.meta["recenter"]) @ loaded.c2w
    c2w[:, :3, 3] /= loaded.meta["scale"]
    np.testing.assert_allclose(c2w, rig.c2w, rtol=0, atol=1e-9)
    # the rig is fixed: every frame of a camera has one pose
    assert np.ptp(rig.c2w[:FRAMES], axis=0).max() == 0.0
    assert not load_scene(dynerf_dir, ndc=False).ndc
    assert len(load_scene(dynerf_dir, views=3).train_ids) == 3


# ----------------------------------------------------------------------------- bad input


def _edit_frame(root, split, i, change):
    p = root / f"transforms_{split}.json"
    doc = json.loads(p.read_text())
    change(doc["frames"][i])
    p.write_text(json.dumps(doc))
    return p


def _set_time(value):
    return lambda fr: fr.__setitem__("time", value)


DNERF_CASES = {
    "missing time": (lambda fr: fr.pop("time"), "transforms_train.json", r"missing key 'time' in frame 1 \(./train/r_1\)"),
    "time above 1": (_set_time(1.5), "transforms_train.json", r"'time' of frame 1 \(./train/r_1\) is 1.5, outside"),
    "negative time": (_set_time(-0.1), "transforms_train.json", r"is -0.1, outside \[0, 1\]"),
    "NaN time": (_set_time(float("nan")), "transforms_train.json", r"'time' of frame 1 \(./train/r_1\) is not finite"),
    "string time": (_set_time("0.5"), "transforms_train.json", r"must be a number in \[0, 1\], found '0.5'"),
}


@pytest.mark.parametrize("case", sorted(DNERF_CASES))
def test_dnerf_bad_time(case, dnerf_dir, tmp_path):
    change, name, problem = DNERF_CASES[case]
    root = _copy(dnerf_dir, tmp_path)
    path = _edit_frame(root, "train", 1, change)
    assert detect_format(root) == "dnerf"
    with pytest.raises(SceneFormatError, match=problem) as err:
        load_scene(root)
    assert err.value.path == path and name in str(err.value)


def test_dnerf_repeated_frame_with_another_time(dnerf_dir, tmp_path):
    root = _copy(dnerf_dir, tmp_path)
    _edit_frame(root, "val", 0, _set_time(0.123))  # val lists the test files again; views go train, val, test
    with pytest.raises(SceneFormatError, match=r"frame 0 \(r_0.png\) lists r_0.png again with time 0, but "
                                               "transforms_val.json gives it time 0.123") as err:
        load_scene(root)
    assert err.value.path == root / "transforms_test.json"


def _truncate(root):
    p = root / "cam01.mp4"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return p, "cannot be decoded as a video"


def _drop_video(root):
    (root / f"cam{CAMS - 1:02d}.mp4").unlink()
    return root / "poses_bounds.npy", f"has {CAMS} camera rows but the folder holds {CAMS - 1} videos"


def _fewer_frames(rig):
    def damage(root):
        p = root / "cam02.mp4"
        write_video_lossless(p, rig.images[2 * FRAMES: 3 * FRAMES - 1])
        return p, f"holds {FRAMES - 1} frames but cam00.mp4 holds {FRAMES}"
    return damage


def _other_size(rig):
    def damage(root):
        p = root / "cam01.mp4"
        write_video_lossless(p, rig.images[FRAMES: 2 * FRAMES, :-2])
        return p, f"frame size {W}x{H - 2} \\(WxH\\) differs from {W}x{H} of cam00.mp4"
    return damage


def _garbage(root):
    p = root / "cam00.mp4"
    p.write_bytes(b"not a video" * 20)
    return p, "cannot be decoded as a video"


@pytest.mark.parametrize("case", ["truncated", "missing video", "fewer frames", "other size", "garbage"])
def test_dynerf_bad_videos(case, rig, dynerf_dir, tmp_path):
    damage = {"truncated": _truncate, "missing video": _drop_video, "fewer frames": _fewer_frames(rig),
              "other size": _other_size(rig), "garbage": _garbage}[case]
    root = _copy(dynerf_dir, tmp_path)
    path, problem = damage(root)
    with pytest.raises(SceneFormatError, match=problem) as err:
        load_scene(root)
    assert err.value.path == path and path.name in str(err.value)


def test_dynerf_extra_video(dynerf_dir, tmp_path):
    root = _copy(dynerf_dir, tmp_path)
    shutil.copy(root / "cam00.mp4", root / f"cam{CAMS:02d}.mp4")
    with pytest.raises(SceneFormatError, match=f"poses_bounds.npy: has {CAMS} camera rows but the folder holds "
                                               f"{CAMS + 1} videos"):
        load_scene(root)


# ----------------------------------------------------------------------------- built-in data and the CLI


def test_resolve_data_renders_and_caches_dynamic(tmp_path, monkeypatch):
    monkeypatch.setenv("FRUGAL_JAX_CACHE", str(tmp_path))
    assert NATIVE_FORMAT["dynamic"] == "dnerf"
    scene = resolve_data("dynamic", width=8, height=8, views=5)
    folders = list((tmp_path / "scenes").iterdir())
    assert [f.name for f in folders] == ["dynamic-dnerf-8x8-v50-s0"]  # default: 50 training frames
    assert scene.fmt == "dnerf" and scene.n_views == 50 + 20 and len(scene.train_ids) == 5
    kept = np.round(np.linspace(0, 49, 5))  # the uniform few-view protocol over the 50 frames
    np.testing.assert_allclose(scene.times[scene.train_ids], kept / 49, atol=1e-7)
    again = resolve_data("dynamic", width=8, height=8, views=5)  # from the cache
    np.testing.assert_array_equal(again.images, scene.images)


@pytest.mark.parametrize("fmt, args, n_views", [
    ("dnerf", ["--views", "3", "--test-views", "2"], 5),
    ("dynerf", ["--views", "2", "--frames", "3"], 6),
])
def test_cli_make_scene_dynamic(fmt, args, n_views, tmp_path, capsys):
    out = tmp_path / fmt
    rc = main(["make-scene", "dynamic", "--format", fmt, "--out", str(out), "--width", "8", "--height", "8", *args])
    assert rc == 0 and capsys.readouterr().out == f"wrote {out}\n"
    assert detect_format(out) == fmt
    loaded = load_scene(out)
    assert loaded.n_views == n_views and loaded.times is not None


def test_cli_make_scene_dynerf_needs_the_dynamic_scene(tmp_path, capsys):
    rc = main(["make-scene", "object", "--format", "dynerf", "--out", str(tmp_path / "x"), "--width", "8",
               "--height", "8"])
    assert rc == 2
    assert "dynerf format stores multi-view videos of the dynamic scene" in capsys.readouterr().err
