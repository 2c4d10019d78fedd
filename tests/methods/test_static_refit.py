"""The refitted static split (frugal_jax.methods.static_refit) on a constructed scene with a closed-form blocker."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from frugal_jax.fields.moving import MaskedDensity
from frugal_jax.fields.planes import DYNAMIC_AXES, LinearDecoder, PlaneField, init_planes, time_plane_ids
from frugal_jax.cameras import intrinsics, look_at, pixel_centers, pixel_rays
from frugal_jax.methods.static_refit import refit_static, residual_round, still_rays
from frugal_jax.methods.view_agreement import ImageRays
from frugal_jax.render.images import render_image_rays
from frugal_jax.render.occupancy import dense_points
from frugal_jax.render.volume import RenderSettings

BOX = jnp.asarray([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
SETTINGS = RenderSettings(n_samples=48, near=0.0, far=10.0, sampling="box", step=2.0 / 40)


class Blocker(eqx.Module):
    """A closed-form dynamic field: sigma = 50 in the cube |x| < 0.3 before t = 0.5, 0 elsewhere and after."""

    aabb: jax.Array

    def density(self, x, t):
        return 50.0 * (jnp.abs(x).max(-1) < 0.3) * (t < 0.5)


def field(seed: int) -> PlaneField:
    key = jax.random.PRNGKey(seed)
    planes = init_planes(DYNAMIC_AXES, (8, 8, 8, 4), 4, key)  # space-time planes at the identity
    return PlaneField((planes,), LinearDecoder(4, width=16, hidden_layers=1, key=key), BOX, DYNAMIC_AXES, "hp")


@pytest.fixture(scope="module")
def problem():
    """Rays along z through a 6 x 6 grid of (x, y), each at t = 0.25 and t = 0.75, coloured by another
    plane field; the removed voxels are the grid points of the blocker's cube."""
    xy = np.stack(np.meshgrid(np.linspace(-0.8, 0.8, 6), np.linspace(-0.8, 0.8, 6)), -1).reshape(-1, 2)
    o = np.concatenate([xy, np.full((36, 1), -3.0)], 1).repeat(2, 0).astype(np.float32)
    d = np.broadcast_to(np.float32([0.0, 0.0, 1.0]), o.shape).copy()
    times = np.tile(np.float32([0.25, 0.75]), 36)
    target = render_image_rays(field(7), None, o, d, SETTINGS, 72, times)["rgb"]
    rays = {"origins": o, "directions": d, "rgb": target.astype(np.float32), "times": times}
    removed = (np.abs(np.asarray(dense_points(BOX, (16, 16, 16)))).max(-1) < 0.3)
    hits = (np.abs(o[:, :2]).max(-1) < 0.3) & (times < 0.5)  # rays that meet the blocker, closed form
    return rays, removed, hits


def refit(problem, **kw):
    rays, removed, _ = problem
    return refit_static(field(0), Blocker(BOX), removed, None, rays, SETTINGS, batch_rays=64, plane_tv=1e-4, chunk=72,
                        progress=False, **{"steps": 40, **kw})


def test_refit_trains_the_space_planes_on_the_rays_the_moving_content_leaves_alone(problem):
    rays, removed, hits = problem
    refitted, info = refit(problem)
    assert info["kept_rays"] == pytest.approx(1 - hits.mean())  # 4 of the 36 columns, at t = 0.25 only
    assert isinstance(refitted, MaskedDensity)
    start = field(0)
    for i in time_plane_ids(DYNAMIC_AXES):  # the space-time planes stay constant in time: the part stays static
        np.testing.assert_array_equal(np.asarray(refitted.field.planes[0][i]), np.asarray(start.planes[0][i]))
    assert not np.array_equal(np.asarray(refitted.field.planes[0][0]), np.asarray(start.planes[0][0]))
    inside = dense_points(BOX, (16, 16, 16))[removed]
    assert float(jnp.abs(refitted.density(inside, jnp.zeros(len(inside)))).max()) == 0.0

    def error(f):
        kept = ~hits
        out = render_image_rays(f, None, rays["origins"][kept], rays["directions"][kept], SETTINGS, 72,
                                rays["times"][kept])["rgb"]
        return float(np.mean((out - rays["rgb"][kept]) ** 2))

    assert error(refitted) < 0.5 * error(MaskedDensity.from_voxels(start, removed))


def test_refit_refusals(problem):
    rays, removed, _ = problem
    wavy = field(0)
    wavy = eqx.tree_at(lambda f: f.planes[0][2], wavy, wavy.planes[0][2].at[:, 0].set(2.0))
    with pytest.raises(ValueError, match="constant in time"):
        refit_static(wavy, Blocker(BOX), removed, None, rays, SETTINGS, batch_rays=64, plane_tv=0.0, chunk=72)
    with pytest.raises(ValueError, match="no training ray"):
        refit(problem, max_weight=-1.0)
    with pytest.raises(ValueError, match="at least one step"):
        refit(problem, steps=0)
    with pytest.raises(ValueError, match="one bool per ray"):
        refit(problem, keep=np.ones(len(rays["rgb"]) - 1, bool))
    with pytest.raises(ValueError, match="selects no training ray"):
        refit(problem, keep=np.zeros(len(rays["rgb"]), bool))


def test_refit_trains_on_given_rays(problem):
    """An explicit ``keep`` replaces the weight test: here every other ray."""
    rays, removed, _ = problem
    keep = np.arange(len(rays["rgb"])) % 2 == 0
    _, info = refit(problem, keep=keep, steps=2, max_weight=-1.0)  # max_weight alone would keep no ray
    assert info["kept_rays"] == 0.5


class Still(eqx.Module):
    """A slab filling z > 0.5 of the box (sigma = 50) in a slowly varying colour; with ``cube``, also the
    blocker's cube before t = 0.5, in red."""

    aabb: jax.Array
    cube: bool = eqx.field(static=True)

    def density_and_features(self, x, t=None):
        inside = (jnp.abs(x).max(-1) < 0.3) & (t < 0.5) if self.cube else jnp.zeros(x.shape[0], bool)
        colour = jnp.stack([0.5 + 0.1 * jnp.sin(x[:, 0]), 0.5 + 0.1 * jnp.cos(x[:, 1]), jnp.full(x.shape[0], 0.4)], -1)
        return 50.0 * ((x[:, 2] > 0.5) | inside), jnp.where(inside[:, None], jnp.array([1.0, 0.0, 0.0]), colour)

    def density(self, x, t=None):
        return self.density_and_features(x, t)[0]

    def rgb_from_features(self, feat, d):
        return feat


@pytest.fixture(scope="module")
def slab():
    """Four 12 x 12 images of the slab, the cube there at t = 0.25: image 0 (t = 0.25) shows no cube, as if
    the full field had invented it; images 1 and 2 see the slab at t = 0.75; image 3 shows the red cube at
    t = 0.25 from image 0's camera. ``static``: the cube-free field without the cube's voxels."""
    eyes, times, size = ((0.0, 0.0, -3.0), (0.6, 0.2, -3.0), (-0.5, -0.6, -3.0), (0.0, 0.0, -3.0)), (0.25, 0.75, 0.75, 0.25), 12
    k = intrinsics(24.0, 24.0, size / 2, size / 2)
    layout = ImageRays(np.stack([k] * 4), np.stack([look_at(e, (0.0, 0.0, 0.5), up=(0.0, 1.0, 0.0)) for e in eyes]),
                       size, size)
    o, d = (x.reshape(-1, 3).astype(np.float32) for x in pixel_rays(
        layout.intrinsics[:, None, None], layout.c2w[:, None, None], np.broadcast_to(pixel_centers(size, size),
                                                                                   (4, size, size, 2))))
    t = np.repeat(np.float32(times), size * size)
    full, clean = Still(BOX, cube=True), Still(BOX, cube=False)
    image = np.repeat(np.arange(4), size * size)
    rgb = np.where((image == 0)[:, None], render_image_rays(clean, None, o, d, SETTINGS, 144, t)["rgb"],
                   render_image_rays(full, None, o, d, SETTINGS, 144, t)["rgb"]).astype(np.float32)
    rays = {"origins": o, "directions": d, "rgb": rgb, "times": t}
    static = MaskedDensity.from_voxels(clean, np.abs(np.asarray(dense_points(BOX, (16, 16, 16)))).max(-1) < 0.35)
    return {"full": full, "static": static, "rays": rays, "layout": layout, "image": image, "size": size}


def with_half_red(rays: dict, index: int) -> dict:
    """``rays`` with the colour of ray ``index`` half red, as if the cube covered half of its pixel."""
    mixed = dict(rays, rgb=rays["rgb"].copy())
    mixed["rgb"][index] = 0.5 * (mixed["rgb"][index] + np.float32([1.0, 0.0, 0.0]))
    return mixed


def test_still_rays_keep_again_the_dropped_rays_the_other_views_agree_with(slab):
    """The weight test drops the rays through the cube in images 0 and 3; the other views agree with image 0's,
    not with image 3's red."""
    full, static, rays, layout, image, size = (slab[k] for k in ("full", "static", "rays", "layout", "image", "size"))
    o, d, t = rays["origins"], rays["directions"], rays["times"]
    args = (full, static, None, rays, SETTINGS, 144)
    weight = still_rays(*args)
    np.testing.assert_array_equal(weight, still_rays(*args, layout=layout, agree_mse=None))  # the weight test alone
    through = render_image_rays(full, None, o, d, SETTINGS, 144, t)["rgb"][:, 1] < 0.2  # red: the cube in front
    np.testing.assert_array_equal(~weight, through)  # the weight test drops the rays the cube stops
    assert through[image == 0].sum() > 10 and through[image == 3].sum() > 10
    agreed = still_rays(*args, layout=layout)
    np.testing.assert_array_equal(agreed[image != 0], weight[image != 0])  # image 3's red is no still content
    assert agreed[image == 0].all()  # images 1 and 2 see the slab behind the cube as image 0 shows it
    np.testing.assert_array_equal(still_rays(*args, layout=layout, agree_mse=-1.0), weight)
    # the outline test: a pixel of image 3 next to the cube's, half red as if the cube covered half of it, is
    # dropped; the other kept pixels next to the cube's the full field renders as they are, and they stay
    outline = np.flatnonzero(weight & layout.next_to(~weight) & (image == 3))
    assert len(outline) > 4
    mixed = with_half_red(rays, outline[0])
    outlined = still_rays(full, static, None, mixed, SETTINGS, 144, layout=layout, outline_mse=1e-3)
    expected = agreed.copy()
    expected[outline[0]] = False
    np.testing.assert_array_equal(outlined, expected)
    # the disagreement test drops that pixel too: the other images see the slab's colour where its ray ends in
    # the full field; every other pixel next to the cube's agrees with them
    disagreed = still_rays(full, static, None, mixed, SETTINGS, 144, layout=layout, disagree_mse=1e-3)
    np.testing.assert_array_equal(disagreed, expected)
    np.testing.assert_array_equal(still_rays(*args, layout=layout, disagree_mse=1e-3), agreed)
    with pytest.raises(ValueError, match="agree_rounds"):
        still_rays(*args, layout=layout, agree_rounds=0)
    with pytest.raises(ValueError, match="the layout describes 432 rays, the ray table has 576"):
        still_rays(*args, layout=ImageRays(layout.intrinsics[:3], layout.c2w[:3], size, size))


def test_residual_round_drops_the_outline_rays_a_refit_misses_and_keeps_again_those_it_reproduces(slab):
    """``static`` stands for the first refit: it renders the slab without the cube. Image 0's rays through the
    cube show the slab, so they are kept again; image 3's show the red cube, which it misses, so they stay
    dropped; the half-red pixel next to the cube's in image 3 is dropped; a wrong colour away from the cube stays."""
    static, rays, layout, image = (slab[k] for k in ("static", "rays", "layout", "image"))
    weight = still_rays(slab["full"], static, None, rays, SETTINGS, 144)
    outline = np.flatnonzero(weight & layout.next_to(~weight) & (image == 3))
    inside = np.flatnonzero(image == 1)[0]  # a corner of image 1, where no ray is dropped
    mixed = with_half_red(with_half_red(rays, outline[0]), inside)
    revised = residual_round(weight, static, None, mixed, SETTINGS, 144, layout)
    expected = weight | (image == 0)
    expected[outline[0]] = False
    np.testing.assert_array_equal(revised, expected)
    np.testing.assert_array_equal(residual_round(weight, static, None, mixed, SETTINGS, 144, layout, drop_mse=None),
                                  weight | (image == 0))
    drop_only = residual_round(weight, static, None, mixed, SETTINGS, 144, layout, admit_mse=None)
    np.testing.assert_array_equal(drop_only, weight & (np.arange(len(weight)) != outline[0]))
    np.testing.assert_array_equal(residual_round(weight, static, None, mixed, SETTINGS, 144, layout, drop_mse=1.0,
                                                 admit_mse=-1.0), weight)
    with pytest.raises(ValueError, match="the layout describes 576 rays, got 575 verdicts"):
        residual_round(weight[1:], static, None, mixed, SETTINGS, 144, layout)
