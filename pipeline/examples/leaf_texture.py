"""Leaf, needle and grass-blade textures drawn by the example generator.

Each function returns (H, W, 4) uint8 straight-alpha RGBA, row 0 = top of the image (v = 1),
with a real alpha mask (0 outside the shape, 255 inside, anti-aliased edge). Colour outside the
shape is the shape's mean colour, so filtering never pulls dark fringes in. Deterministic for a
seed. Texture coordinates of the cards: u across (0..1), v along the leaf from stem (v = 0,
bottom row) to tip (v = 1, top row).
"""
from __future__ import annotations

import numpy as np


def _grid(width: int, height: int):
    """x in [-1, 1] across, y in [0, 1] from the bottom row up (texel centres)."""
    x = (np.arange(width) + 0.5) / width * 2.0 - 1.0
    y = 1.0 - (np.arange(height) + 0.5) / height
    return np.meshgrid(x, y)


def _segment_distance(px, py, a, b):
    """Distance of grid points to segments a->b; a, b (N, 2). Returns (N, H, W) min over N? no:
    returns (H, W) minimum distance over the segments."""
    best = np.full(px.shape, np.inf)
    for (ax, ay), (bx, by) in zip(a, b):
        dx, dy = bx - ax, by - ay
        t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.hypot(px - ax - t * dx, py - ay - t * dy))
    return best


def _finish(rgb: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    alpha = np.clip(alpha, 0.0, 1.0)
    inside = alpha > 0.5
    mean = rgb[inside].mean(axis=0) if inside.any() else rgb.reshape(-1, 3).mean(axis=0)
    rgb = np.where(alpha[..., None] > 0.0, rgb, mean)
    out = np.empty(alpha.shape + (4,), np.uint8)
    out[..., :3] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out[..., 3] = np.clip(alpha * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return out


def broad_leaf(seed: int = 0, size: int = 256, roundness: float = 0.45,
               color=(0.22, 0.45, 0.12)) -> np.ndarray:
    """An ovate leaf with petiole, midrib and side veins."""
    rng = np.random.default_rng(seed)
    x, y = _grid(size, size)
    px = 2.0 / size  # one texel in x units
    stem = 0.12
    t = np.clip((y - stem) / (1.0 - stem), 0.0, 1.0)
    half = roundness * np.sin(np.pi * t) ** 0.75 * (1.0 - 0.25 * t)
    half = np.where((y > stem) & (y < 1.0), half, 0.0)
    blade = (half - np.abs(x)) / px + 0.5
    petiole = (0.015 - np.abs(x)) / px + 0.5
    petiole = np.where(y <= stem + 0.02, petiole, -1.0)
    alpha = np.clip(np.maximum(blade, petiole), 0.0, 1.0)

    base = np.array(color) * rng.uniform(0.9, 1.1, 3)
    shade = 0.85 + 0.25 * t[..., None] + 0.05 * rng.standard_normal(x.shape)[..., None] * 0.3
    rgb = base * shade
    # veins: midrib and side veins running outwards and up at ~45 degrees
    midrib = np.exp(-(x / 0.012) ** 2)
    phase = (y - stem - 0.6 * np.abs(x)) * 9.0
    veins = np.exp(-((phase - np.round(phase)) / 0.08) ** 2) * (np.abs(x) < half * 0.9)
    light = np.clip(0.6 * midrib + 0.25 * veins, 0.0, 1.0)[..., None]
    rgb = rgb * (1.0 - light) + np.array([0.55, 0.70, 0.35]) * light
    rgb = np.where((y <= stem + 0.02)[..., None] & (petiole > 0)[..., None], np.array([0.35, 0.40, 0.15]), rgb)
    return _finish(rgb, alpha)


def needle_spray(seed: int = 0, size: int = 256, color=(0.10, 0.28, 0.12)) -> np.ndarray:
    """A twig along v with needles to both sides (a conifer needle card)."""
    rng = np.random.default_rng(seed)
    x, y = _grid(size, size)
    px = 2.0 / size
    n = 22
    s = np.linspace(0.05, 0.95, n)
    a, b = [], []
    for side in (-1.0, 1.0):
        ang = np.radians(rng.uniform(35, 55, n))
        ln = 0.85 * np.clip(1.0 - np.abs(s - 0.45) * 0.9, 0.3, 1.0) * rng.uniform(0.85, 1.0, n)
        for si, ai, li in zip(s, ang, ln):
            a.append((0.0, si))
            b.append((side * li * np.sin(ai), min(si + li * np.cos(ai) * 0.5, 1.0)))
    needles = _segment_distance(x, y, np.array(a), np.array(b))
    twig = _segment_distance(x, y, np.array([(0.0, 0.0)]), np.array([(0.0, 0.97)]))
    alpha = np.clip(np.maximum((0.018 - needles) / px + 0.5, (0.025 - twig) / px + 0.5), 0.0, 1.0)
    base = np.array(color) * rng.uniform(0.9, 1.1, 3)
    rgb = base * (0.8 + 0.4 * y[..., None])
    rgb = np.where((twig < 0.025)[..., None], np.array([0.30, 0.20, 0.10]), rgb)
    return _finish(rgb, alpha)


def grass_blade(seed: int = 0, size: int = 128, color=(0.25, 0.50, 0.12)) -> np.ndarray:
    """A blade tapering to a point at the tip (v = 1)."""
    rng = np.random.default_rng(seed)
    x, y = _grid(size, size)
    px = 2.0 / size
    half = 0.9 * (1.0 - y) ** 0.8
    alpha = np.clip((half - np.abs(x)) / px + 0.5, 0.0, 1.0)
    base = np.array(color) * rng.uniform(0.9, 1.1, 3)
    rgb = base * (0.6 + 0.6 * y[..., None]) * (1.0 - 0.15 * np.exp(-(x / 0.08) ** 2))[..., None]
    return _finish(rgb, alpha)
