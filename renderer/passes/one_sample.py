"""Small plants at one sample per pixel inside a multisampled frame.

llvmpipe rasterises into a multisampled target ~10x slower per small triangle than into a
single-sample one (the bench's 100k-instance forest: its far level of 1.09 M triangles takes
6.1 s of CPU at MSAA 4x or 2x, 0.6 s at one sample; docs/benchmarks.md), and a plant a few
dozen pixels across gains little from four coverage samples: its cards' coverage is already a
hashed fraction per pixel (shaders/alpha.glsl), unbiased at one sample. So instances whose
projected size is below ``RenderSettings.msaa_pixels`` are drawn first into the single-sample
target (colour + depth texture), that target is copied into every sample of the multisampled
one (``splat_into``), and the rest of the frame is drawn at the MSAA rate over it, depth-tested
against the copy. Level-of-detail cross-fades stay complementary across the split: their dither
masks are per pixel (shaders/lod.glsl).
"""
from __future__ import annotations

import moderngl
import numpy as np

from renderer import lod as lodsel


def one_sample_instances(centres: np.ndarray, radii: np.ndarray, eye, fov_deg: float, height: int,
                         pixels: float) -> np.ndarray:
    """(N,) bool: instances (bounding spheres: centres (N, 3) m, radii (N,) m) whose projected
    diameter (renderer.lod.projected_pixels, image ``height`` px) is below ``pixels``."""
    if pixels <= 0 or len(radii) == 0:
        return np.zeros(len(radii), bool)
    return lodsel.projected_pixels(centres, radii, np.asarray(eye, np.float64), fov_deg, height) < pixels


def splat_into(r, targets: dict) -> None:
    """Write the single-sample target's colour and depth (``targets["hdr"]``,
    ``targets["depth"]``) into every sample of the bound multisampled target where that target
    covered anything."""
    c = r.ctx
    c.enable(moderngl.DEPTH_TEST)
    c.depth_func = "1"  # always: the copy's depth is written as it is
    targets["hdr"].use(5)
    targets["depth"].use(6)
    r.set_uniform(r.p_splat, "u_hdr", 5)
    r.set_uniform(r.p_splat, "u_depth", 6)
    r.vao_splat.render(moderngl.TRIANGLES, vertices=3)
    c.depth_func = "<"
