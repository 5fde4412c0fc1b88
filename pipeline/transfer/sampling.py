"""Sample directions for the Monte Carlo transfer: stratified, cosine-weighted, rotated per point.

One shared sample set lives in a local frame (+Z = the surface normal); every sample point turns
it by its own frame (tangent, bitangent, normal), whose tangent is rotated about the normal by a
random angle from a hash of (seed, the point's key). Neighbouring points so never share structured
error, the set is the same for every point (the kernels keep it in one small buffer), and all of
it is deterministic for a seed. Directions about -n (the translucency lobe and the back side) are
the negated set, so one set serves both hemispheres.
"""
from __future__ import annotations

import math

import numpy as np


def _radical_inverse_base2(i: np.ndarray) -> np.ndarray:
    i = i.astype(np.uint32)
    i = ((i << np.uint32(16)) | (i >> np.uint32(16))).astype(np.uint32)
    i = (((i & np.uint32(0x55555555)) << np.uint32(1)) | ((i & np.uint32(0xAAAAAAAA)) >> np.uint32(1)))
    i = (((i & np.uint32(0x33333333)) << np.uint32(2)) | ((i & np.uint32(0xCCCCCCCC)) >> np.uint32(2)))
    i = (((i & np.uint32(0x0F0F0F0F)) << np.uint32(4)) | ((i & np.uint32(0xF0F0F0F0)) >> np.uint32(4)))
    i = (((i & np.uint32(0x00FF00FF)) << np.uint32(8)) | ((i & np.uint32(0xFF00FF00)) >> np.uint32(8)))
    return i.astype(np.float64) * (1.0 / 4294967296.0)


def unit_square_samples(n: int, seed: int = 0, method: str = "stratified") -> np.ndarray:
    """(n, 2) float64 points in [0, 1)^2.

    stratified: multi-jittered (Chiu, Shirley, Wang 1994): one point in every cell of an a x b
        grid with a*b = n (a ~ sqrt(n)) *and* one in each of the n fine strata of each axis
        (the sub-cell offsets shuffled per column and per row), which halves the error of
        smooth integrands against plain jittered cells at the same n (both hemispheres of a
        two-sided point get only n/2 rays each). When n has no good factorisation the grid
        is sqrt(n) rounded down and the rest Hammersley points.
    hammersley: (i + 0.5)/n and the base-2 radical inverse with a Cranley-Patterson shift.
    uniform: i.i.d. uniform (for the convergence test only).
    """
    if n < 1:
        raise ValueError("need at least one sample")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x5A11])
    if method == "uniform":
        return rng.random((n, 2))
    if method == "hammersley":
        i = np.arange(n)
        u = np.stack([(i + 0.5) / n, _radical_inverse_base2(i)], axis=1)
        return (u + rng.random(2)) % 1.0
    if method != "stratified":
        raise ValueError(f"unknown sampling method {method!r}")
    a = int(math.isqrt(n))
    while a > 1 and n % a:
        a -= 1
    b = n // a
    if a * 4 < int(math.isqrt(n)):  # prime-ish n: grid of the largest square, rest Hammersley
        a = b = int(math.isqrt(n))
    i = np.arange(a)[:, None]
    j = np.arange(b)[None, :]
    sub_x = np.argsort(rng.random((a, b)), axis=1)  # fine x stratum of cell (i, j), a permutation per column i
    sub_y = np.argsort(rng.random((a, b)), axis=0)  # fine y stratum, a permutation per row j
    x = (i + (sub_x + rng.random((a, b))) / b) / a
    y = (j + (sub_y + rng.random((a, b))) / a) / b
    u = np.stack([x.ravel(), y.ravel()], axis=1)
    rest = n - len(u)
    if rest:
        i = np.arange(rest)
        h = np.stack([(i + 0.5) / rest, _radical_inverse_base2(i)], axis=1)
        u = np.concatenate([u, (h + rng.random(2)) % 1.0])
    return u


def cosine_hemisphere(u: np.ndarray) -> np.ndarray:
    """(n, 2) unit-square points -> (n, 3) cosine-weighted directions about +Z (Shirley's concentric
    disk mapping, which keeps strata compact). pdf = cos(theta)/pi."""
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    r = np.where(np.abs(a) > np.abs(b), a, b)
    phi = np.where(
        np.abs(a) > np.abs(b),
        (math.pi / 4) * np.divide(b, a, out=np.zeros_like(b), where=a != 0),
        math.pi / 2 - (math.pi / 4) * np.divide(a, b, out=np.zeros_like(a), where=b != 0),
    )
    x = r * np.cos(phi)
    y = r * np.sin(phi)
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    d = np.stack([x, y, z], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def local_sample_set(n: int, seed: int = 0, method: str = "stratified") -> np.ndarray:
    """(n, 3) float64 cosine-weighted directions about +Z, ordered so consecutive samples are
    neighbours on the disk (better ray coherence in the kernels)."""
    d = cosine_hemisphere(unit_square_samples(n, seed, method))
    if method != "uniform":
        order = np.lexsort((np.arctan2(d[:, 1], d[:, 0]), np.round(d[:, 2] * 8)))
        d = d[order]
    return d


def _hash_u01(seed: int, idx: np.ndarray) -> np.ndarray:
    """Deterministic per-index uniform numbers in [0, 1) (splitmix64 of seed and index)."""
    x = (idx.astype(np.uint64) + np.uint64((int(seed) * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF))
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        x = x ^ (x >> np.uint64(31))
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


# The tangent field's singular direction: frames turn continuously with the normal everywhere but
# within a hair of +-FRAME_POLE (any tangent field has such a point). Duff et al.'s branchless
# basis flips across the whole n.z = 0 circle instead, where the vertical leaves and bark of a
# plant put many normals, so a rounding of the input re-drew all their sample directions.
FRAME_POLE = np.array([0.5377, 0.2511, -0.8050]) / np.linalg.norm([0.5377, 0.2511, -0.8050])


def tangent_frames(normals: np.ndarray, seed: int = 0, keys: np.ndarray | None = None) -> np.ndarray:
    """(N, 3, 3) float64 orthonormal frames: rows tangent, bitangent, normal (= unit input normal;
    zero normals become +Y). The base tangent is normalize(FRAME_POLE x n) (continuous in n away
    from +-FRAME_POLE), turned about the normal by a per-point random angle from a hash of
    (seed, key): keys (N,) integers naming the points (pipeline/transfer/points.py sample_keys;
    None: 0..N-1), so nothing about it depends on the point's position or its neighbours.
    A local direction s maps to the world as s @ frame."""
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    ok = (ln[:, 0] > 1e-30) & np.all(np.isfinite(n), axis=1)
    n = np.where(ok[:, None], n / np.where(ln > 0, ln, 1.0), np.array([0.0, 1.0, 0.0]))
    t = np.cross(FRAME_POLE, n)
    lt = np.linalg.norm(t, axis=1, keepdims=True)
    at_pole = lt[:, 0] <= 1e-9
    if at_pole.any():  # n at the pole: any perpendicular will do
        alt = np.cross(np.array([0.0, 1.0, 0.0]), n[at_pole])
        t[at_pole] = alt
        lt[at_pole] = np.linalg.norm(alt, axis=1, keepdims=True)
    t = t / lt
    bt = np.cross(n, t)
    keys = np.arange(len(n), dtype=np.uint64) if keys is None else np.asarray(keys).astype(np.uint64)
    if keys.shape != (len(n),):
        raise ValueError(f"tangent_frames: {len(n)} normals but keys of shape {keys.shape}")
    ang = 2.0 * math.pi * _hash_u01(seed, keys)
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    t2 = c * t + s * bt
    b2 = -s * t + c * bt
    return np.stack([t2, b2, n], axis=1)


def world_directions(frames: np.ndarray, local: np.ndarray) -> np.ndarray:
    """frames (N, 3, 3), local (M, 3) -> (N, M, 3) world directions."""
    return np.einsum("mj,njk->nmk", local, frames)
