"""The moving-content mask (frugal_jax.fields.moving) on constructed alpha grids, and the masked field."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from frugal_jax.fields.moving import (MaskedDensity, VoxelWeight, alpha_over_time, drop_small_components,
                                     fill_slice_holes, moving_voxels, time_away)
from frugal_jax.render.occupancy import OccupancyGrid, dense_points
from frugal_jax.render.volume import RenderSettings, render_rays
from frugal_jax.fields.planes import DYNAMIC_AXES, LinearDecoder, PlaneField, init_planes

N, T = 40, 16


def ball(center, radius):
    """(N, N, N) bool voxels of the unit-index grid within ``radius`` of ``center`` (voxel units)."""
    i = np.indices((N, N, N)).transpose(1, 2, 3, 0) + 0.5
    return np.linalg.norm(i - np.asarray(center), axis=-1) <= radius


def turning_bar(angle):
    """A 16 x 6 x 10 voxel bar standing at (28, 28), turned by ``angle`` about the vertical (axis 2)."""
    i = np.indices((N, N, N)).transpose(1, 2, 3, 0) + 0.5
    c, s = np.cos(angle), np.sin(angle)
    u = (i[..., 0] - 28) * c + (i[..., 1] - 28) * s
    v = -(i[..., 0] - 28) * s + (i[..., 1] - 28) * c
    return (np.abs(u) <= 8) & (np.abs(v) <= 3) & (i[..., 2] >= 4) & (i[..., 2] <= 14)


@pytest.fixture(scope="module")
def scene():
    """Alpha over time of a still block and slab, a ball flying along x, a bar turning in place on the
    slab, a still block whose density wavers in time, and flicker."""
    rng = np.random.default_rng(0)
    still = np.zeros((N, N, N), bool)
    still[4:14, 4:16, 4:12] = True
    still[16:40, 16:40, 2:4] = True  # a slab the turning bar stands on, one voxel below it
    waver = np.zeros_like(still)
    waver[4:12, 30:38, 4:10] = True  # still content whose alpha swings between 0.35 and 0.8
    alpha, flying, turning = [], np.zeros_like(still), np.zeros_like(still)
    specks = rng.integers(0, N, size=(12, 3))
    near_objects = still | ball((28, 28, 9), 12) | ball((8, 34, 7), 8)
    specks = specks[[not near_objects[tuple(p)] for p in specks]]  # isolated, off the objects
    for k, t in enumerate(np.linspace(0, 1, T)):
        fly = ball((8 + 24 * t, 30, 30), 4)
        bar = turning_bar(np.pi * t)
        a = np.where(still | fly | bar, 0.95, 0.0) + rng.uniform(0, 0.1, (N, N, N))  # small flicker everywhere
        a[waver] = 0.575 + 0.225 * np.cos(2 * np.pi * t)
        a[tuple(specks.T)] = 0.9 * (k % 2)  # single voxels that blink
        alpha.append(a)
        flying |= fly
        turning |= bar
    core = np.logical_and.reduce([turning_bar(np.pi * t) for t in np.linspace(0, 1, T)])
    return np.stack(alpha), still, waver, flying, turning, core, specks


def test_mask_takes_whole_moving_objects_and_leaves_still_content(scene):
    alpha, still, waver, flying, turning, core, specks = scene
    assert not (waver & (still | flying)).any()
    mask = moving_voxels(alpha)
    assert core.sum() > 50 and mask[core].all()  # the turning bar's always-occupied core goes with it
    assert mask[flying].mean() > 0.99 and mask[turning].mean() > 0.99
    assert not mask[still].any()  # neither the block nor the slab right under the bar
    assert not mask[waver].any()  # never free, so never a seed
    assert not mask[tuple(specks.T)].any()  # isolated blinking voxels are flicker, not objects
    plain = (alpha.max(0) - alpha.min(0)) > 0.3
    assert not plain[core].any() and plain[waver].all()  # a per-voxel range test keeps the core, takes the waver
    assert moving_voxels(alpha, solid=None)[still].any()  # unprotected, the closing reaches into the slab


def test_fill_slice_holes_is_the_union_of_2d_fills():
    rng = np.random.default_rng(1)
    m = rng.uniform(size=(9, 10, 11)) > 0.55
    m[2, 2:7, 2:7] = True
    m[2, 3:6, 3:6] = False  # a hole in a slice of axis 0, open along axis 0
    expected = m.copy()
    for axis in range(3):
        for i in range(m.shape[axis]):
            sl = [slice(None)] * 3
            sl[axis] = i
            expected[tuple(sl)] |= ndimage.binary_fill_holes(m[tuple(sl)])
    out = fill_slice_holes(m)
    np.testing.assert_array_equal(out, expected)
    assert out[2, 3:6, 3:6].all() and not ndimage.binary_fill_holes(m)[2, 3:6, 3:6].all()


def test_drop_small_components_counts_26_neighbours():
    m = np.zeros((12, 12, 12), bool)
    m[1, 1, 1] = m[2, 2, 2] = m[3, 3, 3] = True  # 3 voxels joined only through corners
    m[6:8, 6:8, 6:8] = True  # 8 voxels
    m[10, 10, 1] = True  # 1 voxel
    expected = m.copy()
    expected[10, 10, 1] = False
    np.testing.assert_array_equal(drop_small_components(m, 3), expected)
    kept = drop_small_components(m, 4)
    assert kept.sum() == 8 and kept[6:8, 6:8, 6:8].all()
    assert not drop_small_components(m, 9).any()


def test_mask_refuses_a_grid_without_time():
    with pytest.raises(ValueError, match=r"\(T, N, N, N\)"):
        moving_voxels(np.zeros((8, 8, 8)))


class Ramp(eqx.Module):
    """A closed-form density: sigma = 20 t where x > 0, else 0."""

    aabb: jax.Array

    def density(self, x, t):
        return 20.0 * t * (x[:, 0] > 0)


def test_alpha_over_time_against_closed_form():
    box = np.array([[-1.0, -2.0, -1.0], [1.0, 2.0, 1.0]], np.float32)
    a = alpha_over_time(Ramp(jnp.asarray(box)), resolution=8, times=3, chunk=100)
    pts = np.asarray(dense_points(jnp.asarray(box), (8, 8, 8)))
    step = 4.0 / 7  # the largest extent over 7 spacings
    for k, t in enumerate((0.0, 0.5, 1.0)):
        np.testing.assert_allclose(a[k], np.where(pts[..., 0] > 0, 1 - np.exp(-20.0 * t * step), 0.0), rtol=1e-6)


def test_masked_density_zeroes_exactly_the_masked_voxels():
    box = jnp.asarray([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    key = jax.random.PRNGKey(0)
    planes = init_planes(DYNAMIC_AXES, (8, 8, 8, 4), 4, key)
    field = PlaneField((planes,), LinearDecoder(4, width=16, key=key), box, DYNAMIC_AXES, "hp")
    mask = np.zeros((4, 4, 4), bool)
    mask[1, 2, 3] = mask[0, 0, 0] = True
    masked = MaskedDensity.from_voxels(field, mask)
    x = dense_points(box, (4, 4, 4)).reshape(-1, 3)
    t = jnp.full(x.shape[0], 0.3)
    sigma, feat = field.density_and_features(x, t)
    m_sigma, m_feat = masked.density_and_features(x, t)
    np.testing.assert_array_equal(np.asarray(m_sigma), np.where(mask.reshape(-1) > 0, 0.0, np.asarray(sigma)))
    np.testing.assert_array_equal(np.asarray(m_feat), np.asarray(feat))
    np.testing.assert_array_equal(np.asarray(masked.density(x, t)), np.asarray(m_sigma))
    near = x[1 * 16 + 2 * 4 + 3] - 0.3 * (2.0 / 3)  # within half a spacing of grid point (1, 2, 3), inside
    outside = jnp.array([-1.2, -1.0, -1.0])  # beyond the box next to the removed corner point
    pts, tt = jnp.stack([near, outside]), jnp.full(2, 0.3)
    kept = np.asarray(field.density(pts, tt))
    assert kept[0] != 0.0
    np.testing.assert_array_equal(np.asarray(masked.density(pts, tt)), [0.0, kept[1]])
    d = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), x.shape)
    np.testing.assert_array_equal(np.asarray(masked.rgb(x, d, t)), np.asarray(field.rgb(x, d, t)))


def test_time_away_is_when_the_masked_alpha_nearby_is_smallest():
    rng = np.random.default_rng(2)
    alpha = rng.uniform(size=(5, 9, 9, 9)).astype(np.float32)
    mask = np.zeros((9, 9, 9), bool)
    mask[3:5, 4, 4] = True
    away = time_away(alpha, mask, radius=1)
    times = np.linspace(0.0, 1.0, 5)
    band = ndimage.binary_dilation(mask, structure=np.ones((3, 3, 3), bool)) & ~mask
    assert band.sum() == 3 * 4 * 3 - 2 and (away[~band] == -1.0).all()
    for i, j, k in zip(*np.nonzero(band)):
        box = (slice(None), slice(max(i - 1, 0), i + 2), slice(max(j - 1, 0), j + 2), slice(max(k - 1, 0), k + 2))
        nearby = np.where(mask[box[1:]], alpha[box], 0.0).reshape(5, -1).max(1)  # brute force per voxel
        assert away[i, j, k] == times[np.argmin(nearby)]
    with pytest.raises(ValueError, match="disagree"):
        time_away(alpha, mask[:8])


class Drift(eqx.Module):
    """A closed-form dynamic field: sigma = 10 (1 + t) + x, features (sigma, t, 0), colour = features."""

    aabb: jax.Array

    def density_and_features(self, x, t):
        sigma = 10.0 * (1.0 + t) + x[:, 0]
        return sigma, jnp.stack([sigma, t, jnp.zeros_like(t)], -1)

    def rgb_from_features(self, feat, d):
        return feat


def test_masked_density_takes_the_dynamic_field_at_the_times_away():
    box = jnp.asarray([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    removed = np.zeros((4, 4, 4), bool)
    removed[1, 1, 1] = True
    away = np.full((4, 4, 4), -1.0, np.float32)
    away[1, 1, 2], away[2, 1, 1] = 0.25, 1.0
    field = MaskedDensity.from_voxels(Drift(box), removed, dynamic=Drift(box), away=away)
    x = dense_points(box, (4, 4, 4)).reshape(-1, 3)
    t = jnp.full(x.shape[0], 0.5)
    sigma, feat = field.density_and_features(x, t)
    when = np.where(away.reshape(-1) >= 0, away.reshape(-1), 0.5)  # elsewhere the time passed in
    expected = np.where(removed.reshape(-1), 0.0, 10.0 * (1.0 + when) + np.asarray(x[:, 0]))
    np.testing.assert_allclose(np.asarray(sigma), expected, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(feat[:, 1]), when)
    np.testing.assert_allclose(np.asarray(field.rgb(x, x, t)), np.asarray(feat))
    with pytest.raises(ValueError, match="both"):
        MaskedDensity.from_voxels(Drift(box), removed, away=away)


class Uniform(eqx.Module):
    """A closed-form density: sigma = 2 everywhere, at every time."""

    aabb: jax.Array

    def density(self, x, t=None):
        return jnp.full(x.shape[:1], 2.0)


def test_voxel_weight_is_the_weight_a_ray_puts_in_the_voxels():
    box = jnp.asarray([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    upper = np.zeros((8, 8, 8), bool)
    upper[:, :, 4:] = True  # grid points z > 0: nearest to points with z > 0
    xy = np.stack(np.meshgrid(np.linspace(-0.7, 0.7, 3), np.linspace(-0.7, 0.7, 3)), -1).reshape(-1, 2)
    o = jnp.asarray(np.concatenate([xy, np.full((9, 1), -3.0)], 1), jnp.float32)
    d = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), o.shape)
    settings = RenderSettings(n_samples=256, near=0.0, far=10.0, sampling="box", step=0.01, background=None)
    t = jnp.full(9, 0.5)

    def weight(mask):
        field = VoxelWeight(Uniform(box), OccupancyGrid(mask=jnp.asarray(mask), aabb=box))
        return render_rays(field, None, o, d, jax.random.PRNGKey(0), settings, times=t)

    # each ray crosses z in [-1, 0] then [0, 1] at sigma = 2: exp(-2) (1 - exp(-2)) of its weight lies above z = 0
    np.testing.assert_allclose(np.asarray(weight(upper)["rgb"]), np.exp(-2.0) * (1 - np.exp(-2.0)), rtol=0.02)
    everywhere = weight(np.ones((8, 8, 8), bool))
    np.testing.assert_allclose(np.asarray(everywhere["rgb"]), np.repeat(np.asarray(everywhere["opacity"])[:, None], 3, 1),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(everywhere["opacity"]), 1 - np.exp(-4.0), rtol=0.02)
