"""The transfer backend protocol (cf. trimesh's ray/parent.py): what pipeline/transfer/stage.py hands a
ray engine and what it gets back.

A backend is built for one scene (``OpenCLBackend(scene, settings)``,
``EmbreeBackend(scene, settings)``) and owns everything it derives from it: the BVH, the device
buffers, the Embree scene. The estimator hands it ``PointBatch`` es and reads ``DirectResult`` /
``BounceResult`` objects, timings included. Explicit rays (``occluded``, ``closest``) serve the
benchmarks and the oracle comparison. Every backend follows the ray rules of pipeline/transfer/rays.py.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class RaySets:
    """The local sample sets (cosine-weighted about +Z): ``full`` (N, 3) for points casting one
    hemisphere, ``half`` (N // 2, 3) for points casting both (+n and, negated, -n)."""

    full: np.ndarray
    half: np.ndarray

    def per_hemisphere(self, flags: np.ndarray) -> np.ndarray:
        """(P,) rays per cast hemisphere for the points' flags (bit 0 +n, bit 1 -n)."""
        return np.where((flags & 3) == 3, len(self.half), len(self.full))

    def rays(self, flags: np.ndarray) -> int:
        both = (flags & 3) == 3
        return int(both.sum()) * 2 * len(self.half) + int((~both).sum()) * len(self.full)


@dataclass
class PointBatch:
    """The sample points of one pass, local frame, float32 where the kernels read them.

    origin_front / origin_back (P, 3): ray origins about +n / -n (pipeline/transfer/rays.py offset_origins);
    frames (P, 3, 3) rows tangent, bitangent, normal; flags (P,) int32 bit 0 cast +n, bit 1 cast
    -n; skip (P, 4) int32 the source exclusion rule of the point's rays (pipeline/transfer/rays.py); order (P,)
    launch order (Morton); sets the local sample directions."""

    origin_front: np.ndarray
    origin_back: np.ndarray
    frames: np.ndarray
    flags: np.ndarray
    skip: np.ndarray
    order: np.ndarray
    sets: RaySets

    def __len__(self) -> int:
        return len(self.flags)

    def hemisphere(self, idx: np.ndarray, hemi: int, local: np.ndarray):
        """Rays of points ``idx`` about +n (hemi 0) or -n (hemi 1) for local directions (N, 3):
        origins (n, 3), directions (n, N, 3) float32 (``sample_directions``)."""
        f32 = self.frames[idx].astype(np.float32)
        d = sample_directions(f32, np.asarray(local, np.float32))
        if hemi:
            return self.origin_back[idx], -d
        return self.origin_front[idx], d

    def groups(self, idx: np.ndarray):
        """(hemisphere, points, local set) of a chunk of points: one-sided points use the full
        set, points casting both hemispheres the half set (kernels/transfer.cl sample_range)."""
        both = (self.flags[idx] & 3) == 3
        for hemi in (0, 1):
            on = (self.flags[idx] & (1 << hemi)) != 0
            for sel, dirs in ((idx[on & ~both], self.sets.full), (idx[on & both], self.sets.half)):
                if len(sel):
                    yield hemi, sel, dirs


def sample_directions(frames32: np.ndarray, local32: np.ndarray) -> np.ndarray:
    """float32 world directions bit for bit as kernels/transfer.cl sample_dir forms them (each
    operation rounded once, left to right; division by the sqrt): (P,3,3),(N,3) -> (P,N,3) unit."""
    f = np.asarray(frames32, np.float32)
    s = np.asarray(local32, np.float32)
    d = s[None, :, 0:1] * f[:, None, 0] + s[None, :, 1:2] * f[:, None, 1]
    d = d + s[None, :, 2:3] * f[:, None, 2]
    l2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    l2 = l2 + d[..., 2] * d[..., 2]
    return (d / np.sqrt(l2)[..., None]).astype(np.float32)


@dataclass
class DirectResult:
    """a, b (P, C) float64 projections of the visibility about +n and -n; vis (P, 2) rays that
    escaped per hemisphere; seconds_kernel: time spent tracing."""

    a: np.ndarray
    b: np.ndarray
    vis: np.ndarray
    seconds_kernel: float


@dataclass
class BounceResult:
    """ia, ib (P, K, C) float64: one interreflection gather about +n and -n; seconds_kernel."""

    ia: np.ndarray
    ib: np.ndarray
    seconds_kernel: float


class TransferBackend(Protocol):
    """A ray engine for the transfer, built for one scene (it owns its caches)."""

    name: str
    build_seconds: float  # acceleration structure build (BVH, Embree scene)

    def device(self) -> str: ...

    def direct(self, batch: PointBatch) -> DirectResult: ...

    def bounce(self, batch: PointBatch, prev: np.ndarray, channels: int) -> BounceResult:
        """One gather from ``prev`` (V, 2, K, C) vertex transfer."""
        ...

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, skip: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool for explicit local rays (N, 3); skip (N, 4) or None."""
        ...

    def closest(self, origins: np.ndarray, dirs: np.ndarray, skip: np.ndarray | None = None):
        """Closest opaque hits: face (N,) int (-1 none), t, u, v (N,) float32."""
        ...


def backend_alpha_test(scene, alpha_test: bool | None) -> bool:
    """Whether a backend tests alpha: ``None`` follows the scene (any alpha-tested material), and
    an explicit True still needs an alpha-tested material to test against."""
    return scene.any_alpha if alpha_test is None else bool(alpha_test) and scene.any_alpha


def no_skip(n: int) -> np.ndarray:
    """(n, 4) int32 of -1: rays that ignore nothing (pipeline/transfer/rays.py source exclusion)."""
    return np.full((n, 4), -1, np.int32)


def gather_hits(scene, prev: np.ndarray, face: np.ndarray, u: np.ndarray, v: np.ndarray,
                dirs: np.ndarray, albedo: np.ndarray) -> np.ndarray:
    """Interreflection gather of hits (face (R,) -1 none, u, v, directions (R, 3)): albedo (M, K)
    times ``prev`` (V, 2, K, C) of the side seen, barycentric over the face -> (R, K, C)."""
    out = np.zeros((len(face), prev.shape[2], prev.shape[3]))
    hit = face >= 0
    fh = face[hit]
    ng = scene.face_normal[fh]
    side = (np.sum(ng * dirs[hit], axis=1) >= 0).astype(np.int64)
    ok = (side == 0) | scene.face_back[fh]
    w = np.stack([1 - u[hit] - v[hit], u[hit], v[hit]], axis=1).astype(np.float64)
    faces = np.asarray(scene.plant.faces, np.int64)
    vals = np.einsum("rk,rkqc->rqc", w, prev[faces[fh], side[:, None].repeat(3, 1)])
    fmat = np.asarray(scene.plant.face_material, np.int64)
    vals *= albedo[fmat[fh]][:, :, None] * ok[:, None, None]
    out[hit] = vals
    return out
