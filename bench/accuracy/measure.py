"""Measurement helpers: peak memory and seconds of a call, folder size, transfer error
(relative RMS, bands beyond a setting counted as error), surface points and interpolation."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np



class PeakMeter:
    """Peak RSS (MB) while a block runs: VmHWM after a clear_refs reset (as pipeline.job)."""

    def __init__(self) -> None:
        self.resettable = True

    def reset(self) -> None:
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
        except OSError:
            self.resettable = False

    @staticmethod
    def peak_mb() -> float:
        try:
            with open("/proc/self/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        return float(line.split()[1]) / 1024.0
        except OSError:
            pass
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(meter: PeakMeter, fn, *args, **kwargs):
    """(result, seconds, peak MB) of fn(*args, **kwargs)."""
    meter.reset()
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0, meter.peak_mb()


def folder_bytes(path: Path) -> int:
    return int(sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file()))


def _pad(coeffs: np.ndarray, sides: int, channels: int, c: int) -> np.ndarray:
    """(V, S, K, C) -> (V, sides, channels, c): one side serves both, one channel all three,
    missing bands are zero (what a renderer reconstructs from this transfer)."""
    x = np.asarray(coeffs, np.float64)
    if x.shape[1] < sides:
        x = np.repeat(x[:, :1], sides, axis=1)
    if x.shape[2] < channels:
        x = np.repeat(x[:, :, :1], channels, axis=2)
    out = np.zeros(x.shape[:3] + (c,))
    k = min(c, x.shape[3])
    out[..., :k] = x[..., :k]
    return out


def relative_rms(coeffs: np.ndarray, reference: np.ndarray, rows: np.ndarray | None = None,
                 kept_bands: bool = True) -> float:
    """sqrt(sum |T - R|^2 / sum |R|^2) over rows (vertices or points), sides, channels and SH
    coefficients, T padded to R's shape (``_pad``). kept_bands: only the coefficients T has (the
    error a sky of T's bands can see); else all of R's, the missing bands counting as error
    (Parseval: the L2 error of the transfer function over the sphere)."""
    r = np.asarray(reference, np.float64)
    t = _pad(coeffs, r.shape[1], r.shape[2], r.shape[3])
    if kept_bands:
        c = min(np.asarray(coeffs).shape[-1], r.shape[-1])
        t, r = t[..., :c], r[..., :c]
    if rows is not None:
        t, r = t[rows], r[rows]
    den = float(np.sum(r * r))
    return float(math.sqrt(float(np.sum((t - r) ** 2)) / den)) if den > 0 else float("nan")


def surface_points(plant, n: int, seed: int = 0):
    """n random points on the leaf faces (all faces when there are none), area-weighted:
    (points (n,3), face normals (n,3), faces (n,), barycentrics (n,3))."""
    rng = np.random.default_rng(seed)
    area = plant.face_areas()
    leaf = plant.is_leaf_face()
    w = area * (leaf if leaf.any() else 1.0)
    f = rng.choice(plant.n_faces, size=n, p=w / w.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    bary = np.stack([1 - u - v, u, v], axis=1)
    corners = plant.positions[plant.faces[f]]
    pts = np.einsum("nk,nkd->nd", bary, corners)
    return pts, plant.face_normals()[f], f.astype(np.int64), bary


def interpolate_at(coeffs: np.ndarray, plant, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Per-vertex transfer interpolated at points (the bake's per-vertex way): (N, S, K, C)."""
    c = np.asarray(coeffs, np.float64)[plant.faces[faces]]  # (N, 3, S, K, C)
    return np.einsum("nk,nk...->n...", bary, c)
