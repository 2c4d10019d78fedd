"""The Scene container every loader returns and every method consumes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .. import cameras


@dataclasses.dataclass(frozen=True)
class Scene:
    """Posed images of one scene, in frugal_jax's camera convention (see :mod:`frugal_jax.cameras`).

    Attributes:
        images: (N, H, W, 3) float32 RGB in [0, 1] (composited on ``background`` if the file had alpha).
        intrinsics: (N, 3, 3) float64 pinhole matrices.
        c2w: (N, 4, 4) float64 camera-to-world poses, OpenCV axes.
        near, far: ray bounds along the unit ray direction (metres of distance).
        train_ids, val_ids, test_ids: int arrays of view indices.
        bbox: (2, 3) axis-aligned scene box (min, max) that the field models.
        masks: optional (N, H, W) float32 foreground masks (alpha or DTU masks).
        depth: optional (N, H, W) float32 ray-distance depth (0 where unknown).
        mono_depth: optional (N, H, W) float32 monocular depth read from ``<stem>.depth.npy`` /
            ``<stem>.depth.exr`` files next to the images (area-downsampled like them): relative
            depth or disparity, known only up to an unknown scale and shift, as a monocular
            estimator gives it. Every pixel is a finite value (no 0 / NaN "unknown" marker).
        background: (3,) background colour the images are composited on, or None if opaque.
        ndc: whether rays should be warped to NDC (forward-facing LLFF scenes).
        name: scene name. fmt: on-disk format it came from. path: where it was read from.
        meta: free-form extra information (scale factors, file names, ...).
        times: optional (N,) float32 capture time of every view in [0, 1] (dynamic scenes: D-NeRF's
            per-frame ``time``, DyNeRF's frame / (T - 1)); None for static scenes.
    """

    images: np.ndarray
    intrinsics: np.ndarray
    c2w: np.ndarray
    near: float
    far: float
    train_ids: np.ndarray
    val_ids: np.ndarray
    test_ids: np.ndarray
    bbox: np.ndarray
    masks: np.ndarray | None = None
    depth: np.ndarray | None = None
    mono_depth: np.ndarray | None = None
    background: np.ndarray | None = None
    ndc: bool = False
    name: str = ""
    fmt: str = ""
    path: Path | None = None
    meta: dict = dataclasses.field(default_factory=dict)
    times: np.ndarray | None = None

    @property
    def n_views(self) -> int:
        return int(self.images.shape[0])

    @property
    def height(self) -> int:
        return int(self.images.shape[1])

    @property
    def width(self) -> int:
        return int(self.images.shape[2])

    def rays(self, view: int, uv: np.ndarray | None = None):
        """World-space rays (origins, unit directions) of view ``view``.

        Args:
            view: view index.
            uv: (..., 2) image points in pixels; default all pixel centres (H, W, 2).

        Returns:
            origins (..., 3), directions (..., 3), float64.
        """
        if uv is None:
            uv = cameras.pixel_centers(self.height, self.width)
        return cameras.pixel_rays(self.intrinsics[view], self.c2w[view], np.asarray(uv, dtype=np.float64))

    def subset(self, train_ids=None, test_ids=None, val_ids=None) -> "Scene":
        """Same scene with other splits (every view, and its time, is kept)."""
        pick = lambda new, old: old if new is None else np.asarray(new, dtype=np.int64)
        return dataclasses.replace(self, train_ids=pick(train_ids, self.train_ids),
                                   test_ids=pick(test_ids, self.test_ids), val_ids=pick(val_ids, self.val_ids))
