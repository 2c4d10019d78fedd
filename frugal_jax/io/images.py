"""Image, depth and video files: 8-bit PNG, float32 EXR, mp4.

Images are float arrays in [0, 1] with channels last. PNG is 8-bit
(values are clipped to [0, 1] and rounded to the nearest of 256 levels);
EXR keeps float32 exactly (depth maps, HDR renders); mp4 is for viewing.
Every reader names the file when it cannot read it.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import imageio.v3 as iio
import numpy as np

__all__ = ["read_exr", "read_png", "to_uint8", "write_exr", "write_png", "write_video"]


def _check_parent(path: Path) -> None:
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: parent folder {path.parent} does not exist")


def to_uint8(img) -> np.ndarray:
    """Float image in [0, 1] (or uint8) -> uint8, rounding to nearest and clipping.

    Args:
        img: array ``(H, W)`` or ``(H, W, C)``; uint8 passes through, bool
            maps to 0/255, anything else is read as a float in [0, 1]. NaN
            becomes 0.

    Returns:
        uint8 array of the same shape.
    """
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.bool_:
        return img.astype(np.uint8) * 255
    x = np.nan_to_num(img.astype(np.float64), nan=0.0)
    return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


def write_png(path: str | os.PathLike, img) -> None:
    """Write an 8-bit PNG.

    Args:
        path: destination file; its folder must exist.
        img: float in [0, 1] or uint8, shape ``(H, W)``, ``(H, W, 1)``,
            ``(H, W, 3)`` or ``(H, W, 4)`` (grey, RGB, RGBA).
    """
    path = Path(path)
    arr = to_uint8(img)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[-1] in (3, 4))):
        raise ValueError(f"{path}: cannot write image of shape {np.shape(img)} as PNG")
    _check_parent(path)
    iio.imwrite(path, arr, extension=".png")


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG (or any format imageio reads) as float32 in [0, 1].

    Args:
        path: the image file. 8- and 16-bit images are scaled by 255 or 65535.

    Returns:
        float32 ``(H, W, C)``: C = 1 for grey, 3 for RGB, 4 for RGBA.

    Raises:
        ValueError: naming the file, if it is missing or unreadable.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such image file")
    try:
        with warnings.catch_warnings():  # imageio's plugin search warns on bad files
            warnings.simplefilter("ignore", DeprecationWarning)
            arr = iio.imread(path)
    except Exception as e:  # imageio raises several types
        raise ValueError(f"{path}: not a readable image ({e})") from e
    if arr.ndim == 2:
        arr = arr[..., None]
    if np.issubdtype(arr.dtype, np.integer):
        return (arr.astype(np.float64) / np.iinfo(arr.dtype).max).astype(np.float32)
    return arr.astype(np.float32)


def write_exr(path: str | os.PathLike, arr) -> None:
    """Write a float32 OpenEXR file (ZIP compressed, lossless).

    Args:
        path: destination file; its folder must exist.
        arr: ``(H, W)`` or ``(H, W, 1)`` -> one channel "Y" (depth, masks);
            ``(H, W, 3)`` -> "R", "G", "B"; ``(H, W, 4)`` -> "R", "G", "B", "A".
    """
    import OpenEXR

    path = Path(path)
    a = np.asarray(arr, dtype=np.float32)
    if a.ndim == 3 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        channels = {"Y": a}
    elif a.ndim == 3 and a.shape[-1] in (3, 4):
        channels = {name: a[..., i] for i, name in enumerate("RGBA"[: a.shape[-1]])}
    else:
        raise ValueError(f"{path}: cannot write array of shape {np.shape(arr)} as EXR")
    channels = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    _check_parent(path)
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an OpenEXR file written by :func:`write_exr` (or any single-part EXR).

    Args:
        path: the EXR file.

    Returns:
        float32 ``(H, W)`` for a single channel (any name, e.g. "Y" or "Z"),
        ``(H, W, 3)`` for R, G, B, ``(H, W, 4)`` with A as well.

    Raises:
        ValueError: naming the file, if it is missing, not an EXR, or holds
            channels this function cannot arrange (several non-RGB ones).
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such EXR file")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            pixels = {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except Exception as e:
        raise ValueError(f"{path}: not a readable OpenEXR file ({e})") from e
    names = set(pixels)
    if {"R", "G", "B"} <= names:
        order = ["R", "G", "B"] + (["A"] if "A" in names else [])
        return np.stack([pixels[n] for n in order], axis=-1).astype(np.float32)
    if len(pixels) == 1:
        return next(iter(pixels.values())).astype(np.float32)
    raise ValueError(f"{path}: cannot arrange EXR channels {sorted(names)}")


def write_video(path: str | os.PathLike, frames, fps: float = 30) -> None:
    """Write frames to an H.264 mp4 via imageio-ffmpeg.

    Args:
        path: destination ``.mp4``; its folder must exist.
        frames: ``(T, H, W, 3)`` (or ``(T, H, W)`` grey) float in [0, 1] or
            uint8, or a sequence of such frames. Odd sizes are padded by one
            repeated row / column (yuv420p needs even sizes).
        fps: frames per second.
    """
    import imageio

    path = Path(path)
    video = np.stack([to_uint8(f) for f in frames])
    if video.ndim == 3:
        video = np.repeat(video[..., None], 3, axis=-1)
    if video.ndim != 4 or video.shape[-1] not in (3, 4):
        raise ValueError(f"{path}: cannot write frames of shape {video.shape} as video")
    video = video[..., :3]
    pad_h, pad_w = video.shape[1] % 2, video.shape[2] % 2
    if pad_h or pad_w:
        video = np.pad(video, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    _check_parent(path)
    with imageio.get_writer(
        path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
        pixelformat="yuv420p", macro_block_size=1,
    ) as writer:
        for frame in video:
            writer.append_data(frame)
