"""Whether a ray's colour agrees with the other training images that see the point it ends at.

The refit's weight test (:mod:`.static_refit`) drops a training ray when the full dynamic field,
at the ray's time, puts weight inside the moving voxels along it. The full field blurs its moving
content over time, so the test also drops rays whose pixel shows only still content. On the
built-in scene, half the rays it drops are such rays.

A still point of diffuse content looks the same from every image that sees it, whatever the time.
A moving object is somewhere else at the other times, so the other images see something else at
the point where it stood. :func:`agreeing_rays` re-admits a dropped ray when:

1. the static field's ray ends at a point x (opacity above one half; x at its expected depth);
2. at least ``min_views`` other images see x: x projects into the image, the pixel there is a ray
   that may serve as a view (one the weight test kept, ending in the full field), and that ray
   ends within ``tol`` of x, so x is not hidden behind something else;
3. the ray's colour is within ``max_mse`` (mean squared over the channels) of the channel-wise
   median of those pixels' colours.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..cameras import project


@dataclasses.dataclass(frozen=True)
class ImageRays:
    """The layout of a ray table made of whole images: ray ``v * H * W + row * W + col`` passes
    through the pixel centre (col + 0.5, row + 0.5) of image ``v``, with intrinsics
    ``intrinsics[v]`` (3, 3) and camera-to-world pose ``c2w[v]`` (4, 4, OpenCV axes)."""

    intrinsics: np.ndarray
    c2w: np.ndarray
    height: int
    width: int

    def __post_init__(self):
        n = len(self.intrinsics)
        if np.shape(self.intrinsics) != (n, 3, 3) or np.shape(self.c2w) != (n, 4, 4):
            raise ValueError(f"ImageRays needs (V, 3, 3) intrinsics and (V, 4, 4) poses, got "
                             f"{np.shape(self.intrinsics)} and {np.shape(self.c2w)}")

    @property
    def n_rays(self) -> int:
        return len(self.intrinsics) * self.height * self.width

    def next_to(self, mask) -> np.ndarray:
        """(M,) bool: the rays with a pixel of ``mask`` ((M,) bool, one per ray) among the 4 next to theirs
        in their image (left, right, above, below)."""
        grid = np.asarray(mask, bool)
        if grid.shape != (self.n_rays,):
            raise ValueError(f"the mask must have one entry per ray of the {self.n_rays} the layout describes, "
                             f"got shape {grid.shape}")
        grid = grid.reshape(-1, self.height, self.width)
        out = np.zeros_like(grid)
        out[:, 1:] |= grid[:, :-1]
        out[:, :-1] |= grid[:, 1:]
        out[:, :, 1:] |= grid[:, :, :-1]
        out[:, :, :-1] |= grid[:, :, 1:]
        return out.reshape(-1)

    @classmethod
    def of(cls, scene, views) -> "ImageRays":
        """The layout of :func:`frugal_jax.train.rays.ray_table` of ``scene``'s ``views``."""
        views = np.asarray(views)
        return cls(np.asarray(scene.intrinsics)[views], np.asarray(scene.c2w)[views], scene.height, scene.width)


def view_colours(points, own_view, layout: ImageRays, usable, ends, rgb, tol: float) -> np.ndarray:
    """(C, V, 3): the colour of the pixel of each image ``v`` that sees each of ``points`` (C, 3), NaN where
    image ``v`` does not (``v`` is the point's ``own_view``, the point falls outside the image or behind
    its camera, the pixel's ray is not ``usable`` or ends (``ends``, distance along its unit direction)
    more than ``tol`` from the point). ``usable``, ``ends`` and ``rgb`` are per ray of the table."""
    points = np.asarray(points, np.float64)
    out = np.full((len(points), len(layout.intrinsics), 3), np.nan, np.float32)
    h, w = layout.height, layout.width
    for v in range(len(layout.intrinsics)):
        uv, z = project(points, np.asarray(layout.intrinsics[v], np.float64), np.asarray(layout.c2w[v], np.float64))
        col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h) & (own_view != v)
        ray = v * h * w + np.clip(row, 0, h - 1) * w + np.clip(col, 0, w - 1)
        reach = np.linalg.norm(points - np.asarray(layout.c2w[v])[:3, 3], axis=-1)
        seen = inside & usable[ray] & (np.abs(ends[ray] - reach) <= tol)
        out[seen, v] = rgb[ray[seen]]
    return out


def median_mismatch(candidates, points, layout: ImageRays, usable, ends, rgb, *, tol: float, min_views: int = 2,
                    chunk: int = 16384) -> np.ndarray:
    """(C,) float: the colour MSE (mean over the channels) of each of ``candidates`` (indices into the ray
    table ``layout`` describes), ending at ``points`` (C, 3), to the channel-wise median of the other images
    that see those points (:func:`view_colours`); NaN where fewer than ``min_views`` do. ``usable`` (M,) bool
    marks the rays that may serve as views, ``ends`` (M,) where each ray ends (distance along its unit
    direction) and ``rgb`` (M, 3) the rays' colours."""
    candidates = np.asarray(candidates, np.int64)
    usable, ends, rgb = np.asarray(usable, bool), np.asarray(ends, np.float64), np.asarray(rgb, np.float32)
    if not (len(usable) == len(ends) == len(rgb) == layout.n_rays):
        raise ValueError(f"usable, ends and rgb must have one entry per ray of the {layout.n_rays} the layout "
                         f"describes, got {len(usable)}, {len(ends)} and {len(rgb)}")
    if np.shape(points) != (len(candidates), 3):
        raise ValueError(f"points must be ({len(candidates)}, 3), one per candidate, got {np.shape(points)}")
    if min_views < 1:
        raise ValueError(f"min_views must be at least 1, got {min_views}")
    mse = np.full(len(candidates), np.nan)
    own = candidates // (layout.height * layout.width)
    for s in range(0, len(candidates), chunk):
        part = slice(s, s + chunk)
        seen = view_colours(points[part], own[part], layout, usable, ends, rgb, tol)
        enough = np.isfinite(seen[..., 0]).sum(1) >= min_views
        median = np.nanmedian(seen[enough], axis=1)
        mse[np.flatnonzero(enough) + s] = np.mean((rgb[candidates[part][enough]] - median) ** 2, axis=-1)
    return mse


def agreeing_rays(candidates, points, layout: ImageRays, usable, ends, rgb, *, tol: float, max_mse: float,
                  min_views: int = 2, chunk: int = 16384) -> np.ndarray:
    """(C,) bool: which ``candidates`` (indices into the ray table ``layout`` describes), ending at ``points``
    (C, 3), agree with the other images that see those points (module docs): at least ``min_views`` see
    them and the colour is within ``max_mse`` of their median (:func:`median_mismatch`, same arguments)."""
    mse = median_mismatch(candidates, points, layout, usable, ends, rgb, tol=tol, min_views=min_views, chunk=chunk)
    return np.nan_to_num(mse, nan=np.inf) <= max_mse
