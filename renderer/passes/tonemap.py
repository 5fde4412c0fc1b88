"""Tone mapping: exposure and the ACES (or clamp) curve from the linear HDR target into the
8-bit sRGB target, and the read-back of both."""
from __future__ import annotations

import moderngl
import numpy as np


def tonemap_pass(r, targets: dict, exposure: float, curve: str) -> None:
    r.ctx.disable(moderngl.DEPTH_TEST)
    targets["ldr"].use()
    targets["hdr"].use(5)
    r.set_uniform(r.p_tonemap, "u_hdr", 5)
    r.set_uniform(r.p_tonemap, "u_exposure", float(exposure))
    r.set_uniform(r.p_tonemap, "u_curve", 0 if curve == "aces" else 1)
    r.vao_tone.render(moderngl.TRIANGLES, vertices=3)


def read_back(targets: dict, w: int, h: int, linear: bool = True):
    """(image (H, W, 4) uint8, linear (H, W, 4) float32 or None), row 0 = top."""
    img = np.frombuffer(targets["ldr"].read(components=4), np.uint8).reshape(h, w, 4)[::-1].copy()
    lin = np.frombuffer(targets["hdr"].read(), np.float32).reshape(h, w, 4)[::-1].copy() if linear else None
    return img, lin
