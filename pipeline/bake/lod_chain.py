"""The coarser levels of an asset's level-of-detail chain: further billboard clouds for far
plants, each clustered (pipeline.cluster) and baked (pipeline.bake) from the SAME plant and
transfer as the main cloud, so every level is lit by one set of coefficients.

Levels after the main cloud (error bound eps, the preset's):
  * ``coarse``: error bound 4 eps (the main cloud's angle bound), a quarter of the bark triangles;
  * ``far``: at most FAR_CARDS cards (the count-driven clustering, no angle bound, its search
    started at the coarse bound and stopped within FAR_TOLERANCE), all bark on the cards.
A level that comes out no smaller than the one before it is dropped (tiny plants), and the
``far`` level is not searched at all when the level before it already has at most FAR_CARDS
cards: that level already is a cloud of at most FAR_CARDS cards, and the count-driven search
(a bisection of greedy clusterings, ~8 of them) is the chain's dearest step (the shared willow:
its coarse level has 7 cards, and the search took 15-20 s of a 22 s ``lod`` stage only for its
8-card result to be dropped).

The switch rule (renderer/lod.py, one knob PX): level 1 (the main cloud) is drawn below PX
pixels of projected plant size, level k >= 2 below T_k = PX * r_k with ``switch_ratios`` r_k =
min(e_1 / e_k, r_{k-1} / 2) (r_{k-1} / 4 when an error is unknown), e_k a level's largest card
error (``cloud_error``, metres). Texel density follows it: level k is baked at the main cloud's
texels per metre times r_k ** DENSITY_EXPONENT, and at most so many that it has r_k times the
main cloud's texels in all (the earlier rule's budget: a quarter for ``coarse``). At exponent 1
a level would have, at its own largest drawn size, as many texels per screen pixel as the main
cloud at PX (the band and the per-instance jitter scale every level's sizes alike), for any PX;
but a level is also drawn at every smaller size, down to a few pixels, and there the renderer's
coverage fell by 11-17 % at 5-7 px with cards of ~50 texels (the willow's coarse level at
exponent 1 against the earlier rule). At exponent 0.5 (half-way in log scale) it stays within
+2/-4 % of the earlier rule at 5-27 px, FLIP within 0.0007, with half the atlas
(docs/benchmarks.md, "LoD chain cost"; ``plantbake bench lod-density``); 0 bakes as before.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from pipeline.bake.stage import BakeSettings, bake_textures, texel_density
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.model import BakedTextures, BillboardCloud, Plant, Transfer

COARSE_FACTOR = 4.0
FAR_CARDS = 8
# the far level's count search stops within this factor of the smallest bound that fits FAR_CARDS
# (the count alone decides what a handful of cards a few pixels wide look like): the shared
# willow's search 8 clusterings -> 4, 11.2 -> 6.4 s, 7 cards at bound 0.067 instead of 8 at 0.059
FAR_TOLERANCE = 1.2
LEVEL_NAMES = ("coarse", "far")
SWITCH_HALVING = 0.5    # each level switches at most half as far (in pixels) as the one before
SWITCH_UNKNOWN = 0.25   # ... and at a quarter when an error is unknown (0)
DENSITY_EXPONENT = 0.5  # level k's texels per metre: the main cloud's times r_k ** this (by measurement)


def cloud_error(cloud: BillboardCloud) -> float:
    """Largest billboard error of a cloud, metres (0 for an empty one)."""
    return max((float(b.max_error) for b in cloud.billboards), default=0.0)


def switch_ratios(errors: list[float]) -> np.ndarray:
    """(L,) r_k = T_k / PX of levels 1..L (the module docstring's rule), errors[k-1] = e_k in
    metres (0 / unknown allowed); r_1 = 1, decreasing."""
    out: list[float] = []
    e1 = float(errors[0]) if len(errors) else 0.0
    for k, e in enumerate(errors):
        if k == 0:
            r = 1.0
        elif e1 > 0 and e > 0:
            r = min(e1 / float(e), out[-1] * SWITCH_HALVING)
        else:
            r = out[-1] * SWITCH_UNKNOWN
        out.append(r)
    return np.asarray(out, np.float64)


def chain_settings(cluster: ClusterSettings) -> list[tuple[str, ClusterSettings]]:
    """(name, cluster settings) of each coarser level, derived from the main cloud's."""
    eps = min(float(cluster.epsilon) * COARSE_FACTOR, 0.5)
    coarse_c = dataclasses.replace(cluster, epsilon=eps, billboards=None,
                                   bark_triangles=max(4, int(cluster.bark_triangles) // 4))
    # the far count search starts at the coarse level's bound (its cloud has more than FAR_CARDS
    # cards, so the bound that fits lies above) and stops within FAR_TOLERANCE of the smallest
    far_c = dataclasses.replace(cluster, billboards=FAR_CARDS, bark="billboard", epsilon=eps,
                                count_tolerance=FAR_TOLERANCE)
    return [(LEVEL_NAMES[0], coarse_c), (LEVEL_NAMES[1], far_c)]


def level_texel_density(main_tpm: float, main_cloud: BillboardCloud, cloud: BillboardCloud,
                        ratio: float) -> float:
    """Texels per metre of a coarser level with switch ratio ``ratio`` (module docstring): the
    main cloud's ``main_tpm`` times ratio ** DENSITY_EXPONENT, and never more texels in all than
    the main cloud's times the ratio (a coarse card can span more area than the leaves it merges)."""
    cap = main_tpm * math.sqrt(ratio * main_cloud.card_area() / max(cloud.card_area(), 1e-300))
    return min(main_tpm * ratio ** DENSITY_EXPONENT, cap)


def level_bake_settings(bake: BakeSettings, texels_per_meter: float) -> BakeSettings:
    """The main cloud's bake settings at another texel density (texels per metre)."""
    return dataclasses.replace(bake, texels_per_meter=float(texels_per_meter), texels_per_diameter=None)


def bake_lod_chain(plant: Plant, transfer: Transfer, main_cloud: BillboardCloud,
                   cluster: ClusterSettings, bake: BakeSettings,
                   progress=None, reuse: dict | None = None,
                   bake_reuse: dict | None = None) -> list[tuple[str, BillboardCloud, BakedTextures]]:
    """[(name, cloud, baked)] of the coarser levels, finest first; each level's texel density is
    the main cloud's (``bake``'s rule on ``main_cloud``) times its switch ratio ** DENSITY_EXPONENT. ``reuse``: the
    dict the main cloud was clustered with (cluster_plant: its elements are not built again);
    ``bake_reuse``: the one the main cloud was baked with (bake_textures: the sun table's rays)."""
    out = []
    prev = len(main_cloud.billboards)
    tpm = texel_density(plant, main_cloud, bake)
    errors = [cloud_error(main_cloud)]
    for name, cs in chain_settings(cluster):
        if cs.billboards is not None and prev <= cs.billboards:
            continue  # the level before already has at most that many cards
        cloud = cluster_plant(plant, cs, reuse=reuse)
        if len(cloud.billboards) == 0 or len(cloud.billboards) >= prev:
            continue
        ratio = float(switch_ratios(errors + [cloud_error(cloud)])[-1])
        bs = level_bake_settings(bake, level_texel_density(tpm, main_cloud, cloud, ratio))
        out.append((name, cloud, bake_textures(plant, transfer, cloud, bs, progress=progress, reuse=bake_reuse)))
        errors.append(cloud_error(cloud))
        prev = len(cloud.billboards)
    return out
