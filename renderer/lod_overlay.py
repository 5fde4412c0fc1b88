"""A picture of which level of detail draws each pixel: the frame, its plants tinted by level
(original green, billboards blue, coarse orange, far red), band pixels mixing both tints as the
dither mixes the levels. Made from one render per level (main pass restricted to that level,
``RenderSettings.only_level``, transparent background), the coverage of each giving its tint."""
from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.color import LUMA

TINTS = np.array([[0.2, 0.85, 0.25], [0.2, 0.45, 1.0], [1.0, 0.6, 0.1], [0.95, 0.15, 0.15]])
TINT_STRENGTH = 0.6


def lod_overlay(renderer, scene, lighting, camera, settings, levels: int) -> np.ndarray:
    """(H, W, 3) uint8: the frame of ``settings`` with plants tinted by their level."""
    base = renderer.render(scene, lighting, camera, dataclasses.replace(settings, read_linear=False)).image
    img = base[..., :3].astype(np.float64) / 255
    tint, cover = np.zeros_like(img), np.zeros(img.shape[:2])
    for k in range(levels):
        st = dataclasses.replace(settings, only_level=k, background=False, read_linear=False)
        a = renderer.render(scene, lighting, camera, st).image[..., 3].astype(np.float64) / 255
        tint += a[..., None] * TINTS[min(k, len(TINTS) - 1)]
        cover += a
    m = np.clip(cover, 0, 1)[..., None] * TINT_STRENGTH
    lum = img @ LUMA
    shaded = tint / np.maximum(cover, 1e-6)[..., None] * (0.35 + 0.65 * lum[..., None] / max(lum.max(), 1e-6))
    out = img * (1 - m) + np.clip(shaded, 0, 1) * m
    return np.clip(np.rint(out * 255), 0, 255).astype(np.uint8)
