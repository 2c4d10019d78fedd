"""gt_mesh.ply: written next to every synthetic scene, loaded into the loaded scene's frame.

The check is geometric: each GT vertex must land on the same pixel in a loaded
camera as the original vertex does in the original camera. LLFF (scale and
recentring) and DTU (the unit-sphere frame of scale_mat) move the world, so a
mesh left in the file's frame would miss by whole pixels there.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from frugal_jax import cameras
from frugal_jax.data import SceneFormatError, load_scene
from frugal_jax.data.synthetic import make_scene, write_scene

FORMATS = ("blender", "llff", "dtu")


@pytest.fixture(scope="module")
def scenes():
    return {"object": make_scene("object", width=16, height=12, views=3, test_views=2),
            "forward": make_scene("forward", width=16, height=12, views=6)}


@pytest.fixture(scope="module")
def written(scenes, tmp_path_factory):
    """{fmt: (original scene, folder written)}; blender and dtu get the object, llff the forward scene."""
    root = tmp_path_factory.mktemp("gt_mesh")
    out = {}
    for fmt in FORMATS:
        s = scenes["forward" if fmt == "llff" else "object"]
        out[fmt] = s, write_scene(s, fmt, root / fmt)
    return out


def _original_view(fmt, s):
    """Original view index of each loaded view: blender loads train, val, test (val repeats test here)."""
    if fmt == "blender":
        return np.concatenate([s.train_ids, s.val_ids, s.test_ids])
    return np.arange(s.n_views)


@pytest.mark.parametrize("fmt", FORMATS)
def test_gt_mesh_projects_like_the_original(fmt, written):
    s, folder = written[fmt]
    assert (folder / "gt_mesh.ply").is_file()
    loaded = load_scene(folder)
    mesh0, mesh1 = s.meta["mesh"], loaded.meta["mesh"]
    assert isinstance(mesh1, trimesh.Trimesh)
    np.testing.assert_array_equal(mesh1.faces, mesh0.faces)  # unprocessed: same vertices, same order
    X0 = np.asarray(mesh0.vertices, dtype=np.float64)
    X0_f32 = X0.astype(np.float32).astype(np.float64)  # what the PLY stores
    X1 = np.asarray(mesh1.vertices, dtype=np.float64)
    order = _original_view(fmt, s)
    assert len(order) == loaded.n_views
    if fmt == "blender":
        scale = 1.0
    elif fmt == "llff":
        scale = loaded.meta["scale"]
    else:
        scale = 1.0 / loaded.meta["scale_mat"][0][0, 0]
    for j, i in enumerate(order):
        uv0, z0 = cameras.project(X0, s.intrinsics[i], s.c2w[i])
        uv0_f32, _ = cameras.project(X0_f32, s.intrinsics[i], s.c2w[i])
        uv1, z1 = cameras.project(X1, loaded.intrinsics[j], loaded.c2w[j])
        front = z0 > 0.5 * s.near
        inside = front & np.all((uv0 >= 0) & (uv0 <= [s.width, s.height]), axis=-1)
        assert inside.sum() > 1000, "the mesh should fill much of every view"
        assert np.abs(uv1 - uv0)[front].max() < 1e-5
        # against the stored float32 vertices only the frame change is left: float64 round-off
        assert np.abs(uv1 - uv0_f32)[front].max() < 1e-9
        # depths scale with the frame: 1 (blender), LLFF's scale, 1 / sphere radius (DTU)
        np.testing.assert_allclose(z1[front], scale * z0[front], rtol=1e-6)


def test_dtu_gt_mesh_is_in_the_unit_sphere(written):
    _, folder = written["dtu"]
    mesh = load_scene(folder).meta["mesh"]
    r = np.linalg.norm(mesh.vertices, axis=-1)
    assert r.max() < 1.0 and r.max() > 0.9  # the writer's sphere is 5% larger than the mesh


def test_downsampled_load_keeps_the_mesh_aligned(written):
    s, folder = written["llff"]
    loaded = load_scene(folder, downsample=4)  # reads images_4/; K / 4, world frame unchanged
    X0, X1 = np.asarray(s.meta["mesh"].vertices), np.asarray(loaded.meta["mesh"].vertices)
    for i in range(s.n_views):
        uv0, z0 = cameras.project(X0, s.intrinsics[i], s.c2w[i])
        uv1, _ = cameras.project(X1, loaded.intrinsics[i], loaded.c2w[i])
        front = z0 > 0.5 * s.near
        assert np.abs(uv1 - uv0 / 4)[front].max() < 1e-5 / 4


@pytest.mark.parametrize("fmt", FORMATS)
def test_no_mesh_no_file_no_key(fmt, scenes, tmp_path):
    s = scenes["forward" if fmt == "llff" else "object"]
    bare = dataclasses.replace(s, meta={k: v for k, v in s.meta.items() if k != "mesh"})
    folder = write_scene(bare, fmt, tmp_path / fmt)
    assert not (folder / "gt_mesh.ply").exists()
    assert "mesh" not in load_scene(folder).meta


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("content, problem", [
    (b"not a mesh at all", "cannot be read as a PLY mesh"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\n", "cannot be read as a PLY mesh"),
    (None, "holds no triangles"),  # a valid PLY point cloud
])
def test_corrupt_gt_mesh_is_refused(fmt, content, problem, written, tmp_path):
    import shutil

    _, folder = written[fmt]
    copy = shutil.copytree(folder, tmp_path / fmt)
    path = copy / "gt_mesh.ply"
    if content is None:
        trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(path)
    else:
        path.write_bytes(content)
    with pytest.raises(SceneFormatError, match=problem) as info:
        load_scene(copy)
    assert info.value.path == path
    assert str(path) in str(info.value)


def test_gt_mesh_folder_is_refused(written, tmp_path):
    import shutil

    _, folder = written["blender"]
    copy = shutil.copytree(folder, tmp_path / "bl")
    (copy / "gt_mesh.ply").unlink()
    (copy / "gt_mesh.ply").mkdir()
    with pytest.raises(SceneFormatError, match="expected a mesh file but found a folder"):
        load_scene(copy)
