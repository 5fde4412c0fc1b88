"""The billboards' own sun shadow: per texel, the plant's sun visibility for a table of directions.

A billboard cloud flattens each leaf onto its plane. Drawn into the sun's shadow map, the
flattened leaves shadow each other where they lie on one plane and at the plane's depth, not as
the leaves do (docs/accuracy/ground-truth.md, "the billboards' own sun shadow is the flattened
cloud's"). So the bake traces, from the surface each texel shows, rays toward a fixed table of
sun directions against the *original* plant (the transfer's ray backends, its alpha rule), and
the renderer reads the plant's own shadow from that table, the shadow map then only for other
plants (renderer/shaders/billboard.frag).

Directions (asset frame, +Y up): SUN_TABLE_RINGS rings of SUN_TABLE_AZIMUTHS directions at
elevations e_i = LOWEST + i (90 - LOWEST) / rings (10, 26, 42, 58, 74 degrees), azimuth
360 j / azimuths degrees from +X toward +Z: d = (cos e cos a, sin e, cos e sin a), index
i * azimuths + j; then the zenith, index rings * azimuths. A direction between them is read
bilinearly in (elevation, azimuth), azimuth wrapping, the zenith the top "ring" of one value,
below LOWEST read at LOWEST (``table_weights``; the shader's ``own_sun`` is the same rule). Rings,
not a hemi-octahedral grid: a 5 x 5 one puts 16 of its 25 directions on the horizon and none
between 0 and 45 degrees, where a morning sun is.

Cost: ``rays_per_block`` rays per direction and block of the table's resolution
(``BakeSettings.sun_table_scale`` colour texels a side: 8 x 8 in the default preset; unset, one
level coarser than the bounce chain, 8 x 8 at sh_scale 2 and 16 x 16 at 4; RAYS_PER_DIRECTION
from 8 x 8 up, the same rays per colour texel below), each from a
different covered sample of the block (the rasteriser's supersamples, not a texel's mean point,
which need not lie on the covered surface; on the pine either gives the same figures), so a
block's value estimates the mean over its surface; SUN_TABLE_DIRECTIONS x RAYS_PER_DIRECTION rays
per block and side. Blocks of 4x4 texels had 2 rays: the same rays per texel, but a block valued
0, 0.5 or 1 carries no detail at its own scale, only noise, in 61 channels; 8 rays a block of 8x8
give the plants the same figures against the path tracer in a quarter of the storage
(docs/accuracy/ground-truth.md, "The hot spot, seen").
"""
from __future__ import annotations

import numpy as np

from pipeline.model import SUN_TABLE_AZIMUTHS, SUN_TABLE_LOWEST, SUN_TABLE_RINGS
from pipeline.transfer.rays import offset_origins

# rays per direction and table texel, each from another covered texel of the block
RAYS_PER_DIRECTION = 8
# the block (colour texels a side) that RAYS_PER_DIRECTION is for; a finer table keeps its rays per
# colour texel (rays_per_block)
RAYS_BLOCK = 8

# BakeSettings.sun_table "auto" traces the table where the billboards are flat, and also where they
# keep the relief but their cards' total area is at least this many squares of the plant's diameter.
# A crowded cloud's planes each hold many leaves that shade one another, which its shadow map of
# planes cannot draw, whatever depth the relief gives them: against the path tracer the oak and the
# pine with the relief came out 1.041 / 1.038 of its luminance without the table, 1.026 / 1.025 with
# it (card area 22 and 14 diameters squared), while the relief plants with sparse clouds (aspen,
# generated conifer, broadleaf, grass: 1.7-4.5) are within 1.5 % without it and the table darkens
# them (the conifer 0.986 -> 0.943). A rule fitted to nine plants in that gap (4.5 to 13.7), not a
# derived bound: docs/accuracy/ground-truth.md, "One texel a pixel".
CROWDED_CARD_AREA = 8.0


def rays_per_block(block: int) -> int:
    """Rays per direction for a table texel of ``block`` x ``block`` colour texels:
    RAYS_PER_DIRECTION from RAYS_BLOCK x RAYS_BLOCK up, the same rays per colour texel below (2 at
    4 x 4, at least 1)."""
    return int(max(1, min(RAYS_PER_DIRECTION, RAYS_PER_DIRECTION * block * block // RAYS_BLOCK ** 2)))


def crowded(cloud, diameter: float) -> bool:
    """Whether a cloud's cards (BillboardCloud) cover at least CROWDED_CARD_AREA x ``diameter``^2
    (metres) in all: where "auto" traces the table though the billboards keep the relief."""
    return cloud.card_area() >= CROWDED_CARD_AREA * float(diameter) ** 2


def _ring_step(rings: int) -> float:
    return (90.0 - SUN_TABLE_LOWEST) / rings


def grid_directions(rings: int = SUN_TABLE_RINGS, azimuths: int = SUN_TABLE_AZIMUTHS) -> np.ndarray:
    """(rings * azimuths + 1, 3) float64 unit directions of the table (index ring * azimuths + j,
    the zenith last)."""
    e = np.radians(SUN_TABLE_LOWEST + np.arange(rings) * _ring_step(rings))
    a = np.radians(np.arange(azimuths) * 360.0 / azimuths)
    e, a = np.meshgrid(e, a, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)], -1).reshape(-1, 3)
    return np.concatenate([d, [[0.0, 1.0, 0.0]]])


def table_weights(d: np.ndarray, rings: int = SUN_TABLE_RINGS,
                  azimuths: int = SUN_TABLE_AZIMUTHS) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear read of the table at directions d (N, 3) (asset frame, any length > 0) ->
    (indices (N, 4) int64, weights (N, 4) summing to 1)."""
    d = np.asarray(d, np.float64).reshape(-1, 3)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    e = np.degrees(np.arcsin(np.clip(d[:, 1], -1.0, 1.0)))
    gi = np.clip((e - SUN_TABLE_LOWEST) / _ring_step(rings), 0.0, float(rings))
    i0 = np.minimum(np.floor(gi), rings - 1).astype(np.int64)
    fi = gi - i0
    gj = (np.degrees(np.arctan2(d[:, 2], d[:, 0])) % 360.0) * azimuths / 360.0
    j0 = np.floor(gj).astype(np.int64) % azimuths
    fj = gj - np.floor(gj)
    j1 = (j0 + 1) % azimuths
    top = i0 + 1 >= rings  # the ring above is the zenith
    up0 = np.where(top, rings * azimuths, (i0 + 1) * azimuths + j0)
    up1 = np.where(top, rings * azimuths, (i0 + 1) * azimuths + j1)
    idx = np.stack([i0 * azimuths + j0, i0 * azimuths + j1, up0, up1], 1)
    w = np.stack([(1 - fi) * (1 - fj), (1 - fi) * fj, fi * (1 - fj), fi * fj], 1)
    return idx, w


def read_table(table: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Visibility (...,) of tables (..., SUN_TABLE_DIRECTIONS) read toward one direction d (3,)."""
    idx, w = table_weights(np.asarray(d, np.float64)[None])
    return (np.asarray(table)[..., idx[0]] * w[0]).sum(-1)


def block_visibility(scene, backend, points: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                     block: np.ndarray, rays_per_direction: int = RAYS_PER_DIRECTION,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Own sun visibility per block of texels.

    points (N, 3) world positions of the covered samples (the surface the texels show), normals
    (N, 3) their faces' unit normals, faces (N,) those faces (skipped by their rays), block (N,)
    int64 the table texel each belongs to. Each ray of a block starts at another of its samples,
    in an order shuffled with ``seed``. Returns (inverse (N,) int64 index of each sample's block
    in the result, visibility (B, SUN_TABLE_DIRECTIONS) float32 in [0, 1]).
    """
    dirs = grid_directions()
    nd = len(dirs)
    uniq, inverse, counts = np.unique(block, return_inverse=True, return_counts=True)
    if len(points) == 0:
        return inverse, np.ones((0, nd), np.float32)
    shuffle = np.random.default_rng(seed).permutation(len(inverse))
    order = shuffle[np.argsort(inverse[shuffle], kind="stable")]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    nb, r = len(uniq), int(rays_per_direction)
    # for block b, direction k, ray j: texel rank (k r + j + b) mod m_b of the block
    k = np.arange(nd)[None, :, None]
    j = np.arange(r)[None, None, :]
    b = np.arange(nb)[:, None, None]
    rank = (k * r + j + b) % counts[:, None, None]
    src = order[start[:, None, None] + rank].reshape(-1)
    d = np.broadcast_to(dirs[None, :, None, :], (nb, nd, r, 3)).reshape(-1, 3)
    occ = sun_occluded(scene, backend, np.asarray(points, np.float64)[src], np.asarray(normals, np.float64)[src],
                       np.asarray(faces, np.int64)[src], d).reshape(nb, nd, r)
    return inverse, (1.0 - occ.mean(2)).astype(np.float32)


def sun_occluded(scene, backend, points: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                 dirs: np.ndarray) -> np.ndarray:
    """(N,) bool: the ray from each surface point (world, N x 3) of its face (N,) with unit normal
    (N, 3) toward dirs (N, 3) or one (3,) direction is blocked by the plant. The origin is offset
    to the ray's side of the face and the face skipped, as the transfer's rays are."""
    d = np.broadcast_to(np.asarray(dirs, np.float64), np.shape(points))
    side = np.where((normals * d).sum(1) >= 0.0, 1.0, -1.0)[:, None]
    org = offset_origins(scene.to_local(points), normals * side)
    skip = np.full((len(points), 4), -1, np.int32)
    skip[:, 0] = faces
    return backend.occluded(org, np.ascontiguousarray(d, np.float32), skip)
