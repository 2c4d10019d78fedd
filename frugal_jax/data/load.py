"""Format detection and the one entry point, :func:`load_scene`."""

from __future__ import annotations

from pathlib import Path

from .blender import load_blender
from .dnerf import load_dnerf, looks_like_dnerf
from .dtu import load_dtu
from .dynerf import load_dynerf, looks_like_dynerf
from .errors import SceneFormatError
from .llff import load_llff
from .re10k import load_re10k, looks_like_re10k
from .scene import Scene
from .transient import load_transient, looks_like_transient

#: What identifies each static format: a marker file, except for RE10K, whose camera file is
#: named by its sequence (a ``frames/`` folder beside a ``.txt`` file whose second line is 19
#: numbers, see :func:`frugal_jax.data.re10k.looks_like_re10k`).
MARKERS = {"blender": "transforms_train.json", "llff": "poses_bounds.npy", "dtu": "cameras.npz",
           "re10k": "frames/ + <sequence_id>.txt"}
#: Detection order. The dynamic formats share the marker of the static format they extend and are
#: tried just before it: D-NeRF is a Blender folder whose transforms_train.json frames have a
#: "time" (:func:`frugal_jax.data.dnerf.looks_like_dnerf`), DyNeRF an LLFF poses_bounds.npy beside
#: camNN.mp4 videos (:func:`frugal_jax.data.dynerf.looks_like_dynerf`).
#: TransientNeRF's simulated lidar layout ("transient": transforms_train_v<k>.json beside a test json,
#: :func:`frugal_jax.data.transient.looks_like_transient`) is tried first; it is left out of MARKERS,
#: so the "no known scene format" message is unchanged.
FORMATS = ("transient", "dnerf", "blender", "dynerf", "llff", "dtu", "re10k")
#: The formats identified by a test other than one marker file.
DETECTORS = {"transient": looks_like_transient, "dnerf": looks_like_dnerf, "dynerf": looks_like_dynerf,
             "re10k": looks_like_re10k}
#: Forward-facing formats, where ``ndc`` applies (default True).
NDC_FORMATS = ("llff", "dynerf")


def detect_format(path) -> str:
    """Name the format of a scene folder from its marker file.

    Args:
        path: scene folder.

    Returns:
        "transient", "dnerf", "blender", "dynerf", "llff", "dtu" or "re10k".

    Raises:
        SceneFormatError: the folder is missing, is a file, or holds no marker file.
    """
    path = Path(path)
    if not path.exists():
        raise SceneFormatError(path, "scene folder does not exist")
    if not path.is_dir():
        raise SceneFormatError(path, "is a file; expected a scene folder")
    for fmt in FORMATS:
        found = DETECTORS[fmt](path) if fmt in DETECTORS else (path / MARKERS[fmt]).is_file()
        if found:
            return fmt
    looked = ", ".join(f"{m} ({f})" for f, m in MARKERS.items())
    raise SceneFormatError(path, f"no known scene format: looked for {looked}")


def load_scene(path, *, fmt: str | None = None, views: int | None = None, downsample: int | None = None,
               ndc: bool | None = None, white_background: bool = True, test_every: int = 8,
               train_ids=None, test_ids=None, protocol: str | None = None, bounds=None) -> Scene:
    """Load a scene folder into a :class:`Scene` (OpenCV axes, see :mod:`frugal_jax.cameras`).

    Args:
        path: scene folder.
        fmt: "blender", "llff", "dtu", "re10k", "dnerf", "dynerf" or "transient"; detected from the marker
            file when None.
        views: keep this many training views (uniformly spread over the training
            candidates: ``round(linspace(0, M - 1, views))``; an explicit ``train_ids``
            is a priority list, as in RegNeRF's DTU protocol, and its first ``views`` are
            kept). RE10K keeps the first ``views`` of its frames 0, 10, 20, 30 (its test
            frames are the others in [0, 30], whatever ``views`` is; see
            :mod:`frugal_jax.data.re10k`). More than exist is refused.
        downsample: integer factor for quick runs (area-averaged images, K scaled;
            LLFF reads images_{k}/ when it exists).
        ndc: NDC rays; LLFF and DyNeRF only, where it defaults to True.
        white_background: composite RGBA images on white (else black).
        test_every: LLFF/DTU test split ``ids[::test_every]`` (Blender and D-NeRF use their split
            files, RE10K its frame protocol, DyNeRF cam00's frames).
        train_ids, test_ids: explicit view ids replacing the format's split.
        protocol: a named few-shot split; DTU only: "dtu" (train ids DTU_TRAIN_IDS in priority
            order, test ids DTU_TEST_IDS, see :mod:`frugal_jax.data.dtu`).
        bounds: (near, far) ray distances for a format that records none; RE10K only.

    Monocular depth files ``<stem>.depth.npy`` / ``<stem>.depth.exr`` next to the images
    (all views or none) are read into ``Scene.mono_depth`` by every format.

    RE10K records no bounds: near = 1 and far = 100 (pixelSplat's values, ray distances;
    ``meta["bounds_source"]``) unless ``bounds`` gives them.

    Dynamic formats (D-NeRF, DyNeRF) set ``Scene.times``; the static ones leave it None.

    TransientNeRF's simulated lidar folders ("transient") keep their transients in ``meta["transients"]``
    (:func:`frugal_jax.data.transient.load_transient`) and take ``views`` only.

    Returns:
        the loaded :class:`Scene`.

    Raises:
        SceneFormatError: for any bad or missing file, naming the file and the fault.
        ValueError: for bad arguments (unknown fmt, ndc for a non-LLFF scene, ...).
    """
    path = Path(path)
    if not path.exists():
        raise SceneFormatError(path, "scene folder does not exist")
    if fmt is None:
        fmt = detect_format(path)
    if fmt not in FORMATS:
        raise ValueError(f"unknown scene format {fmt!r}; expected one of {sorted(FORMATS)}")
    if fmt not in NDC_FORMATS and ndc:
        raise ValueError(f"ndc=True is for forward-facing LLFF / DyNeRF scenes, not {fmt} ({path})")
    if fmt != "dtu" and protocol is not None:
        raise ValueError(f"protocol={protocol!r} is for DTU scenes, not {fmt} ({path}); LLFF's every-8th-view "
                         "and RE10K's 0/10/20/30 protocols are their defaults")
    if bounds is not None and fmt != "re10k":
        raise ValueError(f"bounds are for RE10K scenes, which record none; {fmt} scenes carry their own ({path})")
    if fmt == "transient":
        if downsample not in (None, 1) or train_ids is not None or test_ids is not None:
            raise ValueError(f"the transient format takes views only (no downsample, train_ids or test_ids) ({path})")
        return load_transient(path, views=views)
    if fmt == "dnerf":
        return load_dnerf(path, views=views, downsample=downsample, white_background=white_background,
                          train_ids=train_ids, test_ids=test_ids)
    if fmt == "dynerf":
        return load_dynerf(path, views=views, downsample=downsample, ndc=ndc, train_ids=train_ids,
                           test_ids=test_ids)
    if fmt == "blender":
        return load_blender(path, views=views, downsample=downsample, white_background=white_background,
                            train_ids=train_ids, test_ids=test_ids)
    if fmt == "llff":
        return load_llff(path, views=views, downsample=downsample, ndc=ndc, test_every=test_every,
                         train_ids=train_ids, test_ids=test_ids)
    if fmt == "re10k":
        near, far = (None, None) if bounds is None else _bounds_pair(bounds, path)
        return load_re10k(path, views=views, downsample=downsample, white_background=white_background,
                          train_ids=train_ids, test_ids=test_ids, near=near, far=far)
    return load_dtu(path, views=views, downsample=downsample, white_background=white_background,
                    test_every=test_every, train_ids=train_ids, test_ids=test_ids, protocol=protocol)


def _bounds_pair(bounds, path: Path) -> tuple[float, float]:
    """``bounds`` as (near, far) floats (a tuple or a JSON list of two numbers)."""
    try:
        near, far = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be two numbers (near, far), got {bounds!r} ({path})") from None
    return near, far
