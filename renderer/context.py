"""The OpenGL context (headless EGL) and textures with explicit, uploaded mip levels.

moderngl cannot allocate a texture *array* with several mip levels, and allocating levels of a
2D texture through it means ``build_mipmaps`` (GPU-generated mips, which would mix coefficients
across empty texels and thin out alpha-tested leaves). So textures that carry baked mip chains
are created here through the GL itself (ctypes on the context moderngl made current):
``glTexStorage2D/3D`` with all levels, then ``glTexSubImage*`` level by level. No mip level is
ever generated on the GPU.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np

from pipeline.errors import PlantbakeError

GL_TEXTURE_2D = 0x0DE1
GL_TEXTURE_2D_ARRAY = 0x8C1A
GL_TEXTURE0 = 0x84C0
GL_RGBA = 0x1908
GL_UNSIGNED_BYTE = 0x1401
GL_FLOAT = 0x1406
GL_TEXTURE_MIN_FILTER = 0x2801
GL_TEXTURE_MAG_FILTER = 0x2800
GL_NEAREST = 0x2600
GL_LINEAR = 0x2601
GL_NEAREST_MIPMAP_NEAREST = 0x2700
GL_LINEAR_MIPMAP_LINEAR = 0x2703
GL_TEXTURE_WRAP_S = 0x2802
GL_TEXTURE_WRAP_T = 0x2803
GL_CLAMP_TO_EDGE = 0x812F
GL_TEXTURE_BASE_LEVEL = 0x813C
GL_TEXTURE_MAX_LEVEL = 0x813D
GL_UNPACK_ALIGNMENT = 0x0CF5
GL_UNPACK_ROW_LENGTH = 0x0CF2
GL_TEXTURE_MAX_ANISOTROPY = 0x84FE
GL_SRGB8_ALPHA8 = 0x8C43
GL_RGBA8 = 0x8058
GL_RGBA16F = 0x881A
GL_RGBA32F = 0x8814

_gl = None


def gl():
    """The process's libGL (functions resolve against the current context)."""
    global _gl
    if _gl is None:
        for name in ("libGL.so.1", "libOpenGL.so.0", "libGL.so"):
            try:
                _gl = ctypes.CDLL(name)
                break
            except OSError:
                continue
        else:
            raise RenderError("no libGL found")
    return _gl


class RenderError(PlantbakeError):
    """No usable OpenGL context, or a GPU resource could not be made."""


def create_context(backend: str | None = "egl"):
    """A moderngl context: headless EGL by default (Mesa llvmpipe here), GL >= 4.3 required."""
    import moderngl

    try:
        if backend is None:
            ctx = moderngl.create_context(require=430)
        else:
            ctx = moderngl.create_standalone_context(require=430, backend=backend)
    except Exception as exc:  # no EGL / driver
        raise RenderError(f"cannot create an OpenGL 4.3 context ({backend or 'window'}): {exc}") from None
    return ctx


def has_display() -> bool:
    """True when an X11/Wayland display is available for a window."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _levels_ok(levels: list[np.ndarray]) -> None:
    h, w = levels[0].shape[:2]
    for i, lv in enumerate(levels):
        eh, ew = max(1, h >> i), max(1, w >> i)
        if lv.shape[:2] != (eh, ew):
            raise RenderError(f"mip level {i} is {lv.shape[1]}x{lv.shape[0]}, expected {ew}x{eh}")


class MipTexture:
    """A GL_TEXTURE_2D or GL_TEXTURE_2D_ARRAY with every mip level uploaded from the CPU.

    levels: list over mip levels; each (H, W, 4) for 2D or (layers, H, W, 4) for an array,
    row 0 = the TOP row of the image (flipped on upload so that GL's v = 0 is the bottom).
    srgb: uint8 colour stored as SRGB8_ALPHA8 (filtered after decoding); otherwise float data is
    stored as RGBA16F (or RGBA32F with ``full_float``).
    """

    def __init__(self, levels: list[np.ndarray], array: bool, srgb: bool = False,
                 full_float: bool = False, filter_linear: bool = True):
        g = gl()
        self.target = GL_TEXTURE_2D_ARRAY if array else GL_TEXTURE_2D
        lv0 = levels[0]
        if array:
            _levels_ok([lv[0] for lv in levels])
            self.layers, h, w = lv0.shape[:3]
        else:
            _levels_ok(levels)
            self.layers = 1
            h, w = lv0.shape[:2]
        self.size = (w, h)
        self.levels = len(levels)
        tex = ctypes.c_uint(0)
        g.glGenTextures(1, ctypes.byref(tex))
        self.glo = tex.value
        g.glBindTexture(self.target, self.glo)
        ifmt = GL_SRGB8_ALPHA8 if srgb else (GL_RGBA32F if full_float else GL_RGBA16F)
        if array:
            g.glTexStorage3D(self.target, self.levels, ifmt, w, h, self.layers)
        else:
            g.glTexStorage2D(self.target, self.levels, ifmt, w, h)
        g.glPixelStorei(GL_UNPACK_ALIGNMENT, 1)
        g.glPixelStorei(GL_UNPACK_ROW_LENGTH, 0)
        for i, lv in enumerate(levels):
            if srgb:
                data = np.ascontiguousarray(np.flip(lv, axis=-3), np.uint8)
                typ = GL_UNSIGNED_BYTE
            else:
                data = np.ascontiguousarray(np.flip(lv, axis=-3), np.float32)
                typ = GL_FLOAT
            if data.shape[-1] != 4:
                raise RenderError("MipTexture wants 4 channels")
            ptr = data.ctypes.data_as(ctypes.c_void_p)
            if array:
                g.glTexSubImage3D(self.target, i, 0, 0, 0, data.shape[2], data.shape[1],
                                  self.layers, GL_RGBA, typ, ptr)
            else:
                g.glTexSubImage2D(self.target, i, 0, 0, data.shape[1], data.shape[0], GL_RGBA,
                                  typ, ptr)
        g.glTexParameteri(self.target, GL_TEXTURE_BASE_LEVEL, 0)
        g.glTexParameteri(self.target, GL_TEXTURE_MAX_LEVEL, self.levels - 1)
        if filter_linear:
            minf = GL_LINEAR_MIPMAP_LINEAR if self.levels > 1 else GL_LINEAR
            g.glTexParameteri(self.target, GL_TEXTURE_MIN_FILTER, minf)
            g.glTexParameteri(self.target, GL_TEXTURE_MAG_FILTER, GL_LINEAR)
        else:
            g.glTexParameteri(self.target, GL_TEXTURE_MIN_FILTER,
                              GL_NEAREST_MIPMAP_NEAREST if self.levels > 1 else GL_NEAREST)
            g.glTexParameteri(self.target, GL_TEXTURE_MAG_FILTER, GL_NEAREST)
        g.glTexParameteri(self.target, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE)
        g.glTexParameteri(self.target, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE)
        g.glBindTexture(self.target, 0)

    def use(self, unit: int) -> None:
        g = gl()
        g.glActiveTexture(GL_TEXTURE0 + unit)
        g.glBindTexture(self.target, self.glo)

    def release(self) -> None:
        if self.glo:
            tex = ctypes.c_uint(self.glo)
            gl().glDeleteTextures(1, ctypes.byref(tex))
            self.glo = 0


def box_mips(image: np.ndarray, min_size: int = 1) -> list[np.ndarray]:
    """Mip chain by 2x2 box filtering (odd sizes: the last row/column is repeated)."""
    out = [np.asarray(image, np.float32)]
    while max(out[-1].shape[:2]) > min_size:
        a = out[-1]
        h, w = a.shape[:2]
        if h % 2:
            a = np.concatenate([a, a[-1:]], 0)
        if w % 2:
            a = np.concatenate([a, a[:, -1:]], 1)
        a = 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])
        out.append(a[: max(1, h // 2), : max(1, w // 2)])
    return out
