"""The agreement of a ray with the other views (frugal_jax.methods.view_agreement) on a textured plane in closed form."""

import numpy as np
import pytest

from frugal_jax.cameras import intrinsics, look_at, pixel_centers, pixel_rays, project
from frugal_jax.methods.view_agreement import ImageRays, agreeing_rays, view_colours

SIZE = 16
EYES = ((0.0, 0.0, 3.0), (1.0, 0.2, 3.0), (-0.8, -0.9, 3.0))  # three cameras above the plane z = 0


def texture(p):
    """The plane's colour, slowly varying so that neighbouring views' pixels agree closely."""
    return np.stack([0.5 + 0.1 * np.sin(p[..., 0]), 0.5 + 0.1 * np.cos(p[..., 1]), np.full(p.shape[:-1], 0.4)], -1)


@pytest.fixture(scope="module")
def plane():
    """Every pixel of the three images sees the plane z = 0: its rays' ends and colours in closed form."""
    k = intrinsics(20.0, 20.0, SIZE / 2, SIZE / 2)
    layout = ImageRays(np.stack([k] * len(EYES)), np.stack([look_at(e, (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0))
                                                           for e in EYES]), SIZE, SIZE)
    o, d = (x.reshape(-1, 3) for x in pixel_rays(layout.intrinsics[:, None, None], layout.c2w[:, None, None],
                                                   np.broadcast_to(pixel_centers(SIZE, SIZE), (len(EYES), SIZE, SIZE, 2))))
    ends = -o[:, 2] / d[:, 2]
    points = o + d * ends[:, None]
    return layout, points, ends, texture(points).astype(np.float32)


def test_layout_is_view_major_row_major(plane):
    """Ray v * H * W + row * W + col ends at a point that projects to that pixel's centre in image v."""
    layout, points, _, _ = plane
    for ray in (0, 5 * SIZE + 3, SIZE * SIZE + 7 * SIZE + 11, 3 * SIZE * SIZE - 1):
        v, row, col = ray // SIZE ** 2, (ray // SIZE) % SIZE, ray % SIZE
        uv, _ = project(points[ray], layout.intrinsics[v], layout.c2w[v])
        np.testing.assert_allclose(uv, (col + 0.5, row + 0.5), atol=1e-9)


def centre_rays():
    """Rays of image 0 whose plane points the two other images see (the middle of the image)."""
    rows, cols = np.meshgrid(np.arange(5, 11), np.arange(5, 11), indexing="ij")
    return (rows * SIZE + cols).reshape(-1)


def test_still_rays_agree_and_changed_colours_do_not(plane):
    layout, points, ends, rgb = plane
    cand = centre_rays()
    usable = np.ones(len(rgb), bool)
    seen = view_colours(points[cand], np.zeros(len(cand), int), layout, usable, ends, rgb, tol=0.05)
    assert np.isnan(seen[:, 0]).all() and np.isfinite(seen[:, 1:]).all()  # its own image is no other view
    # each view's pixel sees the plane within its footprint of the point: the texture there
    np.testing.assert_allclose(seen[:, 1:], texture(points[cand])[:, None].repeat(2, 1), atol=0.02)
    assert agreeing_rays(cand, points[cand], layout, usable, ends, rgb, tol=0.05, max_mse=1e-3).all()
    red = rgb.copy()
    red[cand[::2]] = (1.0, 0.0, 0.0)  # moving content in image 0 only
    agree = agreeing_rays(cand, points[cand], layout, usable, ends, red, tol=0.05, max_mse=1e-3)
    np.testing.assert_array_equal(agree, np.arange(len(cand)) % 2 == 1)
    assert not agreeing_rays(cand, points[cand], layout, usable, ends, rgb, tol=0.05, max_mse=1e-3, min_views=3).any()


def test_a_view_counts_only_where_its_ray_ends_at_the_point(plane):
    layout, points, ends, rgb = plane
    cand = centre_rays()
    hidden = ends.copy()
    hidden[SIZE * SIZE:2 * SIZE * SIZE] *= 0.5  # an occluder halfway in front of image 1
    assert not agreeing_rays(cand, points[cand], layout, np.ones(len(rgb), bool), hidden, rgb, tol=0.05,
                             max_mse=1e-3).any()  # image 2 alone is too few views
    assert agreeing_rays(cand, points[cand], layout, np.ones(len(rgb), bool), hidden, rgb, tol=0.05, max_mse=1e-3,
                         min_views=1).all()
    lifted = points[cand] + np.array([0.0, 0.0, 0.3])  # a point above the plane, where no view's ray ends
    assert not agreeing_rays(cand, lifted, layout, np.ones(len(rgb), bool), ends, rgb, tol=0.05, max_mse=1.0,
                             min_views=1).any()
    unusable = np.ones(len(rgb), bool)
    unusable[SIZE * SIZE:] = False  # images 1 and 2 may not serve as views
    assert not agreeing_rays(cand, points[cand], layout, unusable, ends, rgb, tol=0.05, max_mse=1.0,
                             min_views=1).any()


def test_agreement_refusals(plane):
    layout, points, ends, rgb = plane
    cand = centre_rays()
    usable = np.ones(len(rgb), bool)
    with pytest.raises(ValueError, match="one entry per ray"):
        agreeing_rays(cand, points[cand], layout, usable[1:], ends, rgb, tol=0.05, max_mse=1e-3)
    with pytest.raises(ValueError, match="one per candidate"):
        agreeing_rays(cand, points[cand][1:], layout, usable, ends, rgb, tol=0.05, max_mse=1e-3)
    with pytest.raises(ValueError, match="min_views"):
        agreeing_rays(cand, points[cand], layout, usable, ends, rgb, tol=0.05, max_mse=1e-3, min_views=0)
    with pytest.raises(ValueError, match="intrinsics"):
        ImageRays(layout.intrinsics, layout.c2w[:, :3], SIZE, SIZE)


def test_next_to_marks_the_four_neighbours_within_each_image(plane):
    """Against SciPy's binary dilation by the 4-neighbour cross without its centre, image by image: a pixel
    on an image's last row or column does not reach into the next image."""
    from scipy import ndimage

    layout = plane[0]
    mask = np.random.default_rng(0).random(layout.n_rays) < 0.05
    mask[SIZE * SIZE - 1] = True  # image 0's last pixel: its ray-table neighbour is image 1's first
    cross = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], bool)
    expected = np.stack([ndimage.binary_dilation(m, structure=cross) for m in mask.reshape(-1, SIZE, SIZE)])
    np.testing.assert_array_equal(layout.next_to(mask), expected.reshape(-1))
    one = np.zeros(layout.n_rays, bool)
    one[SIZE * SIZE - 1] = True
    assert np.flatnonzero(layout.next_to(one)).tolist() == [SIZE * SIZE - SIZE - 1, SIZE * SIZE - 2]
    with pytest.raises(ValueError, match="one entry per ray"):
        layout.next_to(mask[1:])
