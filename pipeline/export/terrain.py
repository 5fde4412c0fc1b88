"""Ground for forest scenes: a height field (flat, seeded fractal noise, or a grey image) as a
triangle grid, the exact height of that mesh at any point (so plants stand on the triangles the
renderer draws), and a density map (seeded noise or a grey image) for where plants grow.

Image convention (height and density): column 0 at x = -W/2 (west) to the last column at +W/2,
row 0 at z = -D/2 (north, the top of the picture) to the last row at +D/2; grey 0..1 (8 or 16
bit, colour images are averaged). Heights: relief x grey (metres above y = 0); noise heights span
[0, relief]. The grid: (R+1) x (R+1) vertices over the area plus the margin, each quad split
along its (i, j)-(i+1, j+1) diagonal, the split the renderer's fan triangulation makes.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, SettingsError

GRID = 96             # quads per side of a noise or flat height field
MAX_GRID = 512        # an image's resolution is used up to this many quads per side
NOISE_OCTAVES = 5


def fractal_noise(shape: tuple[int, int], seed: int, octaves: int = NOISE_OCTAVES,
                  base_cells: int = 2) -> np.ndarray:
    """(H, W) value noise in [0, 1]: octaves of smoothstep-interpolated random lattices, each
    twice as fine and half as strong as the one before."""
    rng = np.random.default_rng([seed, 7])
    h, w = shape
    out = np.zeros(shape)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        cells = base_cells * 2 ** k
        lat = rng.uniform(0, 1, (cells + 1, cells + 1))
        y = np.linspace(0, cells, h, endpoint=True)
        x = np.linspace(0, cells, w, endpoint=True)
        iy, ix = np.minimum(y.astype(int), cells - 1), np.minimum(x.astype(int), cells - 1)
        fy, fx = y - iy, x - ix
        sy, sx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
        a = lat[iy][:, ix] * (1 - sx) + lat[iy][:, ix + 1] * sx
        b = lat[iy + 1][:, ix] * (1 - sx) + lat[iy + 1][:, ix + 1] * sx
        out += amp * (a * (1 - sy[:, None]) + b * sy[:, None])
        total += amp
        amp *= 0.5
    out /= total
    return (out - out.min()) / max(out.max() - out.min(), 1e-12)


def read_grey(path: str | Path, what: str) -> np.ndarray:
    """(H, W) float in [0, 1] from an image file (row 0 = top = north)."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} image not found", p)
    try:
        with Image.open(p) as im:
            a = np.asarray(im)
    except (UnidentifiedImageError, OSError) as exc:
        raise InputError(f"{what} image is not readable ({str(exc)[:120]})", p) from None
    a = a.astype(np.float64)
    if a.ndim == 3:
        a = a[..., :3].mean(-1) if a.shape[2] >= 3 else a[..., 0]
    if a.ndim != 2 or min(a.shape) < 2:
        raise InputError(f"{what} image must be at least 2x2 pixels", p)
    top = 65535.0 if a.max() > 255 else 255.0
    return np.clip(a / top, 0.0, 1.0)


def _sample(img: np.ndarray, xz: np.ndarray, half: tuple[float, float]) -> np.ndarray:
    """Bilinear sample of an image spanning [-hx, hx] x [-hz, hz] at points (N, 2)."""
    h, w = img.shape
    u = np.clip((xz[:, 0] + half[0]) / (2 * half[0]) * (w - 1), 0, w - 1)
    v = np.clip((xz[:, 1] + half[1]) / (2 * half[1]) * (h - 1), 0, h - 1)
    i, j = np.minimum(u.astype(int), w - 2), np.minimum(v.astype(int), h - 2)
    fu, fv = u - i, v - j
    top = img[j, i] * (1 - fu) + img[j, i + 1] * fu
    bot = img[j + 1, i] * (1 - fu) + img[j + 1, i + 1] * fu
    return top * (1 - fv) + bot * fv


@dataclass
class HeightField:
    """heights (R+1, R+1) metres at x_k = -hx + 2 hx k / R (columns), z_j likewise (rows)."""

    heights: np.ndarray
    half: tuple[float, float]

    @property
    def quads(self) -> int:
        return self.heights.shape[0] - 1

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (V, 3) float32, quads (Q, 4) int: a, d, c, b counter-clockwise from +Y)."""
        r = self.quads
        xs = np.linspace(-self.half[0], self.half[0], r + 1)
        zs = np.linspace(-self.half[1], self.half[1], r + 1)
        gx, gz = np.meshgrid(xs, zs)
        pts = np.stack([gx, self.heights, gz], -1).reshape(-1, 3).astype(np.float32)
        j, i = np.mgrid[0:r, 0:r]
        a = j * (r + 1) + i
        quads = np.stack([a, a + r + 1, a + r + 2, a + 1], -1).reshape(-1, 4)
        return pts, quads

    def height_at(self, xz: np.ndarray) -> np.ndarray:
        """(N,) height of the triangle mesh at points (N, 2) (exact on its triangles)."""
        r = self.quads
        h = self.heights
        u = np.clip((xz[:, 0] + self.half[0]) / (2 * self.half[0]) * r, 0, r)
        v = np.clip((xz[:, 1] + self.half[1]) / (2 * self.half[1]) * r, 0, r)
        i, j = np.minimum(u.astype(int), r - 1), np.minimum(v.astype(int), r - 1)
        fu, fv = u - i, v - j
        ha, hb, hc, hd = h[j, i], h[j, i + 1], h[j + 1, i + 1], h[j + 1, i]
        lower = ha + fu * (hb - ha) + fv * (hc - hb)   # triangle a b c (fu >= fv)
        upper = ha + fv * (hd - ha) + fu * (hc - hd)   # triangle a c d
        return np.where(fu >= fv, lower, upper)


def height_field(spec: str | None, relief: float, half: tuple[float, float], seed: int) -> HeightField:
    """'flat' / None, 'noise' (seeded fractal noise over [0, relief]) or an image path."""
    if not (np.isfinite(relief) and 0 <= relief <= 1e4):
        raise SettingsError(f"relief must be in 0..10000 metres, got {relief}")
    if spec in (None, "", "flat"):
        return HeightField(np.zeros((2, 2)), half)
    if spec == "noise":
        return HeightField(relief * fractal_noise((GRID + 1, GRID + 1), seed), half)
    img = read_grey(spec, "terrain")
    n = min(max(img.shape) - 1, MAX_GRID)
    g = np.linspace(-1, 1, n + 1)
    gx, gz = np.meshgrid(g * half[0], g * half[1])
    grid = _sample(img, np.stack([gx.ravel(), gz.ravel()], 1), half).reshape(n + 1, n + 1)
    return HeightField(relief * grid, half)


def density_map(spec: str | None, half: tuple[float, float], seed: int):
    """None (uniform), 'noise' (seeded clumps) or a grey image: a function (N, 2) -> (N,) in
    [0, 1], the probability that a candidate position keeps its plant."""
    if spec in (None, "", "uniform"):
        return None
    if spec == "noise":
        img = fractal_noise((129, 129), seed + 101, octaves=5, base_cells=2)
        img = np.clip((img - 0.25) / 0.45, 0.0, 1.0)  # clearings and thickets
    else:
        img = read_grey(spec, "density")
    if img.max() <= 0:
        raise SettingsError("the density map is zero everywhere: no plant could grow")
    return lambda xz: _sample(img, xz, half)
