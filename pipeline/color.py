"""Colour transforms: the sRGB transfer function (IEC 61966-2-1) and the Rec. 709 luminance
weights, the one copy of each in the project.

Textures are stored sRGB-encoded (8-bit or float), everything lit or filtered is linear. The
renderer's tone-mapping shader (renderer/shaders/tonemap.frag) repeats ``linear_to_srgb`` in GLSL,
where Python cannot reach; OpenGL's GL_SRGB8_ALPHA8 textures decode on sampling.
"""
from __future__ import annotations

import numpy as np

# relative luminance of linear Rec. 709 / sRGB primaries (ITU-R BT.709): Y = LUMA . rgb
LUMA = np.array([0.2126, 0.7152, 0.0722])

# piecewise sRGB curve: linear segment below the knee, gamma 2.4 power segment above
_KNEE_ENCODED = 0.04045
_KNEE_LINEAR = 0.0031308
_SLOPE = 12.92
_A = 0.055
_GAMMA = 2.4


def _float_dtype(a: np.ndarray):
    return np.float64 if a.dtype == np.float64 else np.float32


def srgb_to_linear(x) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear [0, 1]; any shape. float64 input stays float64,
    anything else comes back float32. Values are clipped to [0, 1] first."""
    a = np.asarray(x)
    dt = _float_dtype(a)
    a = np.clip(a.astype(dt), 0.0, 1.0)
    return np.where(a <= _KNEE_ENCODED, a / _SLOPE, ((a + _A) / (1 + _A)) ** _GAMMA).astype(dt)


def linear_to_srgb(x) -> np.ndarray:
    """Linear values -> sRGB-encoded [0, 1]; any shape, clipped to [0, 1]; dtype as
    ``srgb_to_linear``."""
    a = np.asarray(x)
    dt = _float_dtype(a)
    a = np.clip(a.astype(dt), dt(0.0), dt(1.0))
    out = np.power(a, dt(1 / _GAMMA)) * dt(1 + _A) - dt(_A)
    low = a <= dt(_KNEE_LINEAR)
    out[low] = a[low] * dt(_SLOPE)
    return out


# 8-bit sRGB code value -> linear, (256,) float64 and float32 lookup tables
SRGB_TO_LINEAR_LUT64 = srgb_to_linear(np.arange(256) / 255.0)
SRGB_TO_LINEAR_LUT = SRGB_TO_LINEAR_LUT64.astype(np.float32)
