"""Tone mapping: exposure and the ACES (or clamp) curve from the linear HDR target into the
8-bit sRGB target, and the read-back of both. A multisampled target is tone-mapped from its
samples directly (their mean, what a resolve makes); it is resolved into the linear HDR texture
only when the linear image is read back (``resolve``)."""
from __future__ import annotations

import moderngl
import numpy as np


def tonemap_pass(r, targets: dict, exposure: float, curve: str, samples: int = 0,
                 resolve: bool = True) -> None:
    """Tone-map the frame into ``targets["ldr"]``; ``samples`` > 1: from the multisampled
    colour ``targets["ms_color"]``, also resolved into ``targets["hdr"]`` when ``resolve``."""
    r.ctx.disable(moderngl.DEPTH_TEST)
    if samples > 1 and resolve:
        r.ctx.copy_framebuffer(targets["resolved"], targets["ms"])
    targets["ldr"].use()
    if samples > 1:
        targets["ms_color"].use(6)
    else:
        targets["hdr"].use(5)
    r.set_uniform(r.p_tonemap, "u_hdr", 5)
    r.set_uniform(r.p_tonemap, "u_hdr_ms", 6)
    r.set_uniform(r.p_tonemap, "u_samples", int(samples) if samples > 1 else 0)
    r.set_uniform(r.p_tonemap, "u_exposure", float(exposure))
    r.set_uniform(r.p_tonemap, "u_curve", 0 if curve == "aces" else 1)
    r.vao_tone.render(moderngl.TRIANGLES, vertices=3)


def read_back(targets: dict, w: int, h: int, linear: bool = True):
    """(image (H, W, 4) uint8, linear (H, W, 4) float32 or None), row 0 = top."""
    img = np.frombuffer(targets["ldr"].read(components=4), np.uint8).reshape(h, w, 4)[::-1].copy()
    lin = np.frombuffer(targets["hdr"].read(), np.float32).reshape(h, w, 4)[::-1].copy() if linear else None
    return img, lin
