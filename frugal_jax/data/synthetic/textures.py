"""Procedural and bundled-image textures, sampled at surface coordinates uv.

A :class:`Texture` is plain data (a kind, two colours, repetition counts, a
seed, an image name); :func:`sample_texture` turns it into albedo. Every
pattern is periodic on the unit square, so ``freq`` repetitions tile a
primitive's uv range seamlessly. Images come from scikit-image's bundled data
(no download) and are shrunk with anti-aliasing to ``texels`` on their long
side, so their features span several pixels at the default resolutions.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

TEXTURE_KINDS = ("solid", "checker", "stripes", "noise", "image")
COLOR_IMAGES = ("astronaut", "coffee", "chelsea", "rocket")
GRAY_IMAGES = ("camera", "brick", "grass", "gravel")
IMAGE_NAMES = COLOR_IMAGES + GRAY_IMAGES


@dataclasses.dataclass(frozen=True, eq=False)
class Texture:
    """Albedo pattern.

    Attributes:
        kind: one of TEXTURE_KINDS.
        colors: (2, 3) the two colours a pattern mixes (gray images are tinted from
            colors[0] (black) to colors[1] (white); colour images are scaled into
            [colors[0].min(), colors[1].max()]).
        freq: (2,) repetitions of the pattern over u and v in [0, 1].
        seed: lattice seed of the noise texture.
        image: scikit-image data name for kind "image".
        texels: long side of the shrunk image (kind "image").
        cells: lattice cells per repetition of the coarse noise octave (kind "noise").
    """

    kind: str
    colors: np.ndarray
    freq: tuple = (1.0, 1.0)
    seed: int = 0
    image: str | None = None
    texels: int = 48
    cells: int = 4

    def __post_init__(self):
        if self.kind not in TEXTURE_KINDS:
            raise ValueError(f"unknown texture kind {self.kind!r}; expected one of {TEXTURE_KINDS}")
        if self.kind == "image" and self.image not in IMAGE_NAMES:
            raise ValueError(f"unknown texture image {self.image!r}; expected one of {IMAGE_NAMES}")
        colors = np.asarray(self.colors, dtype=np.float64).reshape(2, 3)
        object.__setattr__(self, "colors", colors)
        object.__setattr__(self, "freq", tuple(float(f) for f in np.broadcast_to(self.freq, (2,))))


def _mix(colors, w):
    """Blend colors[0] -> colors[1] by weights w (...,) -> (..., 3)."""
    return colors[0] + (colors[1] - colors[0]) * w[..., None]


def checker(uv, freq) -> np.ndarray:
    """(...,) 0/1 checkerboard with freq[0] x freq[1] squares over the unit square."""
    i = np.floor(uv[..., 0] * freq[0]) + np.floor(uv[..., 1] * freq[1])
    return np.mod(i, 2.0)


def stripes(uv, freq) -> np.ndarray:
    """(...,) smooth sinusoidal stripes in [0, 1]: freq[0] periods along u plus freq[1] along v."""
    return 0.5 + 0.5 * np.sin(2.0 * np.pi * (uv[..., 0] * freq[0] + uv[..., 1] * freq[1]))


@functools.lru_cache(maxsize=64)
def _lattice(cells_u: int, cells_v: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((cells_v, cells_u))


def value_noise(uv, cells_u: int, cells_v: int, seed: int) -> np.ndarray:
    """(...,) periodic value noise in [0, 1]: random lattice values, quintic-fade interpolation.

    Args:
        uv: (..., 2) coordinates; the noise has period 1 in both.
        cells_u, cells_v: lattice cells per period. seed: lattice seed.
    """
    lat = _lattice(int(cells_u), int(cells_v), int(seed))
    x, y = np.mod(uv[..., 0], 1.0) * cells_u, np.mod(uv[..., 1], 1.0) * cells_v
    i0, j0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - i0, y - j0
    fade = lambda f: f * f * f * (f * (6.0 * f - 15.0) + 10.0)
    wx, wy = fade(fx), fade(fy)
    i0, j0 = i0 % cells_u, j0 % cells_v
    i1, j1 = (i0 + 1) % cells_u, (j0 + 1) % cells_v
    top = lat[j0, i0] * (1 - wx) + lat[j0, i1] * wx
    bottom = lat[j1, i0] * (1 - wx) + lat[j1, i1] * wx
    return top * (1 - wy) + bottom * wy


def fractal_noise(uv, cells: int, seed: int) -> np.ndarray:
    """(...,) two octaves of value noise (cells and 2 * cells per period), contrast-stretched to [0, 1]."""
    n = (value_noise(uv, cells, cells, seed) + 0.5 * value_noise(uv, 2 * cells, 2 * cells, seed + 1)) / 1.5
    return np.clip(0.5 + 1.8 * (n - 0.5), 0.0, 1.0)


@functools.lru_cache(maxsize=32)
def texture_image(name: str, texels: int) -> np.ndarray:
    """(h, w, 3) float64 bundled scikit-image picture shrunk (anti-aliased) to ``texels`` on its long side.

    Gray pictures are contrast-stretched (2nd / 98th percentiles to 0 / 1) and returned with three
    equal channels.
    """
    import skimage.data
    import skimage.transform

    img = np.asarray(getattr(skimage.data, name)(), dtype=np.float64) / 255.0
    if img.ndim == 2:
        lo, hi = np.percentile(img, [2.0, 98.0])
        img = np.repeat(np.clip((img - lo) / max(hi - lo, 1e-6), 0.0, 1.0)[..., None], 3, axis=-1)
    h, w = img.shape[:2]
    scale = texels / max(h, w)
    size = (max(2, int(round(h * scale))), max(2, int(round(w * scale))))
    out = skimage.transform.resize(img[..., :3], size, order=1, anti_aliasing=True, mode="reflect")
    out.setflags(write=False)
    return out


def bilinear_wrap(img, uv) -> np.ndarray:
    """(..., C) bilinear lookup of img (h, w, C) at uv in [0, 1) (u along columns, v down rows), wrapping."""
    h, w = img.shape[:2]
    x = np.mod(uv[..., 0], 1.0) * w - 0.5
    y = np.mod(uv[..., 1], 1.0) * h - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x0, y0 = x0 % w, y0 % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def sample_texture(tex: Texture, uv) -> np.ndarray:
    """Albedo (..., 3) in [0, 1] of texture ``tex`` at uv (..., 2)."""
    uv = np.asarray(uv, dtype=np.float64)
    f = tex.freq
    if tex.kind == "solid":
        return np.broadcast_to(tex.colors[0], uv.shape[:-1] + (3,)).copy()
    if tex.kind == "checker":
        return _mix(tex.colors, checker(uv, f))
    if tex.kind == "stripes":
        return _mix(tex.colors, stripes(uv, f))
    tiled = uv * np.asarray(f)
    if tex.kind == "noise":
        return _mix(tex.colors, fractal_noise(tiled, tex.cells, tex.seed))
    img = bilinear_wrap(texture_image(tex.image, tex.texels), tiled)
    if tex.image in GRAY_IMAGES:
        return _mix(tex.colors, img[..., 0])
    lo, hi = tex.colors[0].min(), tex.colors[1].max()
    return np.clip(lo + (hi - lo) * img, 0.0, 1.0)
