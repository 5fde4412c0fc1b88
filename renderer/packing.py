"""CPU side of the shader contract (see shaders/common.glsl): buffers and matrices as the
shaders read them, and frustum culling of instance spheres.

Shapes: transfer (V, S, K, C) -> (V*S*NL, 4) float32; per-instance light (N, 6*NL, 4) float32;
SH atlas levels (S*NL, H, W, 4) float32; NL = ceil(K*C / 4) vec4 per side; sun atlas levels
(S*2, H, W, 4), bounce atlas levels (S*K, H, W, 4); bounce (V*S*K, 4); relief atlas levels
(H, W, 4).
"""
from __future__ import annotations

import numpy as np

from pipeline.model import BOUNCE_COEFFS, SUN_CHANNELS

SUN_LAYERS = 3  # texture layers per side of the packed sun atlas (packed_sun_levels)
from pipeline.sh import sh_basis, sh_rotation
from renderer.sky_sh import Lighting


def packed_layers(channels: int, bands: int) -> int:
    """Number of vec4 per side for K*C coefficients."""
    return -(-channels * bands * bands // 4)


def instance_rotations(matrices: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation part of local->world matrices (N, 4, 4) (column scale removed)."""
    r = np.asarray(matrices, np.float64)[:, :3, :3]
    return r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)


def packed_light(lighting: Lighting, bands: int, channels: int, rotations: np.ndarray,
                 sun_mode: str = "transfer") -> np.ndarray:
    """(N, 6*NL, 4) float32 per-instance light vectors: sky R, G, B then sun R, G, B, each laid
    out like a transfer side (index k*C + c), in each instance's local frame."""
    c = bands * bands
    nl = packed_layers(channels, bands)
    rot = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
    n = len(rot)
    d = sh_rotation(rot, bands) if n else np.zeros((0, c, c))
    sky = np.einsum("ncd,kd->nkc", d, lighting.sky_for(bands))  # (N, 3, C)
    sun = np.zeros_like(sky)
    if lighting.has_sun:
        local = np.einsum("nji,j->ni", rot, lighting.sun_direction)  # R^T s
        sun = sh_basis(local, bands)[:, None, :] * lighting.sun_irradiance[None, :, None]
    out = np.zeros((n, 6, nl * 4), np.float32)
    for o in range(3):
        sl = slice(0, c) if channels == 1 else slice(o * c, (o + 1) * c)
        out[:, o, sl] = sky[:, o]
        out[:, 3 + o, sl] = sun[:, o]
    return out.reshape(n, 6 * nl, 4)


def packed_transfer(coeffs: np.ndarray) -> np.ndarray:
    """(V*S*NL, 4) float32 transfer (V, S, K, C) for the mesh storage buffer."""
    v, s, k, c = coeffs.shape
    nl = -(-k * c // 4)
    out = np.zeros((v, s, nl * 4), np.float32)
    out[:, :, : k * c] = coeffs.reshape(v, s, k * c)
    return out.reshape(-1, 4)


def packed_sh_levels(atlas_sh: list[list[np.ndarray]]) -> list[np.ndarray]:
    """Per mip level (S*NL, H, W, 4) float32 layers from Atlas.sh[side][level] (H, W, K*C):
    channel i of a side in its layer i // 4, component i % 4 (also Atlas.sun_visibility's)."""
    sides = len(atlas_sh)
    out = []
    for lv in range(len(atlas_sh[0])):
        h, w, kc = atlas_sh[0][lv].shape
        nl = -(-kc // 4)
        a = np.zeros((sides, h, w, nl * 4), np.float32)
        for s in range(sides):
            a[s, :, :, :kc] = atlas_sh[s][lv]
        out.append(a.reshape(sides, h, w, nl, 4).transpose(0, 3, 1, 2, 4).reshape(sides * nl, h, w, 4))
    return out


def packed_sun_levels(atlas_sun: list[list[np.ndarray]]) -> list[np.ndarray]:
    """Per mip level (S*SUN_LAYERS, H, W, 4) float32 layers from Atlas.sun[side][level] (H, W,
    SUN_CHANNELS): per side (normal xyz, E[xx]), (ratio rgb, E[yy]), (E[zz], E[xy], E[xz], E[yz])
    (the normals' second moment in model.SUN_MOMENTS order; renderer/shaders/billboard.frag)."""
    sides = len(atlas_sun)
    out = []
    for lv in range(len(atlas_sun[0])):
        h, w, _ = atlas_sun[0][lv].shape
        a = np.zeros((sides, SUN_LAYERS, h, w, 4), np.float32)
        for s in range(sides):
            x = atlas_sun[s][lv]
            a[s, 0] = np.concatenate([x[..., 0:3], x[..., 6:7]], -1)
            a[s, 1] = np.concatenate([x[..., 3:6], x[..., 7:8]], -1)
            a[s, 2] = x[..., 8:SUN_CHANNELS]
        out.append(a.reshape(sides * SUN_LAYERS, h, w, 4))
    return out


def packed_bounce_levels(atlas_bounce: list[list[np.ndarray]]) -> list[np.ndarray]:
    """Per mip level (S*K, H, W, 4) float32 layers from Atlas.bounce[side][level]
    (H, W, K*BOUNCE_COEFFS): one layer of BOUNCE_COEFFS coefficients per side and channel."""
    sides = len(atlas_bounce)
    out = []
    for lv in range(len(atlas_bounce[0])):
        h, w, kb = atlas_bounce[0][lv].shape
        k = kb // BOUNCE_COEFFS
        a = np.stack([atlas_bounce[s][lv].reshape(h, w, k, BOUNCE_COEFFS).transpose(2, 0, 1, 3)
                      for s in range(sides)])
        out.append(np.ascontiguousarray(a.reshape(sides * k, h, w, BOUNCE_COEFFS), np.float32))
    return out


def packed_bounce(bounce: np.ndarray | None, like: np.ndarray) -> np.ndarray:
    """(V*S*K, 4) float32 bounce part (V, S, K, BOUNCE_COEFFS) for the mesh storage buffer
    (row (v*S + s)*K + k); zeros shaped after the transfer ``like`` (V, S, K, C) when None."""
    if bounce is None:
        v, s, k, _ = like.shape
        return np.zeros((v * s * k, BOUNCE_COEFFS), np.float32)
    return np.ascontiguousarray(np.asarray(bounce, np.float32).reshape(-1, BOUNCE_COEFFS))


def packed_relief_levels(atlas_relief: list[np.ndarray]) -> list[np.ndarray]:
    """(H, W, 4) float32 levels of Atlas.relief (H, W, 2): front height, back height, 0, 0."""
    return [np.concatenate([lv, np.zeros(lv.shape[:2] + (2,), np.float32)], -1).astype(np.float32)
            for lv in atlas_relief]


def srgb_uint8(levels: list[np.ndarray]) -> list[np.ndarray]:
    return [np.clip(np.rint(np.asarray(l, np.float32) * 255), 0, 255).astype(np.uint8) for l in levels]


def frustum_visible(centres: np.ndarray, radii: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """(N,) bool: spheres touching the frustum (planes (6, 4) inward, normalised)."""
    if len(centres) == 0:
        return np.zeros(0, bool)
    dist = np.einsum("nj,kj->nk", centres, planes[:, :3]) + planes[:, 3]  # einsum: no BLAS threads
    return np.all(dist >= -radii[:, None], axis=1)


def mat_bytes(m: np.ndarray) -> bytes:
    """Column-major float32 bytes of a (4, 4) column-vector matrix for a GLSL mat4."""
    return np.ascontiguousarray(np.asarray(m, np.float32).T).tobytes()
