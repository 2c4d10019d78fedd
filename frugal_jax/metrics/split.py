"""Scores of a static / dynamic split (WavePlanes' space-only render, supplement Fig. 6).

Given the space-only render of a view, the full render, and the exact images of the scene
with and without its moving objects plus the mask of pixels a moving object covers, the
split is right when (a) off the mask the static render equals the full render, and (b) on
the mask it shows what is behind the moving object (the static ground truth), not the object.

Colour judges (b) only where the content behind the object was ever seen: a slab under an object
that turns in place is hidden in every frame, so no split can know its colour. Its geometry can
still be judged: :func:`depth_absent` asks whether the static render's rays end at the static
surface rather than on the object.

Both also count how well the field reconstructs what lies behind. :func:`own_reference_scores` takes
that out: it scores the static render against the field's own render of each pixel at times when no
moving object covers it. :func:`absent_by_contrast` groups the colour test by how far the object's colour
is from what lies behind it, where a small error of the static render can or cannot flip the test.
"""

from __future__ import annotations

import numpy as np


def _closer(a, b, c) -> np.ndarray:
    """(...) bool: ``a`` is closer to ``b`` than to ``c`` (squared distance over the last axis)."""
    return np.sum((a - b) ** 2, -1) < np.sum((a - c) ** 2, -1)


def _float64(*arrays) -> tuple:
    """The arrays as float64 NumPy arrays."""
    return tuple(np.asarray(a, np.float64) for a in arrays)


def _shown(full_render, static_gt, full_gt, moving_mask) -> np.ndarray:
    """(..., H, W) bool: masked pixels where the full render shows the moving object (it is closer to
    ``full_gt`` than to ``static_gt``)."""
    return np.asarray(moving_mask, bool) & _closer(full_render, full_gt, static_gt)


def pooled_masked_psnr(pred, gt, mask) -> float:
    """PSNR of the squared error pooled over every masked pixel (and channel) of every view."""
    mse = float(np.mean(((pred - gt) ** 2)[mask]))
    return float("inf") if mse == 0 else float(-10.0 * np.log10(mse))


def static_split_scores(static_render, full_render, static_gt, full_gt, moving_mask) -> dict:
    """Measured static / dynamic split of one or more views.

    Args:
        static_render, full_render: (..., H, W, 3) renders with and without the space-time part removed.
        static_gt, full_gt: (..., H, W, 3) exact images without and with the moving objects.
        moving_mask: (..., H, W) bool, pixels where a moving object is visible.

    Returns:
        dict with ``still_psnr`` (static vs full render off the mask), ``moving_psnr_static_gt`` and
        ``moving_psnr_full_gt`` (static render on the mask against each ground truth),
        ``moving_absent`` (fraction of masked pixels whose static render is closer to the static
        ground truth than to the full one), ``moving_rendered`` (fraction of masked pixels whose full
        render is closer to the full ground truth than to the static one: the moving object is
        there to remove), ``moving_absent_where_rendered`` (``moving_absent`` over those pixels only)
        and ``moving_fraction`` (masked share of the pixels).
    """
    s, f, sg, fg = _float64(static_render, full_render, static_gt, full_gt)
    m = np.asarray(moving_mask, bool)
    out = {"moving_fraction": float(m.mean())}
    out["still_psnr"] = pooled_masked_psnr(s, f, ~m) if (~m).any() else None
    if m.any():
        out["moving_psnr_static_gt"] = pooled_masked_psnr(s, sg, m)
        out["moving_psnr_full_gt"] = pooled_masked_psnr(s, fg, m)
        closer = _closer(s, sg, fg)
        rendered = _shown(f, sg, fg, m)
        out["moving_absent"] = float(closer[m].mean())
        out["moving_rendered"] = float(rendered.sum() / m.sum())
        out["moving_absent_where_rendered"] = float(closer[rendered].mean()) if rendered.any() else None
    else:
        out.update(moving_psnr_static_gt=None, moving_psnr_full_gt=None, moving_absent=None, moving_rendered=None,
                   moving_absent_where_rendered=None)
    return out


def moving_left(static_render, full_render, static_gt, full_gt, moving_mask) -> np.ndarray:
    """(..., H, W) bool: the masked pixels that :func:`static_split_scores`' colour test counts as failed,
    where the full render shows the moving object (it is closer to ``full_gt`` than to ``static_gt``)
    and the static render is not closer to ``static_gt`` than to ``full_gt``."""
    s, f, sg, fg = _float64(static_render, full_render, static_gt, full_gt)
    return _shown(f, sg, fg, moving_mask) & ~_closer(s, sg, fg)


#: Edges of the contrast bins of :func:`absent_by_contrast` (RGB distance between the exact image and
#: the exact static image at a pixel).
CONTRAST_EDGES = (0.0, 0.1, 0.2, 0.3, 0.5)


def absent_by_contrast(static_render, full_render, static_gt, full_gt, moving_mask, edges=CONTRAST_EDGES) -> dict:
    """The colour test of :func:`static_split_scores` grouped by how far apart its two answers are.

    Where the moving object has nearly the colour of what lies behind it, a static render a little off
    (a blurred checker edge, say) can land nearer the object without showing any of it. Binning the
    pixels by that contrast, ``|full_gt - static_gt|``, separates such pixels from those where a render
    fails only when it is far off: with contrast ``c``, a render within ``c / 2`` of the static colour
    always passes.

    Returns:
        ``{lo: {"absent": share, "pixels": n}}`` over the masked pixels where the full render shows the
        object (as ``moving_absent_where_rendered``) whose contrast lies in ``[lo, next edge)``, the last
        bin open; ``absent`` is None for an empty bin.
    """
    s, f, sg, fg = _float64(static_render, full_render, static_gt, full_gt)
    shown = _shown(f, sg, fg, moving_mask)
    contrast = np.sqrt(np.sum((fg - sg) ** 2, -1))
    absent = _closer(s, sg, fg)
    out = {}
    for lo, hi in zip(edges, (*edges[1:], np.inf)):
        group = shown & (contrast >= lo) & (contrast < hi)
        out[float(lo)] = {"absent": float(absent[group].mean()) if group.any() else None, "pixels": int(group.sum())}
    return out


def opaque_depth(depth, opacity, far: float):
    """Where a ray ends, a miss counting as ``far``: ``depth * opacity + (1 - opacity) * far`` for a
    render's expected termination distance and opacity; exact depths (0 where the ray misses) take
    ``opacity = depth > 0``."""
    depth, opacity = _float64(depth, opacity)
    return depth * opacity + (1.0 - opacity) * far


def depth_absent(static_depth, full_depth, static_gt_depth, full_gt_depth, moving_mask) -> dict:
    """Whether the static render's geometry lost the moving objects (all depths from :func:`opaque_depth`).

    Returns:
        dict with ``depth_rendered`` (share of masked pixels whose full render ends nearer the exact
        depth with the objects than without: the object's geometry is there to remove) and
        ``depth_absent_where_rendered`` (share of those whose static render ends nearer the exact
        depth without the objects), None where no pixel qualifies.
    """
    s, f, sg, fg = _float64(static_depth, full_depth, static_gt_depth, full_gt_depth)
    m = np.asarray(moving_mask, bool)
    rendered = m & (np.abs(f - fg) < np.abs(f - sg))
    absent = np.abs(s - sg) < np.abs(s - fg)
    return {"depth_rendered": float(rendered.sum() / m.sum()) if m.any() else None,
            "depth_absent_where_rendered": float(absent[rendered].mean()) if rendered.any() else None}


def own_reference_scores(static_render, full_render, reference, static_gt, full_gt, moving_mask, seen=None) -> dict:
    """The split scored against the field itself.

    Args:
        static_render, full_render, static_gt, full_gt, moving_mask: as for :func:`static_split_scores`.
        reference: (..., H, W, 3) the field's render of each pixel at times when no moving object covers it,
            NaN where there is no such time.
        seen: (..., H, W) bool, where what lies behind the moving content was seen in training (default all).

    Returns:
        dict over the masked pixels where the full render shows the object (closer to ``full_gt``) and a
        reference exists: ``with_reference`` (their share of the pixels showing the object),
        ``absent_own`` (share where the static render is closer to the reference than to the full
        render) and, where also ``seen``, ``reference_absent`` (share where the reference is closer to
        ``static_gt`` than to ``full_gt``: how often the field itself shows the static content there);
        None where no pixel qualifies.
    """
    s, f, r, sg, fg = _float64(static_render, full_render, reference, static_gt, full_gt)
    m = np.asarray(moving_mask, bool)
    seen = np.ones_like(m) if seen is None else np.asarray(seen, bool)
    shown = _shown(f, sg, fg, m)
    has = shown & np.isfinite(r).all(-1)
    return {"with_reference": float(has.sum() / shown.sum()) if shown.any() else None,
            "absent_own": float(_closer(s, r, f)[has].mean()) if has.any() else None,
            "reference_absent": float(_closer(r, sg, fg)[has & seen].mean()) if (has & seen).any() else None}
