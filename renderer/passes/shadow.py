"""The sun shadow map: an orthographic depth map of the plant instances, alpha tested, each
instance at the level(s) of detail the main pass draws it with (cross-fade masks included, so
the shadow fades with the plant). Each texel also holds the id of its nearest caster (the
caster-id base of its prototype + the instance's index), so that a receiver leaves its own plant
out: the plant's self-shadowing is in its transfer already, and counting it again here attenuated
direct sun inside a crown twice (docs/renderer.md). Casters whose shadow cannot reach the view
are not drawn (shadow_reaches_view): the map over everything seen is the same as with every
caster."""
from __future__ import annotations

from dataclasses import dataclass

import moderngl
import numpy as np

from renderer.camera import look_at, orthographic
from renderer.gpu import ATLAS_MASK_CUT, RELIEF_MAX_STEPS
from renderer.packing import mat_bytes


@dataclass
class ShadowMap:
    """texture: RG32F (depth of the nearest caster, its id); lightvp: (4, 4) light view-projection; texel: world
    size of a texel (m); depth_range: far - near of the light frustum (m)."""

    texture: object
    lightvp: np.ndarray
    texel: float = 1.0
    depth_range: float = 1.0


def light_matrix(scene, sun_dir: np.ndarray, size: int):
    """Orthographic light view-projection fitting every plant instance (casters) and the
    ground (receivers); returns (matrix, world size of a shadow texel, depth range)."""
    s = np.asarray(sun_dir, np.float64)
    s = s / np.linalg.norm(s)
    cs, rs = [], []
    for i in range(len(scene.prototypes)):
        if len(scene.instances[i]):
            c, r = scene.instance_spheres(i)
            cs.append(c)
            rs.append(r)
    cs = np.concatenate(cs) if cs else np.zeros((1, 3))
    rs = np.concatenate(rs) if rs else np.ones(1)
    centre = 0.5 * ((cs - rs[:, None]).min(0) + (cs + rs[:, None]).max(0))
    extent = float(np.max(np.linalg.norm(cs - centre, axis=1) + rs))
    view = look_at(centre + s * extent * 2.0, centre)
    lc = np.einsum("nj,kj->nk", cs, view[:3, :3]) + view[:3, 3]
    lo = (lc[:, :2] - rs[:, None]).min(0)
    hi = (lc[:, :2] + rs[:, None]).max(0)
    znear = max(float((-lc[:, 2] - rs).min()) - 0.01 * extent, 1e-3)
    zfar = float((-lc[:, 2] + rs).max())
    b = scene.bounds()
    corners = np.array([[b[i][0], b[j][1], b[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    zfar = max(zfar, float((-(corners @ view[:3, :3].T + view[:3, 3])[:, 2]).max())) + 0.01 * extent
    proj = orthographic(lo[0], hi[0], lo[1], hi[1], znear, zfar)
    texel = float(max(hi - lo)) / size
    return proj @ view, texel, zfar - znear


# A visible point reads the map up to this many texels away from its own light-space position:
# the normal offset (1.5 texel x (0.5 + slope) <= 2.25) and the 4x4 texels its filter reads
# (centres within 2 texels per axis, 2.83 diagonally; shaders/common.glsl); rounded up.
LOOKUP_TEXELS = 6.0


def shadow_reaches_view(centres: np.ndarray, radii: np.ndarray, sun_dir: np.ndarray, floor_y: float,
                        planes: np.ndarray) -> np.ndarray:
    """(N,) bool: casters (spheres: centres (N, 3), radii (N,), metres) whose shadow volume
    touches the view frustum (planes (6, 4) inward, normalised). The volume is the sphere swept
    away from the sun (``sun_dir`` (3,), toward the sun) down to ``floor_y``, the lowest receiver:
    a capsule, kept unless both its ends lie more than its radius outside one plane. Callers pad
    the radii by the shadow lookup's reach (LOOKUP_TEXELS texels) so that the test is exact."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    r = np.asarray(radii, np.float64).reshape(-1)
    s = np.asarray(sun_dir, np.float64)
    s = s / np.linalg.norm(s)
    if len(c) == 0:
        return np.zeros(0, bool)
    if s[1] <= 1e-3:  # sun at the horizon: shadows reach anywhere
        return np.ones(len(c), bool)
    t = np.maximum(c[:, 1] - floor_y + r, 0.0) / s[1]
    end = c - t[:, None] * s
    d0 = np.einsum("nj,kj->nk", c, planes[:, :3]) + planes[:, 3]
    d1 = np.einsum("nj,kj->nk", end, planes[:, :3]) + planes[:, 3]
    return np.all(np.maximum(d0, d1) >= -r[:, None], axis=1)


# caster ids are float32 in the map: exact integers below 2**24
MAX_CASTERS = 1 << 24
# texel value where nothing casts: depth 1 (the far plane), caster id -1 (no instance)
NO_CASTER = (1.0, -1.0)


def empty_shadow_texture(ctx):
    """1 x 1 RG32F shadow map with nothing in it (no shadow pass: everything lit)."""
    return ctx.texture((1, 1), 2, np.array(NO_CASTER, np.float32).tobytes(), dtype="f4")


def shadow_target(r, size: int):
    """(RG32F texture, framebuffer with a depth buffer) of ``size``^2, cached on the renderer."""
    if r._shadow is not None and r._shadow[0] == size:
        return r._shadow[1], r._shadow[2]
    if r._shadow is not None:
        for o in r._shadow[1:]:
            o.release()
    tex = r.ctx.texture((size, size), 2, dtype="f4")
    tex.repeat_x = tex.repeat_y = False
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # the shaders filter the comparisons
    depth = r.ctx.depth_renderbuffer((size, size))
    fbo = r.ctx.framebuffer([tex], depth)
    r._shadow = (size, tex, fbo, depth)
    return tex, fbo


def draw_casters(r, batches, stats: dict) -> None:
    """Depth and caster id of every (ProtoGPU, level, instance count, caster-id base) batch
    (instances already uploaded). Relief billboards (when the frame draws the relief) march the
    sun's ray through their heights (gpu.SHADOW_VARIANTS), as the main pass marches the view's."""
    for g, lv, n, base in batches:
        for p in lv.parts:
            p.textures["color"].use(0)
            relief = p.textures.get("relief") if p.kind == "bb" and r.relief_shadows else None
            ps = r.p_shadows["relief" if relief is not None else "flat"]
            r.set_uniform(ps, "u_caster_base", float(base))
            if relief is not None:
                relief.use(7)
                r.set_uniform(ps, "u_relief_bound", float(p.relief_bound))
            if p.kind == "bb":  # level 0 uploaded as its cut mask (gpu.coverage_alpha)
                alpha_test, cutoff, scale, shift = True, ATLAS_MASK_CUT, 1.0, 1.0
            else:
                alpha_test, cutoff, scale, shift = p.part.alpha_test, p.part.cutoff, p.part.base_color[3], 0.0
            r.set_uniform(ps, "u_alpha_test", bool(alpha_test))
            r.set_uniform(ps, "u_cutoff", float(cutoff))
            r.set_uniform(ps, "u_alpha_scale", float(scale))
            r.set_uniform(ps, "u_lod_shift", shift)
            kind = ("bb" if relief is not None else "bb_shadow") if p.kind == "bb" else "mesh_shadow"
            p.vao(r.ctx, kind, ps, lv.inst).render(moderngl.TRIANGLES, instances=n)
            stats["shadow_triangles"] += p.n_tri * n


def shadow_pass(r, scene, sun_direction, size: int, upload, stats: dict) -> ShadowMap:
    """Render the shadow map; ``upload(texel)`` (texel: the world size of a map texel, m) writes
    the casters' instances and returns the batches to draw (see draw_casters)."""
    lightvp, texel, drange = light_matrix(scene, sun_direction, size)
    tex, fbo = shadow_target(r, size)
    fbo.use()
    fbo.clear(*NO_CASTER, 0.0, 0.0, depth=1.0)
    r.ctx.enable(moderngl.DEPTH_TEST)
    r.ctx.disable(moderngl.CULL_FACE)
    sun = np.asarray(sun_direction, float)
    sun = tuple(float(v) for v in sun / np.linalg.norm(sun))
    for ps in r.p_shadows.values():
        r.set_uniform(ps, "u_lightvp", mat_bytes(lightvp))
        r.set_uniform(ps, "u_color", 0)
        r.set_uniform(ps, "u_relief", 7)
        r.set_uniform(ps, "u_relief_steps", RELIEF_MAX_STEPS)
        r.set_uniform(ps, "u_shadow_refine", int(r.relief_shadow_steps))
        r.set_uniform(ps, "u_sun_dir", sun)
    draw_casters(r, upload(texel), stats)
    stats["shadow_pass"] = True
    return ShadowMap(tex, lightvp, texel, drange)
