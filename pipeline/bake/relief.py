"""The billboards' relief: per texel, the height above its billboard's plane of the surface seen.

A billboard draws the faces it carries flattened onto its plane, so a leaf that lies a distance
``d`` off the plane is drawn ``d sin(theta)`` away from where it is, seen at ``theta`` from the
plane's normal. The cloud bounds ``d`` (its error bound), but at the default bound that is a
pixel or two at full resolution, and it was most of the billboards' FLIP against the path tracer
(docs/accuracy/ground-truth.md, "The billboards' relief"). The bake therefore keeps, per texel
and side, the mean height of the covered samples it resolved; the renderer intersects each view
ray with that height field (renderer/shaders/relief.glsl) and reads every texture where the ray
meets the surface, not where it crosses the plane.

Heights are signed metres along the billboard's normal in the asset frame (``dot(n, p) -
offset``, Billboard): side 0 the front surface (what a viewer on the normal's side sees, the
largest height), side 1 the back surface (the smallest). Texels without a covered sample are
filled by the mip chain's push-pull like every other layer (a smooth continuation of their
neighbours' heights), so a coarse level holds the coverage-weighted mean height of its
footprint.
"""
from __future__ import annotations

import numpy as np

from pipeline.model import Billboard, Plant

# channels of the relief layer: the front surface's height, the back surface's
RELIEF_CHANNELS = 2


def texel_heights(plant: Plant, bb: Billboard, rounds, n_texels: int) -> np.ndarray:
    """(n_texels,) float32 mean height (m, along ``bb.normal``) of each covered texel's samples.

    rounds: ``pipeline.bake.stage.resolve_surface`` of one side's sample buffer (per round the
    texel rows, their face, mean barycentrics and sample count). Texels no round holds get 0.
    """
    acc = np.zeros(n_texels, np.float64)
    cnt = np.zeros(n_texels, np.float64)
    normal = np.asarray(bb.normal, np.float64)
    for rows, face, b1, b2, count in rounds:
        # the corners' heights of this round's faces only (a plant has far more faces than a
        # billboard's texels meet)
        h = plant.positions[plant.faces[face]] @ normal - float(bb.offset)  # (n, 3)
        d = (1.0 - b1 - b2) * h[:, 0] + b1 * h[:, 1] + b2 * h[:, 2]
        acc += np.bincount(rows, d * count, minlength=n_texels)
        cnt += np.bincount(rows, count, minlength=n_texels)
    return np.where(cnt > 0, acc / np.maximum(cnt, 1.0), 0.0).astype(np.float32)


# The relief is kept where the slab it spans is this many texels thick or more (the median over
# the cloud's billboards of their covered texels' height range, in texels of level 0). Measured
# against the path tracer on nine plants (docs/accuracy/ground-truth.md, "The billboards'
# relief"): the four with slabs of 9-17 texels drew their leaves closer to where they are (FLIP
# at full resolution 0.29-0.36 -> 0.24-0.32); the four of 4-6.4 texels got worse at a distance
# (their billboards' coverage up to 1.18x and FLIP at 4x up to 0.21 -> 0.39: a texel there holds
# several leaves of different heights, and the march's one-step tolerance widens every leaf by a
# texel, as much as the parallax it corrects), and one of 1 texel did not change.
MIN_SLAB_TEXELS = 8.0


def flat_for_sure(plant: Plant, cloud, texels_per_meter: float) -> bool:
    """Whether the cloud's slab is under ``MIN_SLAB_TEXELS`` without rasterising anything: a
    billboard's span (``billboard_span``) is at most the height range of its faces' corners
    (every texel height is a mean of points on those faces), so when fewer than half the
    billboards with faces reach the threshold by that bound, their median cannot. (The median
    counts the billboards with a covered texel only; the bake checks the slab it then measures.)"""
    reach = []
    for bb in cloud.billboards:
        if len(bb.faces):
            h = plant.positions[plant.faces[np.asarray(bb.faces, np.int64)]].reshape(-1, 3) @ np.asarray(bb.normal, np.float64)
            reach.append((h.max() - h.min()) * float(texels_per_meter) >= MIN_SLAB_TEXELS)
    return 2 * int(np.sum(reach)) < len(reach)


def billboard_span(heights: np.ndarray, alpha: np.ndarray, cutoff: float, texels_per_meter: float) -> float | None:
    """One billboard's height range in texels of level 0: ``heights`` (h, w) its front surface's
    level-0 relief (m), ``alpha`` (h, w) its level-0 alpha, over the texels passing ``cutoff``;
    None when none does."""
    cov = alpha >= cutoff
    if not cov.any():
        return None
    h = heights[cov]
    return float(h.max() - h.min()) * float(texels_per_meter)


def median_slab(spans) -> float:
    """The cloud's slab (texels): the median of its billboards' spans (None ones left out), 0 for
    none."""
    spans = [s for s in spans if s is not None]
    return float(np.median(spans)) if spans else 0.0


def slab_texels(placements, atlases, texels_per_meter: float) -> float:
    """Median over the billboards (``placements``: AtlasPlacement per billboard) of their height
    range (front surface, level 0, covered texels only) in texels of level 0; 0 for atlases
    without relief or covered texels."""
    spans = []
    for pl in placements:
        at = atlases[pl.atlas]
        if at.relief is None:
            return 0.0
        sl = (slice(pl.y, pl.y + pl.h), slice(pl.x, pl.x + pl.w))
        spans.append(billboard_span(at.relief[0][sl][..., 0], at.color[0][sl][..., 3], at.coverage_threshold,
                                    texels_per_meter))
    return median_slab(spans)
