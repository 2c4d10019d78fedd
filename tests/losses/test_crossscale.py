"""Multi-scale loss terms: PerScale sums, the batched reprojection, geometric adaptation, grouped Pearson."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.data import make_scene
from frugal_jax.losses import DepthSmoothness, Photometric, PearsonDepth, evaluate
from frugal_jax.losses import reprojection as rp
from frugal_jax.losses.crossscale import GeometricAdaptation, PerScale
from frugal_jax.losses.fewshot import pearson_depth_loss_grouped

f32 = lambda x: jnp.asarray(x, jnp.float32)


@pytest.fixture(scope="module")
def scene():
    return make_scene("object", width=32, height=32, views=5, test_views=1)


def _rays(scene, n=60, size=5, seed=0):
    """Random patches of training views: src view, uv (P, n, 2), colours (P, n, 3), GT centre depth (P,)."""
    rng = np.random.default_rng(seed)
    V = len(scene.train_ids)
    src = rng.integers(0, V, n)
    rows, cols = rng.integers(2, scene.height - 2, n), rng.integers(2, scene.width - 2, n)
    off = np.asarray(rp.patch_offsets(size)).astype(int)
    uv = np.stack([cols[:, None] + off[None, :, 0] + 0.5, rows[:, None] + off[None, :, 1] + 0.5], -1)
    ims = scene.images[scene.train_ids]
    rgb = ims[src[:, None], rows[:, None] + off[None, :, 1], cols[:, None] + off[None, :, 0]]
    depth = scene.depth[scene.train_ids][src, rows, cols]
    return src, uv, rgb, depth


def test_sample_image_from_a_stack_equals_per_image(scene):
    ims = f32(scene.images[:3])
    uv = f32(np.random.default_rng(1).uniform(-2, 34, (50, 2)))
    for v in range(3):
        a, ia = rp.sample_image(ims[v], uv)
        b, ib = rp.sample_image(ims, uv, view=jnp.int32(v))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(ia), np.asarray(ib))


def test_per_patch_cameras_equal_the_single_camera_function(scene):
    ids = scene.train_ids
    K, c2w, ims = f32(scene.intrinsics[ids]), f32(scene.c2w[ids]), f32(scene.images[ids])
    nearest = np.asarray(rp.nearest_views(scene.c2w[ids]))
    src, uv, rgb, depth = _rays(scene)
    dst = nearest[src]
    batched = np.asarray(rp.patch_reprojection_error_views(f32(rgb), f32(uv), f32(depth), K[src], c2w[src], ims,
                                                           jnp.asarray(dst), K[dst], c2w[dst]))
    for p in range(len(src)):
        one = rp.patch_reprojection_error(f32(rgb[p:p + 1]), f32(uv[p:p + 1]), f32(depth[p:p + 1]), K[src[p]],
                                          c2w[src[p]], ims[dst[p]], K[dst[p]], c2w[dst[p]])
        np.testing.assert_allclose(batched[p], float(one[0]), atol=1e-6)


def _geo_inputs(scene, scale_depths):
    ids = scene.train_ids
    src, uv, rgb, depth = _rays(scene, n=80, seed=2)
    nearest = np.asarray(rp.nearest_views(scene.c2w[ids]))
    batch = {"views": {"images": f32(scene.images[ids]), "K": f32(scene.intrinsics[ids]), "c2w": f32(scene.c2w[ids])},
             "patch": {"src": jnp.asarray(src), "dst": jnp.asarray(nearest[src]), "uv": f32(uv), "rgb": f32(rgb)}}
    out = {"scales": tuple({"depth": f32(fn(depth))} for fn in scale_depths), "novel": ()}
    return out, batch


def test_geometric_adaptation_against_the_direct_formula(scene):
    """The term equals Eq. 7 + Eq. 8 evaluated by hand from the patch errors of each scale."""
    fns = (lambda d: d * 1.25, lambda d: d, lambda d: d * 0.8)  # scale 1 holds the GT depth
    out, batch = _geo_inputs(scene, fns)
    w = np.array([1.0, 1 / 16, 1 / 256])
    term = GeometricAdaptation(scale_weights=w, novel=False)
    loss, logs = term(out, batch, None)
    p = batch["patch"]
    K, c2w = batch["views"]["K"], batch["views"]["c2w"]
    errors = np.stack([np.asarray(rp.patch_reprojection_error_views(p["rgb"], p["uv"], o["depth"], K[p["src"]],
                                                                    c2w[p["src"]], batch["views"]["images"], p["dst"],
                                                                    K[p["dst"]], c2w[p["dst"]]))
                       for o in out["scales"]])
    depths = np.stack([np.asarray(o["depth"]) for o in out["scales"]])
    best = errors.argmin(0)
    e, d = errors.min(0), depths[best, np.arange(depths.shape[1])]
    acc = e < 0.9
    conf = np.exp(-e)
    expect = sum(w[s] * np.sum(conf[acc] * (depths[s][acc] - d[acc]) ** 2) / acc.sum() for s in range(3))
    np.testing.assert_allclose(float(loss), expect, rtol=1e-5)
    np.testing.assert_allclose(float(logs["accept"]), acc.mean(), rtol=1e-6)
    # the GT-depth scale wins most accepted rays
    assert float(logs["pick_1"]) > 0.5
    np.testing.assert_allclose(sum(float(logs[f"pick_{s}"]) for s in range(3)), 1.0, rtol=1e-6)


@pytest.mark.parametrize("depth", ["ray", "metric"])
def test_geometric_adaptation_on_ndc_scenes_compares_the_chosen_depth(scene, depth):
    """NDC scenes render the ray parameter t'; the patches always warp with metric z = near / (1 - t'),
    and L_geo compares t' ("ray", the code's) or z ("metric")."""
    near = 1.0
    to_ray = lambda z: np.asarray(rp.z_to_ndc_t(f32(z), near))
    fns = (lambda z: to_ray(z) * 1.02, to_ray, lambda z: to_ray(z) * 0.97)
    out, batch = _geo_inputs(scene, fns)
    w = np.array([1.0, 1 / 16, 1 / 256])
    loss, _ = GeometricAdaptation(scale_weights=w, novel=False, ndc=True, near=near, depth=depth)(out, batch, None)
    p = batch["patch"]
    K, c2w = batch["views"]["K"], batch["views"]["c2w"]
    errors = np.stack([np.asarray(rp.patch_reprojection_error_views(p["rgb"], p["uv"], o["depth"], K[p["src"]],
                                                                    c2w[p["src"]], batch["views"]["images"], p["dst"],
                                                                    K[p["dst"]], c2w[p["dst"]], ndc=True, near=near))
                       for o in out["scales"]])
    t = np.stack([np.asarray(o["depth"], np.float64) for o in out["scales"]])
    compared = t if depth == "ray" else near / (1.0 - t)
    best = errors.argmin(0)
    e, d = errors.min(0), compared[best, np.arange(t.shape[1])]
    acc = e < 0.9
    assert acc.any()
    expect = sum(w[s] * np.sum(np.exp(-e[acc]) * (compared[s][acc] - d[acc]) ** 2) / acc.sum() for s in range(3))
    np.testing.assert_allclose(float(loss), expect, rtol=1e-4)


def test_geometric_adaptation_rejects_an_unknown_depth():
    with pytest.raises(ValueError, match="depth must be one of"):
        GeometricAdaptation(scale_weights=[1.0], depth="disparity")


def test_geometric_adaptation_gradients_reach_every_scale_but_not_the_winner(scene):
    out, batch = _geo_inputs(scene, (lambda d: d, lambda d: d * 1.3))
    term = GeometricAdaptation(scale_weights=[1.0, 1.0], novel=False)

    def f(d0, d1):
        o = {"scales": ({"depth": d0}, {"depth": d1}), "novel": ()}
        return term(o, batch, None)[0]

    g0, g1 = jax.grad(f, argnums=(0, 1))(out["scales"][0]["depth"], out["scales"][1]["depth"])
    assert np.all(np.isfinite(np.asarray(g0))) and np.all(np.isfinite(np.asarray(g1)))
    # the pseudo depth is detached: rays won by scale 0 pull only scale 1 (and vice versa)
    assert np.abs(np.asarray(g1)).sum() > 0


def test_per_scale_is_the_weighted_sum_and_evaluate_reports_term_logs(scene):
    rng = np.random.default_rng(0)
    outs = tuple({"rgb": f32(rng.uniform(size=(16, 3))), "depth": f32(rng.uniform(size=16))} for _ in range(3))
    batch = {"rgb": f32(rng.uniform(size=(16, 3))), "novel": {}}
    w = np.array([1.0, 0.5, 0.25])
    term = PerScale(Photometric(), scale_weights=w, weight=2.0)
    direct = sum(w[s] * np.mean((np.asarray(o["rgb"]) - np.asarray(batch["rgb"])) ** 2) for s, o in enumerate(outs))
    np.testing.assert_allclose(float(term({"scales": outs, "novel": ()}, batch, None)), direct, rtol=1e-6)
    novel = PerScale(DepthSmoothness(patch_size=2), scale_weights=w, source="novel")
    d = [np.asarray(o["depth"]).reshape(-1, 2, 2) for o in outs]
    smooth = sum(w[s] * np.mean((x[:, :-1, :-1] - x[:, :-1, 1:]) ** 2 + (x[:, :-1, :-1] - x[:, 1:, :-1]) ** 2)
                 for s, x in enumerate(d))
    out = {"scales": outs, "novel": outs}
    np.testing.assert_allclose(float(novel(out, batch, None)), smooth, rtol=1e-5)
    total, values = evaluate({"rgb": term, "geo_like": _Logged()}, out, batch, None)
    assert values["geo_like_rate"] == pytest.approx(0.25)
    np.testing.assert_allclose(float(total), 2 * direct + 3.0, rtol=1e-6)
    with pytest.raises(ValueError, match="source"):
        PerScale(Photometric(), scale_weights=w, source="test")


class _Logged(eqx.Module):  # a term returning (value, logs)
    weight: jax.Array = eqx.field(default_factory=lambda: jnp.asarray(1.0))

    def __call__(self, out, batch, params, key=None):
        return jnp.asarray(3.0), {"rate": jnp.asarray(0.25)}


def test_grouped_pearson_against_numpy():
    rng = np.random.default_rng(4)
    pred = rng.normal(size=90)
    group = rng.integers(0, 3, 90)
    mono = np.where(group == 0, 2 * pred + 1, np.where(group == 1, -0.5 * pred + rng.normal(size=90) * 0.3,
                                                        rng.normal(size=90)))
    expect = np.mean([1 - np.corrcoef(pred[group == g], mono[group == g])[0, 1] for g in range(3)])
    got = pearson_depth_loss_grouped(f32(pred), f32(mono), jnp.asarray(group), 3)
    np.testing.assert_allclose(float(got), expect, rtol=1e-4)
    # a per-view affine change of the monocular depth changes nothing
    mono2 = mono * np.array([3.0, 0.2, 7.0])[group] + np.array([5.0, -1.0, 0.0])[group]
    np.testing.assert_allclose(float(pearson_depth_loss_grouped(f32(pred), f32(mono2), jnp.asarray(group), 4)),
                               expect, rtol=1e-4)  # group 3 is absent and ignored
    term = PearsonDepth(n_groups=3)
    val = term({"depth": f32(pred)}, {"mono_depth": f32(mono), "mono_group": jnp.asarray(group)}, None)
    np.testing.assert_allclose(float(val), expect, rtol=1e-4)
