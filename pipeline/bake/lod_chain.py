"""The coarser levels of an asset's level-of-detail chain: further billboard clouds for far
plants, each clustered (pipeline.cluster) and baked (pipeline.bake) from the SAME plant and
transfer as the main cloud, so every level is lit by one set of coefficients.

Levels after the main cloud (error bound eps, the preset's):
  * ``coarse``: error bound 4 eps, a quarter of the bark triangles, a quarter of the texels;
  * ``far``: at most FAR_CARDS cards (the count-driven clustering), all bark on the cards, a
    sixteenth of the texels.
A level that comes out no smaller than the one before it is dropped (tiny plants), and the
``far`` level is not searched at all when the level before it already has at most FAR_CARDS
cards: that level already is a cloud of at most FAR_CARDS cards, and the count-driven search
(a bisection of greedy clusterings, ~8 of them) is the chain's dearest step (the shared willow:
its coarse level has 7 cards, and the search took 15-20 s of a 22 s ``lod`` stage only for its
8-card result to be dropped).
"""
from __future__ import annotations

import dataclasses

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.model import BakedTextures, BillboardCloud, Plant, Transfer

COARSE_FACTOR = 4.0
FAR_CARDS = 8
LEVEL_NAMES = ("coarse", "far")


def chain_settings(cluster: ClusterSettings, bake: BakeSettings) -> list[tuple[str, ClusterSettings, BakeSettings]]:
    """(name, cluster settings, bake settings) of each coarser level, derived from the main
    cloud's settings."""
    eps = min(float(cluster.epsilon) * COARSE_FACTOR, 0.5)
    coarse_c = dataclasses.replace(cluster, epsilon=eps, billboards=None,
                                   bark_triangles=max(4, int(cluster.bark_triangles) // 4))
    far_c = dataclasses.replace(cluster, billboards=FAR_CARDS, bark="billboard")
    texels = int(bake.target_texels)
    coarse_b = dataclasses.replace(bake, target_texels=max(1, texels // 4), texels_per_meter=None,
                                   texels_per_diameter=None)
    far_b = dataclasses.replace(coarse_b, target_texels=max(1, texels // 16))
    return [(LEVEL_NAMES[0], coarse_c, coarse_b), (LEVEL_NAMES[1], far_c, far_b)]


def bake_lod_chain(plant: Plant, transfer: Transfer, main_cloud: BillboardCloud,
                   cluster: ClusterSettings, bake: BakeSettings,
                   progress=None) -> list[tuple[str, BillboardCloud, BakedTextures]]:
    """[(name, cloud, baked)] of the coarser levels, finest first."""
    out = []
    prev = len(main_cloud.billboards)
    for name, cs, bs in chain_settings(cluster, bake):
        if cs.billboards is not None and prev <= cs.billboards:
            continue  # the level before already has at most that many cards
        cloud = cluster_plant(plant, cs)
        if len(cloud.billboards) == 0 or len(cloud.billboards) >= prev:
            continue
        out.append((name, cloud, bake_textures(plant, transfer, cloud, bs, progress=progress)))
        prev = len(cloud.billboards)
    return out
