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

Cost: ``RAYS_PER_DIRECTION`` rays per direction and block of the table's resolution (one level
coarser than the bounce chain: 8x8 colour texels at the default sh_scale 2), each from a
different covered sample of the block (the rasteriser's supersamples, not a texel's mean point,
which need not lie on the covered surface; on the pine either gives the same figures), so a
block's value estimates the mean over its surface; SUN_TABLE_DIRECTIONS x RAYS_PER_DIRECTION rays
per block and side. A block of 4x4 texels had 2 rays: the same rays per texel, but a value of 0,
0.5 or 1 a block carries no detail at that block's scale, only noise, and the table is 61
channels; 8 rays a block of 8x8 gives the pine the same figures against the path tracer in a
quarter of the storage (docs/accuracy/ground-truth.md, "The hot spot, seen").

What a camera sees of a texel is not its mean surface: near the sun's direction it sees mostly
what the sun lights (the hot spot). Seen from direction v, the lit fraction of the surface a
texel shows is E[V_v V_s] / E[V_v] over its samples (V_d: a sample's visibility toward d; E[V_d]
is the table toward d). The joint term is modelled from the two table values and the
correlation rho of the two visibilities, a function of the angle between v and s alone:
E[V_v V_s] = T_v T_s + rho (min(T_v, T_s) - T_v T_s) (rho = 1 at v = s, where the two rays are
one; 0: independent), so the seen visibility is T_s + rho (min(1, T_s / T_v) - T_s); a negative
rho (seen from the far side, the aspen sees less lit surface than its texels' mean) goes toward
the lower bound max(0, T_v + T_s - 1) of the joint term instead (``seen_visibility``, the
shader's ``seen_sun``). A block's T_v from RAYS_PER_DIRECTION rays is
too noisy to divide by, so T_v is read VIEW_LOD_BIAS levels coarser (CORRELATION_SMOOTHING blocks a
side), and rho is fitted with the tables so averaged. Each bake estimates rho per
SUN_CORRELATION_BINS bins of the angle from CORRELATION_SAMPLES covered samples drawn uniformly,
each casting one ray toward every table direction (``CorrelationDraw``, ``correlation_sums``).
"""
from __future__ import annotations

import numpy as np

from pipeline.model import SUN_CORRELATION_BINS, SUN_TABLE_AZIMUTHS, SUN_TABLE_LOWEST, SUN_TABLE_RINGS
from pipeline.transfer.rays import offset_origins

# rays per direction and table texel, each from another covered texel of the block
RAYS_PER_DIRECTION = 8
# covered samples of a bake whose rays toward every direction estimate the table's correlation
CORRELATION_SAMPLES = 8192
# the table toward the camera averaged over this many blocks a side (a power of two: the
# renderer reads it VIEW_LOD_BIAS mip levels coarser), and the correlation fitted so
CORRELATION_SMOOTHING = 4
VIEW_LOD_BIAS = CORRELATION_SMOOTHING.bit_length() - 1
# the table toward the camera is floored here in the seen visibility's ratio T_s / T_v
MIN_VIEW_VISIBILITY = 1.0 / RAYS_PER_DIRECTION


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


def correlation_centres(bins: int = SUN_CORRELATION_BINS) -> np.ndarray:
    """(bins,) float64 degrees: the centres of the correlation's angle bins over 0-180."""
    return (np.arange(bins) + 0.5) * 180.0 / bins


def correlation_sums(scene, backend, points: np.ndarray, normals: np.ndarray, faces: np.ndarray,
                     tables: np.ndarray, bins: int = SUN_CORRELATION_BINS) -> np.ndarray:
    """Sums for the correlation: each sample (world points (N, 3) on faces (N,) with unit normals
    (N, 3), as ``block_visibility`` takes them) casts one ray toward every table direction; with
    tables (N, SUN_TABLE_DIRECTIONS) its table values, per pair of directions i != j binned by the
    angle between them: sum V_i V_j - T_i T_j, sum min(T_i, T_j) - T_i T_j (the room above
    independence) and sum T_i T_j - max(0, T_i + T_j - 1) (the room below). Returns (3, bins)
    float64."""
    dirs = grid_directions()
    nd, n = len(dirs), len(points)
    if n == 0:
        return np.zeros((3, bins))
    src = np.repeat(np.arange(n), nd)
    occ = sun_occluded(scene, backend, np.asarray(points, np.float64)[src], np.asarray(normals, np.float64)[src],
                       np.asarray(faces, np.int64)[src], np.tile(dirs, (n, 1)))
    return pair_sums(1.0 - occ.reshape(n, nd).astype(np.float64), tables, dirs, bins)


def pair_sums(v: np.ndarray, tables: np.ndarray, dirs: np.ndarray, bins: int = SUN_CORRELATION_BINS) -> np.ndarray:
    """``correlation_sums`` from the visibilities v (N, D) in {0, 1} of N samples toward D
    directions dirs (D, 3) and their tables (N, D). Returns (3, bins) float64."""
    nd = len(dirs)
    v, t = np.asarray(v, np.float64), np.asarray(tables, np.float64)
    tt = t.T @ t
    upper, lower = np.zeros((nd, nd)), np.zeros((nd, nd))
    for c in range(0, len(t), 1024):
        a, b = t[c:c + 1024, :, None], t[c:c + 1024, None, :]
        upper += np.minimum(a, b).sum(0)
        lower += np.maximum(a + b - 1.0, 0.0).sum(0)
    ang = np.degrees(np.arccos(np.clip(dirs @ dirs.T, -1.0, 1.0)))
    k = np.minimum((ang * bins / 180.0).astype(np.int64), bins - 1)
    off = ~np.eye(nd, dtype=bool)
    out = np.zeros((3, bins))
    for row, x in enumerate((v.T @ v - tt, upper - tt, tt - lower)):
        out[row] = np.bincount(k[off], x[off], bins)
    return out


def correlation(sums: np.ndarray) -> np.ndarray:
    """(bins,) float32 rho in [-1, 1] from ``correlation_sums``: the excess over independence
    over the room above it (rho >= 0) or below it (rho < 0). A bin without pairs (or without
    room in its tables) takes the value interpolated in angle between its neighbours and
    rho(0) = 1."""
    num, up, low = (np.asarray(x, np.float64) for x in sums)
    centres = correlation_centres(len(num))
    room = np.where(num >= 0.0, up, low)
    ok = room > 1e-9 * max(float(np.max(np.concatenate([up, low]), initial=0.0)), 1e-300)
    rho = np.clip(np.divide(num, room, out=np.zeros_like(num), where=ok), -1.0, 1.0)
    return np.interp(centres, np.concatenate([[0.0], centres[ok]]), np.concatenate([[1.0], rho[ok]])).astype(np.float32)


def correlation_at(rho: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """rho (bins,) read at angles (...) in degrees: linear between 1 at 0 degrees and the bin
    centres, the last centre's value beyond it (the shader's ``seen_sun``)."""
    rho = np.asarray(rho, np.float64)
    return np.interp(np.asarray(angle, np.float64), np.concatenate([[0.0], correlation_centres(len(rho))]),
                     np.concatenate([[1.0], rho]))


def seen_visibility(t_sun: np.ndarray, t_view: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """The lit fraction of what a camera sees of a texel from the table toward the sun (T_s),
    toward the camera (T_v, floored at MIN_VIEW_VISIBILITY) and the correlation read at the
    angle between them (all broadcast): T_s + rho (min(1, T_s / T_v) - T_s) for rho >= 0,
    T_s + rho (T_s - max(0, T_v + T_s - 1) / T_v) below. rho = 0 is the table alone; rho = 1 at
    the camera's own direction lights everything the camera sees."""
    ts, rho = np.asarray(t_sun, np.float64), np.asarray(rho, np.float64)
    tv = np.maximum(np.asarray(t_view, np.float64), MIN_VIEW_VISIBILITY)
    up = np.minimum(1.0, ts / tv) - ts
    down = ts - np.maximum(0.0, tv + ts - 1.0) / tv
    return np.clip(ts + rho * np.where(rho >= 0.0, up, down), 0.0, 1.0)


class CorrelationDraw:
    """A uniform draw of at most ``size`` of a bake's covered samples (those with the ``size``
    largest of one random key per sample), with their tables averaged over their group, gathered
    billboard by billboard (``add``) for ``correlation_sums``."""

    def __init__(self, size: int = CORRELATION_SAMPLES, seed: int = 0):
        self.size = int(size)
        self.rng = np.random.default_rng(seed)
        self.keys = np.zeros(0)
        self.parts: list[np.ndarray] | None = None

    def add(self, points: np.ndarray, normals: np.ndarray, faces: np.ndarray, tables: np.ndarray,
            groups: np.ndarray) -> None:
        """Offer samples (as ``correlation_sums`` takes them); groups (N,) int: each sample's
        table is the mean of its group's (CORRELATION_SMOOTHING blocks a side)."""
        if not len(points):
            return
        _, g, cnt = np.unique(groups, return_inverse=True, return_counts=True)
        t = np.asarray(tables, np.float64)
        tables = (np.stack([np.bincount(g, t[:, j], len(cnt)) for j in range(t.shape[1])], 1) / cnt[:, None])[g]
        keys = self.rng.random(len(points))
        parts = [np.asarray(points, np.float64), np.asarray(normals, np.float64), np.asarray(faces, np.int64),
                 tables.astype(np.float32)]
        if self.parts is not None:
            keys = np.concatenate([self.keys, keys])
            parts = [np.concatenate([a, b]) for a, b in zip(self.parts, parts)]
        if len(keys) > self.size:
            keep = np.argpartition(-keys, self.size)[:self.size]
            keys, parts = keys[keep], [p[keep] for p in parts]
        self.keys, self.parts = keys, parts

    def correlation(self, scene, backend) -> np.ndarray:
        """(SUN_CORRELATION_BINS,) float32 rho of the samples drawn (``correlation``)."""
        if self.parts is None:
            return correlation(np.zeros((3, SUN_CORRELATION_BINS)))
        return correlation(correlation_sums(scene, backend, *self.parts))
