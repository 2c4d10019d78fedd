"""FrugalNeRF's multi-scale shared voxels: strided/bilinear views of one TensoRF VM field."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from frugal_jax.fields.multiscale import multiscale_fields, scale_step, scale_view
from frugal_jax.fields.tensorf import LINE_AXES, PLANE_AXES, TensoRFVM

AABB = np.array([[-1.0, -0.5, -0.75], [1.0, 0.8, 0.5]], np.float32)
RESO = (34, 21, 18)  # factor 4 keeps 9/6/5 points (max corner moves on x and z), factor 16 keeps 3/2/2


def _field(reso=RESO, seed=0):
    # shift 0, scale 1 and O(1) density factors, so densities vary by O(1) and the comparisons mean something
    field = TensoRFVM(AABB, np.array(reso), key=jax.random.PRNGKey(seed), density_components=(3, 3, 3),
                      app_components=(4, 4, 4), app_dim=6, mlp_width=16, density_shift=0.0, distance_scale=1.0)
    return eqx.tree_at(lambda f: (f.density_planes, f.density_lines), field,
                       jax.tree_util.tree_map(lambda a: 5.0 * a, (field.density_planes, field.density_lines)))


def _grid_points(aabb, reso):
    axes = [np.linspace(aabb[0, i], aabb[1, i], int(reso[i])) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)


def _uniform_points(aabb, n, seed):
    u = np.random.default_rng(seed).uniform(size=(n, 3))
    return (aabb[0] + u * (aabb[1] - aabb[0])).astype(np.float32)


def _loss(field, x, d):
    return jnp.mean(field.density(x)) + jnp.mean(field.rgb(x, d))


@eqx.filter_jit
def _coarse_loss(field, factor, x, d):
    return _loss(scale_view(field, factor), x, d)


@eqx.filter_jit
def _coarse_grad(field, factor, x, d):
    return eqx.filter_grad(lambda f: _loss(scale_view(f, factor), x, d))(field)


_view = eqx.filter_jit(scale_view)  # factor and mode are static under filter_jit


@eqx.filter_jit
def _density(field, x):
    return field.density(x)


@eqx.filter_jit
def _rgb(field, x, d):
    return field.rgb(x, d)


@eqx.filter_jit
def _bilinear_grad(field, factor, x, d):
    return eqx.filter_grad(lambda f: _loss(scale_view(f, factor, "bilinear"), x, d))(field)


def test_nearest_view_aabb_and_shapes():
    field = _field()
    fine_unit = (AABB[1] - AABB[0]) / (np.array(RESO) - 1)
    for f, kept in ((4, (9, 6, 5)), (16, (3, 2, 2))):
        view = _view(field, f)
        np.testing.assert_array_equal(view.resolution, kept)
        assert view.density_planes[0].shape == (kept[0], kept[1], 3)
        assert view.app_lines[0].shape == (kept[2], 4)
        last = ((np.array(RESO) - 1) // f) * f
        np.testing.assert_allclose(np.asarray(view.aabb[0]), AABB[0], atol=0)
        np.testing.assert_allclose(np.asarray(view.aabb[1]), AABB[0] + last * fine_unit, atol=1e-6)
        # the coarse unit is exactly f fine units
        np.testing.assert_allclose((np.asarray(view.aabb[1]) - np.asarray(view.aabb[0])) / (np.array(kept) - 1),
                                   f * fine_unit, rtol=1e-5)
    # axis 1: 20 is a multiple of 4, so the max corner stays put there
    np.testing.assert_allclose(np.asarray(_view(field, 4).aabb[1, 1]), AABB[1, 1], atol=1e-6)


def test_nearest_view_matches_fine_field_at_its_grid_points():
    field = _field()
    for f in (4, 16):
        view = _view(field, f)
        # the coarse storage is the fine storage's strided entries, bit for bit
        for fine_p, view_p in zip(field.density_planes + field.app_planes, view.density_planes + view.app_planes):
            np.testing.assert_array_equal(np.asarray(view_p), np.asarray(fine_p)[::f, ::f])
        for fine_l, view_l in zip(field.density_lines + field.app_lines, view.density_lines + view.app_lines):
            np.testing.assert_array_equal(np.asarray(view_l), np.asarray(fine_l)[::f])
        pts = jnp.asarray(_grid_points(np.asarray(view.aabb), view.resolution))
        coarse, fine = np.asarray(_density(view, pts)), np.asarray(_density(field, pts))
        assert np.std(fine) > 1e-2  # non-trivial values
        # equal up to float32 rounding of the normalised coordinates (a few ulp of O(1) values)
        np.testing.assert_allclose(coarse, fine, atol=1e-6, rtol=1e-5)
        d = jnp.broadcast_to(jnp.array([0.0, 0.6, 0.8]), pts.shape)
        np.testing.assert_allclose(np.asarray(_rgb(view, pts, d)), np.asarray(_rgb(field, pts, d)), atol=1e-6)


def test_factor_one_and_shared_leaves():
    field = _field()
    assert scale_view(field, 1) is field
    assert multiscale_fields(field, factors=(1,))[0] is field

    def check(fld):  # traced (once, not compiled) and eagerly: identity of the leaves is sharing
        views = multiscale_fields(fld)
        assert views[0] is fld and len(views) == 3
        for view in views[1:] + (scale_view(fld, 4, "bilinear"),):
            assert view.basis is fld.basis
            view_mlp, fine_mlp = jax.tree_util.tree_leaves(view.mlp), jax.tree_util.tree_leaves(fld.mlp)
            assert len(view_mlp) == len(fine_mlp) and all(a is b for a, b in zip(view_mlp, fine_mlp))
            assert (view.density_shift, view.distance_scale, view.density_activation) == \
                (fld.density_shift, fld.distance_scale, fld.density_activation)
        return views

    traced = eqx.filter_eval_shape(check, field)
    np.testing.assert_array_equal(traced[1].capacity, (9, 6, 5))
    np.testing.assert_array_equal(traced[2].capacity, (3, 2, 2))
    views = check(field)
    np.testing.assert_array_equal(views[1].resolution, (9, 6, 5))
    np.testing.assert_array_equal(views[2].resolution, (3, 2, 2))


def test_gradient_reaches_only_strided_entries_of_the_fine_storage():
    field = _field()
    f = 4
    view_aabb = np.asarray(_view(field, f).aabb)
    x = jnp.asarray(_uniform_points(view_aabb, 4000, seed=1))
    d = jnp.asarray(np.random.default_rng(2).normal(size=(4000, 3)).astype(np.float32))
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    g = _coarse_grad(field, f, x, d)
    for planes in (g.density_planes, g.app_planes):
        for p in planes:
            p = np.asarray(p)
            mask = np.zeros(p.shape[:2], bool)
            mask[::f, ::f] = True
            assert np.all(p[~mask] == 0.0)
            assert np.all(np.any(p[mask] != 0.0, axis=-1))  # every kept entry gets gradient
    for lines in (g.density_lines, g.app_lines):
        for l in lines:
            l = np.asarray(l)
            mask = np.zeros(l.shape[0], bool)
            mask[::f] = True
            assert np.all(l[~mask] == 0.0)
            assert np.all(np.any(l[mask] != 0.0, axis=-1))
    assert np.any(np.asarray(g.basis) != 0.0)
    mlp_grads = [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(g.mlp, eqx.is_inexact_array))]
    assert mlp_grads and all(np.all(np.isfinite(a)) for a in mlp_grads)
    assert any(np.any(a != 0.0) for a in mlp_grads)


def test_sgd_step_on_coarse_scale_changes_the_other_scales():
    field = _field()
    params, static = eqx.partition(field, eqx.is_inexact_array)
    opt = optax.sgd(10.0)
    state = opt.init(params)
    view4 = _view(field, 4)
    x = jnp.asarray(_uniform_points(np.asarray(view4.aabb), 2000, seed=3))
    d = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), x.shape)
    grads = eqx.filter(_coarse_grad(field, 4, x, d), eqx.is_inexact_array)
    updates, _ = opt.update(grads, state, params)
    stepped = eqx.combine(optax.apply_updates(params, updates), static)

    pts4 = jnp.asarray(_grid_points(np.asarray(view4.aabb), view4.resolution))
    before, after = np.asarray(_density(field, pts4)), np.asarray(_density(stepped, pts4))
    assert np.max(np.abs(after - before)) > 1e-3  # the fine field moved at the coarse grid points
    v16_before, v16_after = _view(field, 16), _view(stepped, 16)
    pts16 = jnp.asarray(_grid_points(np.asarray(v16_before.aabb), v16_before.resolution))
    assert np.max(np.abs(np.asarray(_density(v16_after, pts16)) - np.asarray(_density(v16_before, pts16)))) > 1e-3
    # the loss it was a step on went down
    assert float(_coarse_loss(stepped, 4, x, d)) < float(_coarse_loss(field, 4, x, d))


def _numpy_resize_plane(p, na, nb):
    """Corner-aligned bilinear resampling written out by hand."""
    A, B = p.shape[:2]
    out = np.zeros((na, nb, p.shape[2]))
    for i in range(na):
        ya = i * (A - 1) / (na - 1)
        a0 = min(int(np.floor(ya)), A - 2)
        wa = ya - a0
        for j in range(nb):
            yb = j * (B - 1) / (nb - 1)
            b0 = min(int(np.floor(yb)), B - 2)
            wb = yb - b0
            out[i, j] = ((1 - wa) * (1 - wb) * p[a0, b0] + (1 - wa) * wb * p[a0, b0 + 1]
                         + wa * (1 - wb) * p[a0 + 1, b0] + wa * wb * p[a0 + 1, b0 + 1])
    return out


def test_bilinear_view_matches_numpy_and_has_finite_gradients():
    field = _field()
    f = 4
    view = _view(field, f, "bilinear")
    coarse = [int(np.ceil(n / f)) for n in RESO]  # 9, 6, 5
    np.testing.assert_array_equal(view.resolution, coarse)
    np.testing.assert_array_equal(np.asarray(view.aabb), np.asarray(field.aabb))
    for p_fine, p_view, (a, b) in zip(field.density_planes, view.density_planes, PLANE_AXES):
        ref = _numpy_resize_plane(np.asarray(p_fine, np.float64), coarse[a], coarse[b])
        np.testing.assert_allclose(np.asarray(p_view), ref, atol=1e-5)
    for l_fine, l_view, c in zip(field.app_lines, view.app_lines, LINE_AXES):
        l_fine = np.asarray(l_fine, np.float64)
        pos = np.linspace(0, l_fine.shape[0] - 1, coarse[c])
        ref = np.stack([np.interp(pos, np.arange(l_fine.shape[0]), l_fine[:, r]) for r in range(l_fine.shape[1])], -1)
        np.testing.assert_allclose(np.asarray(l_view), ref, atol=1e-5)

    x = jnp.asarray(_uniform_points(AABB, 1000, seed=4))
    d = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), x.shape)
    assert np.all(np.isfinite(np.asarray(_density(view, x))))
    assert np.all(np.isfinite(np.asarray(_rgb(view, x, d))))
    g = _bilinear_grad(field, f, x, d)
    leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(g, eqx.is_inexact_array))]
    assert all(np.all(np.isfinite(a)) for a in leaves)
    assert np.any(np.asarray(g.density_planes[0]) != 0.0)


def test_factor_validation():
    field = _field()
    with pytest.raises(ValueError, match="fewer than 2 grid points"):
        scale_view(field, 18)  # axis 2 has 18 points: 17 < 18
    scale_view(field, 17)  # exactly two points left on axis 2
    with pytest.raises(ValueError, match="fewer than 2 grid points"):
        scale_view(field, 18, "bilinear")
    for bad in (0, -4, 2.5, True):
        with pytest.raises(ValueError, match="positive integer"):
            scale_view(field, bad)
    with pytest.raises(ValueError, match="mode"):
        scale_view(field, 4, "cubic")
    with pytest.raises(ValueError, match="positive integer"):
        scale_step(0.01, 0)


def test_scale_step():
    assert scale_step(0.01, 1) == pytest.approx(0.01)
    assert scale_step(0.01, 4) == pytest.approx(0.04)
    assert scale_step(0.005, 16) == pytest.approx(0.08)
