"""The frame: sun shadow map, sky background, billboard / original-mesh pass, tone mapping.

Shading (pipeline/model.py Transfer and Atlas): per fragment and channel k,
    radiance_k = base_k * [ max(0, sum_c Lsky[k,c] T[s,k,c]) + vis * max(0, E_k * T_s,k(w_sun)) ]
with T the transfer of the side seen (front when the view is on the normal's side), base the
sRGB-decoded colour, T_s,k(w) = sum_c T[s,k,c] Y_c(w) the reconstructed transfer function (the
1/pi BRDF, cosine and self-shadowing are inside it, so a directional sun of perpendicular
irradiance E adds base * E * T(w_sun)), vis the PCF-filtered alpha-tested shadow map.
``sun_mode="paper"``: the paper's simpler rule, base * max(0, (Lsky + Lsun) . T) * vis, where
Lsun = E Y(w_sun) is the sun projected into SH (the shadow attenuates the whole SH term).

The sky SH and the sun are rotated per instance into the plant's local frame (SH rotation) on
the CPU and read by the shaders from a storage buffer. One instanced draw per prototype part.
vis leaves out the receiver's own plant where its transfer holds self-shadowing (caster ids in
the shadow map); cut-out coverage: docs/renderer.md and shaders/alpha.glsl.

Over 500 lines: the passes share the GPU resources of one Renderer; helper "forest" is splitting
the passes out of this module.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.bake.mips import build_mip_chain, coverage_fraction_levels
from pipeline.color import linear_to_srgb, srgb_to_linear
from pipeline.errors import SettingsError
from renderer.camera import Camera, look_at, orthographic
from renderer.context import MipTexture, box_mips, create_context
from renderer.scene import BillboardPart, MeshPart, Prototype, Scene
from pipeline.sh import sh_basis, sh_rotation
from renderer.sky_sh import Lighting

SHADERS = Path(__file__).with_name("shaders")
LODS = ("billboards", "original")
SUN_MODES = ("transfer", "paper")
DEFAULT_EXPOSURE = 0.08  # 1 / (kcd/m^2): a mid-grey leaf at noon lands mid-curve


@dataclass
class RenderSettings:
    width: int = 640
    height: int = 480
    lod: str = "billboards"
    exposure: float = DEFAULT_EXPOSURE
    tonemap: str = "aces"          # aces | clamp
    msaa: int = 4
    shadow_size: int = 2048
    shadows: bool = True
    # True: a plant's own leaves stay in its shadow map even where its transfer holds its
    # self-shadowing (the old double attenuation; docs/renderer.md, for comparisons)
    self_shadow_map: bool = False
    sun_mode: str = "transfer"
    background: bool = True
    sun_disk: bool = True
    cull: bool = True

    def validate(self) -> "RenderSettings":
        if not (8 <= self.width <= 16384 and 8 <= self.height <= 16384):
            raise SettingsError(f"image size {self.width}x{self.height} is outside 8..16384")
        if self.lod not in LODS:
            raise SettingsError(f"lod {self.lod!r} is not one of {', '.join(LODS)}")
        if self.sun_mode not in SUN_MODES:
            raise SettingsError(f"sun mode {self.sun_mode!r} is not one of {', '.join(SUN_MODES)}")
        if not (self.exposure > 0 and np.isfinite(self.exposure)):
            raise SettingsError(f"exposure {self.exposure} must be > 0")
        if self.tonemap not in ("aces", "clamp"):
            raise SettingsError(f"tone map {self.tonemap!r} is not aces or clamp")
        if self.msaa not in (0, 1, 2, 4, 8):
            raise SettingsError(f"msaa {self.msaa} must be 0, 1, 2, 4 or 8")
        if not 64 <= self.shadow_size <= 16384:
            raise SettingsError(f"shadow map size {self.shadow_size} is outside 64..16384")
        return self


@dataclass
class RenderResult:
    """image: (H, W, 4) uint8 sRGB tone-mapped, alpha = coverage; linear: (H, W, 4) float32
    radiance (kcd/m^2 under daylight), alpha = coverage; row 0 = top of the image."""

    image: np.ndarray
    linear: np.ndarray
    stats: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# packing (CPU side of the shader contract, see shaders/common.glsl)
# --------------------------------------------------------------------------------------------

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
    """Per mip level (S*NL, H, W, 4) float32 layers from Atlas.sh[side][level] (H, W, K*C)."""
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


def srgb_uint8(levels: list[np.ndarray]) -> list[np.ndarray]:
    return [np.clip(np.rint(np.asarray(l, np.float32) * 255), 0, 255).astype(np.uint8) for l in levels]


def frustum_visible(centres: np.ndarray, radii: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """(N,) bool: spheres touching the frustum (planes (6, 4) inward, normalised)."""
    if len(centres) == 0:
        return np.zeros(0, bool)
    dist = centres @ planes[:, :3].T + planes[:, 3]
    return np.all(dist >= -radii[:, None], axis=1)


def mat_bytes(m: np.ndarray) -> bytes:
    """Column-major float32 bytes of a (4, 4) column-vector matrix for a GLSL mat4."""
    return np.ascontiguousarray(np.asarray(m, np.float32).T).tobytes()


# --------------------------------------------------------------------------------------------
# GPU resources
# --------------------------------------------------------------------------------------------

_INST_DTYPE = np.dtype([("m", "<f4", 16), ("i", "<u4")])
_MESH_DTYPE = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("uv", "<f4", 2), ("vid", "<u4")])
_BB_DTYPE = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("uv", "<f4", 2)])


def _material_levels(texture: np.ndarray | None, alpha_test: bool = False,
                     cutoff: float = 0.5) -> list[np.ndarray]:
    """Mip chain of a source material texture (original LoD), made on the CPU like the bake's:
    for cut-out textures colour averaged in linear space weighted by coverage, empty texels
    push-pull filled (no bleeding of the colour under transparent texels) and coverage-preserving
    alpha (pipeline.bake.mips); plain box filtering otherwise or for non-power-of-two sizes."""
    if texture is None:
        return [np.full((1, 1, 4), 255, np.uint8)]
    t = np.asarray(texture)
    if t.ndim == 2:
        t = np.repeat(t[:, :, None], 3, 2)
    if t.shape[2] == 3:
        t = np.concatenate([t, np.full(t.shape[:2] + (1,), 255, t.dtype)], 2)
    f = t.astype(np.float32) / 255.0
    h, w = f.shape[:2]
    pot = (h & (h - 1)) == 0 and (w & (w - 1)) == 0
    if alpha_test and pot:
        _, _, (rgb,) = build_mip_chain(f[..., 3], [srgb_to_linear(f[..., :3])], cutoff=cutoff)
        # alpha: level 0 the texture's, coarser levels covered fractions (coverage_alpha)
        lv = [np.concatenate([linear_to_srgb(c), np.ones(c.shape[:2] + (1,), np.float32)], 2) for c in rgb]
        lv[0][..., 3] = f[..., 3]
        return srgb_uint8(coverage_alpha(lv, cutoff))
    return srgb_uint8(box_mips(f))


def coverage_alpha(levels: list[np.ndarray], cutoff: float, mask0: bool = False) -> list[np.ndarray]:
    """Colour levels (H_l, W_l, 4) float with the alpha of levels >= 1 replaced by the fraction of
    each texel's footprint that a hard cut of level 0 covers (pipeline.bake.mips.
    coverage_fraction_levels): the shaders test them stochastically per sample (alpha.glsl), so
    coverage holds at any distance. ``mask0``: level 0's alpha becomes that cut itself (0 or 1;
    billboard atlases, whose level 0 decides thin strands texel by texel: sampled near 1:1 its
    bilinear mask is the covered fraction too)."""
    fr = coverage_fraction_levels(np.asarray(levels[0], np.float32)[..., 3], cutoff, len(levels))
    if mask0:
        fr[0] = (fr[0] >= np.float32(cutoff)).astype(np.float32)
    else:
        fr[0] = np.asarray(levels[0], np.float32)[..., 3]
    return [np.concatenate([np.asarray(c, np.float32)[..., :3], a[..., None]], 2) for c, a in zip(levels, fr)]


class _PartGPU:
    def __init__(self, vbo, ibo, textures, n_tri, part):
        self.vbo, self.ibo, self.textures, self.n_tri, self.part = vbo, ibo, textures, n_tri, part
        self.vaos = {}


class _ProtoGPU:
    """Uploaded buffers and textures of one prototype (both LoDs)."""

    def __init__(self, ctx, proto: Prototype, capacity: int):
        self.proto = proto
        self.nl = packed_layers(proto.channels, proto.bands)
        self.ssbo_transfer = [ctx.buffer(packed_transfer(t).tobytes()) for t in proto.transfers]
        self.billboards = []
        for bp in proto.billboards:
            v = np.zeros(len(bp.positions), _BB_DTYPE)
            v["p"], v["n"], v["uv"] = bp.positions, bp.normals, bp.uvs
            cut = float(bp.atlas.coverage_threshold)
            tex = {"color": MipTexture(srgb_uint8(coverage_alpha(bp.atlas.color, cut, True)), array=False, srgb=True),
                   "sh": MipTexture(packed_sh_levels(bp.atlas.sh), array=True)}
            if bp.atlas.color_back is not None:
                tex["color_back"] = MipTexture(srgb_uint8(coverage_alpha(bp.atlas.color_back, cut, True)),
                                               array=False, srgb=True)
            self.billboards.append(_PartGPU(ctx.buffer(v.tobytes()), ctx.buffer(bp.indices.astype("u4").tobytes()),
                                            tex, bp.triangles, bp))
        self.meshes = {}
        for key, parts in (("original", proto.original_meshes), ("billboards", proto.billboard_meshes)):
            lst = []
            for mp in parts:
                v = np.zeros(len(mp.positions), _MESH_DTYPE)
                v["p"], v["n"], v["uv"], v["vid"] = mp.positions, mp.normals, mp.uvs, mp.vertex_ids
                # the cut tests texture x base alpha: the texture's fractions are of that cut
                cut = min(float(mp.cutoff) / max(float(mp.base_color[3]), 1e-6), 1.0)
                tex = {"color": MipTexture(_material_levels(mp.texture, mp.alpha_test, cut),
                                           array=False, srgb=True)}
                lst.append(_PartGPU(ctx.buffer(v.tobytes()), None, tex, mp.triangles, mp))
            self.meshes[key] = lst
        self.capacity = max(1, capacity)
        self.inst = ctx.buffer(reserve=self.capacity * _INST_DTYPE.itemsize)
        self.light_key = None
        self.ssbo_light = None

    def release(self):
        for p in self.billboards + [m for v in self.meshes.values() for m in v]:
            p.vbo.release()
            if p.ibo is not None:
                p.ibo.release()
            for t in p.textures.values():
                t.release()
            for vao in p.vaos.values():
                vao.release()
        for b in self.ssbo_transfer:
            b.release()
        self.inst.release()
        if self.ssbo_light is not None:
            self.ssbo_light.release()


def _load_source(name: str) -> str:
    src = (SHADERS / name).read_text()
    return re.sub(r'#include "([^"]+)"', lambda m: (SHADERS / m.group(1)).read_text(), src)


class Renderer:
    """Owns a GL context (headless EGL unless one is given) and the GPU copies of prototypes."""

    def __init__(self, ctx=None):
        self.ctx = ctx if ctx is not None else create_context("egl")
        c = self.ctx
        prog = lambda vs, fs: c.program(vertex_shader=_load_source(vs), fragment_shader=_load_source(fs))
        self.p_billboard = prog("billboard.vert", "billboard.frag")
        self.p_mesh = prog("mesh.vert", "mesh.frag")
        self.p_shadow = prog("shadow.vert", "shadow.frag")
        self.p_sky = prog("fullscreen.vert", "sky.frag")
        self.p_tonemap = prog("fullscreen.vert", "tonemap.frag")
        self.vao_full = c.vertex_array(self.p_sky, [])
        self.vao_tone = c.vertex_array(self.p_tonemap, [])
        self._protos: dict[int, _ProtoGPU] = {}
        self._targets = None
        self._shadow = None
        self._env = None
        self._env_src = None
        # no shadow pass: one texel "nearest caster at depth 1, id -1" (everything lit)
        self._white_depth = c.texture((1, 1), 2, np.array([1.0, -1.0], np.float32).tobytes(), dtype="f4")

    # -- resources ------------------------------------------------------------------------
    def _proto(self, proto: Prototype, capacity: int) -> _ProtoGPU:
        g = self._protos.get(id(proto))
        if g is not None and g.proto is proto and g.capacity < capacity:
            g.inst.release()  # more instances: only the instance buffer grows
            for p in g.billboards + [m for v in g.meshes.values() for m in v]:
                for vao in p.vaos.values():
                    vao.release()
                p.vaos.clear()
            g.capacity = capacity
            g.inst = self.ctx.buffer(reserve=capacity * _INST_DTYPE.itemsize)
        if g is None or g.proto is not proto:
            if g is not None:
                g.release()
            g = _ProtoGPU(self.ctx, proto, capacity)
            self._protos[id(proto)] = g
        return g

    def release(self):
        """Free the GPU copies (the context stays usable)."""
        with self.ctx:
            for g in self._protos.values():
                g.release()
            self._protos.clear()

    def _render_targets(self, w, h, samples):
        key = (w, h, samples)
        if self._targets is not None and self._targets[0] == key:
            return self._targets[1]
        c = self.ctx
        if self._targets is not None:
            for o in self._targets[1].values():
                o.release()
        t = {}
        if samples > 1:
            t["ms_color"] = c.renderbuffer((w, h), 4, samples=samples, dtype="f4")
            t["ms_depth"] = c.depth_renderbuffer((w, h), samples=samples)
            t["ms"] = c.framebuffer([t["ms_color"]], t["ms_depth"])
        t["hdr"] = c.texture((w, h), 4, dtype="f4")
        t["depth"] = c.depth_renderbuffer((w, h))
        t["resolved"] = c.framebuffer([t["hdr"]], t["depth"])
        t["ldr_tex"] = c.renderbuffer((w, h), 4)
        t["ldr"] = c.framebuffer([t["ldr_tex"]])
        self._targets = (key, t)
        return t

    def _shadow_target(self, size):
        """Shadow map: depth buffer + RG32F (depth, caster id) that the shaders read (common.glsl)."""
        if self._shadow is not None and self._shadow[0] == size:
            return self._shadow[1], self._shadow[2]
        if self._shadow is not None:
            for o in self._shadow[1:]:
                o.release()
        tex = self.ctx.texture((size, size), 2, dtype="f4")
        tex.repeat_x = tex.repeat_y = False
        import moderngl

        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        depth = self.ctx.depth_renderbuffer((size, size))
        fbo = self.ctx.framebuffer([tex], depth)
        self._shadow = (size, tex, fbo, depth)
        return tex, fbo

    def _environment(self, lighting: Lighting):
        if self._env is not None and self._env_src is lighting.background:
            return self._env
        if self._env is not None:
            self._env.release()
        img = np.ascontiguousarray(np.flipud(lighting.background[:, :, :3]), np.float32)
        tex = self.ctx.texture((img.shape[1], img.shape[0]), 3, img.tobytes(), dtype="f4")
        import moderngl

        tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        tex.repeat_x, tex.repeat_y = True, False
        self._env, self._env_src = tex, lighting.background
        return tex

    # -- helpers -------------------------------------------------------------------------
    @staticmethod
    def _set(prog, name, value):
        if name in prog:
            u = prog[name]
            if isinstance(value, (bytes, bytearray)):
                u.write(value)
            else:
                u.value = value

    def _vao(self, part: _PartGPU, kind: str, prog, inst):
        v = part.vaos.get(kind)
        if v is not None:
            return v
        ifmt_full = "4f 4f 4f 4f 1u /i"
        ifmt_shadow = "4f 4f 4f 4f 4x /i"
        inames = ("i_m0", "i_m1", "i_m2", "i_m3")
        if kind == "bb":
            content = [(part.vbo, "3f 3f 2f", "a_pos", "a_normal", "a_uv"),
                       (inst, ifmt_full, *inames, "i_index")]
        elif kind == "mesh":
            content = [(part.vbo, "3f 3f 2f 1u", "a_pos", "a_normal", "a_uv", "a_vid"),
                       (inst, ifmt_full, *inames, "i_index")]
        elif kind == "bb_shadow":
            content = [(part.vbo, "3f 12x 2f", "a_pos", "a_uv"), (inst, ifmt_shadow, *inames)]
        else:  # mesh_shadow
            content = [(part.vbo, "3f 12x 2f 4x", "a_pos", "a_uv"), (inst, ifmt_shadow, *inames)]
        v = self.ctx.vertex_array(prog, content, index_buffer=part.ibo, skip_errors=True)
        part.vaos[kind] = v
        return v

    def _light_ssbo(self, g: _ProtoGPU, lighting: Lighting, mats: np.ndarray, sun_mode: str):
        key = (id(lighting), id(mats), len(mats), sun_mode)
        if g.light_key == key and g.ssbo_light is not None:
            return g.ssbo_light
        data = packed_light(lighting, g.proto.bands, g.proto.channels, instance_rotations(mats), sun_mode)
        if g.ssbo_light is not None:
            g.ssbo_light.release()
        g.ssbo_light = self.ctx.buffer(data.tobytes() if data.size else np.zeros(4, np.float32).tobytes())
        g.light_key = key
        g._light_refs = (lighting, mats)  # keep ids valid
        return g.ssbo_light

    # -- the frame ----------------------------------------------------------------------
    def light_matrix(self, scene: Scene, sun_dir: np.ndarray, size: int):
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
        lc = cs @ view[:3, :3].T + view[:3, 3]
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

    def render(self, scene: Scene, lighting: Lighting, camera: Camera,
               settings: RenderSettings | None = None) -> RenderResult:
        """One frame of ``scene`` under ``lighting`` seen by ``camera``."""
        st = (settings or RenderSettings()).validate()
        # several contexts may live in one process: raw GL calls go to the current one
        with self.ctx:
            return self._render(scene, lighting, camera, st)

    def _render(self, scene, lighting, camera, st) -> RenderResult:
        ctx = self.ctx
        import moderngl

        t0 = time.perf_counter()
        w, h = st.width, st.height
        samples = min(st.msaa, ctx.max_samples) if st.msaa > 1 else 0
        tg = self._render_targets(w, h, samples)
        lod = st.lod
        sun_on = lighting.has_sun
        sun_mode = 0 if not sun_on else (2 if st.sun_mode == "paper" else 1)
        planes = camera.frustum_planes()

        # what to draw: (gpu proto, all instance matrices, visible matrices, their indices)
        draws = []
        items = list(zip(scene.prototypes, scene.instances))
        if scene.ground is not None:
            items.append((scene.ground, np.eye(4)[None]))
        grouped: dict[int, list] = {}  # a prototype listed twice is drawn once, instanced
        for proto, mats in items:
            mats = np.asarray(mats, np.float64).reshape(-1, 4, 4)
            if len(mats):
                grouped.setdefault(id(proto), [proto, []])[1].append(mats)
        for proto, mats_list in grouped.values():
            mats = mats_list[0] if len(mats_list) == 1 else np.concatenate(mats_list)
            g = self._proto(proto, len(mats))
            draws.append([g, mats])
        stats = {"lod": lod, "instances": 0, "instances_total": 0, "triangles": 0,
                 "shadow_triangles": 0, "draw_calls": 0, "shadow_pass": False}

        # light buffers (cached per lighting and instance set)
        for d in draws:
            d.append(self._light_ssbo(d[0], lighting, d[1], st.sun_mode))

        # shadow pass: every instance, alpha tested, current LoD; caster ids are
        # caster_base[draw] + instance (exact in float32 below 2**24 instances in all)
        caster_base = np.concatenate([[0], np.cumsum([len(d[1]) for d in draws])[:-1]]).astype(float)
        if len(draws) and caster_base[-1] + len(draws[-1][1]) >= 2 ** 24:
            raise SettingsError("more than 2**24 plant instances in one scene")
        lightvp = np.eye(4)
        shadow_tex = self._white_depth
        texel = 1.0
        drange = 1.0
        t_sh = time.perf_counter()
        if sun_on and st.shadows:
            lightvp, texel, drange = self.light_matrix(scene, lighting.sun_direction, st.shadow_size)
            shadow_tex, sfbo = self._shadow_target(st.shadow_size)
            sfbo.use()
            sfbo.clear(1.0, -1.0, 0.0, 0.0, depth=1.0)
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.CULL_FACE)
            self._set(self.p_shadow, "u_lightvp", mat_bytes(lightvp))
            self._set(self.p_shadow, "u_color", 0)
            for (g, mats, _), base in zip(draws, caster_base):
                if g.proto.name == "ground" and g.proto is scene.ground:
                    continue  # the ground receives, it casts onto nothing above it
                self._set(self.p_shadow, "u_caster_base", base)
                self._upload_instances(g, mats, np.arange(len(mats)))
                n = len(mats)
                if lod == "billboards":
                    for p in g.billboards:
                        p.textures["color"].use(0)
                        self._set(self.p_shadow, "u_alpha_test", True)
                        self._set(self.p_shadow, "u_cutoff", float(p.part.atlas.coverage_threshold))
                        self._set(self.p_shadow, "u_alpha_scale", 1.0)
                        self._vao(p, "bb_shadow", self.p_shadow, g.inst).render(moderngl.TRIANGLES, instances=n)
                        stats["shadow_triangles"] += p.n_tri * n
                for p in g.meshes[lod]:
                    p.textures["color"].use(0)
                    self._set(self.p_shadow, "u_alpha_test", bool(p.part.alpha_test))
                    self._set(self.p_shadow, "u_cutoff", float(p.part.cutoff))
                    self._set(self.p_shadow, "u_alpha_scale", float(p.part.base_color[3]))
                    self._vao(p, "mesh_shadow", self.p_shadow, g.inst).render(moderngl.TRIANGLES, instances=n)
                    stats["shadow_triangles"] += p.n_tri * n
            stats["shadow_pass"] = True
        ctx.finish()
        t_main = time.perf_counter()

        # main pass
        target = tg["ms"] if samples > 1 else tg["resolved"]
        target.use()
        ctx.viewport = (0, 0, w, h)
        target.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.disable(moderngl.DEPTH_TEST)
        env = self._environment(lighting)
        env.use(4)
        ps = self.p_sky
        self._set(ps, "u_inv_viewproj", mat_bytes(np.linalg.inv(camera.viewproj)))
        self._set(ps, "u_env", 4)
        self._set(ps, "u_sun", bool(sun_on and st.sun_disk))
        self._set(ps, "u_sun_dir", tuple(float(v) for v in lighting.sun_direction))
        half = np.radians(lighting.sun_angle_deg / 2)
        omega = 2 * np.pi * (1 - np.cos(half))
        self._set(ps, "u_sun_radiance", tuple(float(v) for v in lighting.sun_irradiance / omega))
        self._set(ps, "u_sun_cos", float(np.cos(half)))
        self._set(ps, "u_scale", 1.0 if st.background else 0.0)
        self.vao_full.render(moderngl.TRIANGLES, vertices=3)

        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        shadow_tex.use(3)
        vp = mat_bytes(camera.viewproj)
        for prog in (self.p_billboard, self.p_mesh):
            self._set(prog, "u_viewproj", vp)
            self._set(prog, "u_lightvp", mat_bytes(lightvp))
            self._set(prog, "u_shadow", 3)
            self._set(prog, "u_sun_mode", sun_mode)
            self._set(prog, "u_sun_dir", tuple(float(v) for v in lighting.sun_direction))
            self._set(prog, "u_normal_offset", float(1.5 * texel))
            self._set(prog, "u_depth_bias", float(min(0.5 * texel / max(drange, 1e-9), 0.01)))
            self._set(prog, "u_color", 0)
            self._set(prog, "u_color_back", 1)
            self._set(prog, "u_sh", 2)
        for (g, mats, ssbo), base in zip(draws, caster_base):
            # the plant's own leaves are left out of its shadow where its transfer holds them
            own = "shadowing" in g.proto.info.get("effects", ()) and not st.self_shadow_map
            for prog in (self.p_billboard, self.p_mesh):
                self._set(prog, "u_self_base", float(base) if own else -1e9)
            if st.cull:
                c = mats[:, :3, :3] @ g.proto.centre + mats[:, :3, 3]
                r = np.linalg.norm(mats[:, :3, :3], axis=1).max(1) * g.proto.radius
                vis = np.nonzero(frustum_visible(c, r, planes))[0]
            else:
                vis = np.arange(len(mats))
            stats["instances_total"] += len(mats)
            if len(vis) == 0:
                continue
            is_ground = g.proto is scene.ground
            if not is_ground:
                stats["instances"] += len(vis)
            self._upload_instances(g, mats[vis], vis)
            n = len(vis)
            ssbo.bind_to_storage_buffer(0)
            if lod == "billboards":
                pb = self.p_billboard
                self._set(pb, "u_nl", g.nl)
                self._set(pb, "u_sides", g.proto.sides)
                for p in g.billboards:
                    p.textures["color"].use(0)
                    p.textures["sh"].use(2)
                    back = p.textures.get("color_back")
                    if back is not None:
                        back.use(1)
                    self._set(pb, "u_has_back", back is not None)
                    self._set(pb, "u_cutoff", float(p.part.atlas.coverage_threshold))
                    self._vao(p, "bb", pb, g.inst).render(moderngl.TRIANGLES, instances=n)
                    stats["triangles"] += p.n_tri * n
                    stats["draw_calls"] += 1
            pm = self.p_mesh
            self._set(pm, "u_nl", g.nl)
            self._set(pm, "u_sides", g.proto.sides)
            for p in g.meshes[lod]:
                g.ssbo_transfer[p.part.transfer].bind_to_storage_buffer(1)
                p.textures["color"].use(0)
                self._set(pm, "u_base_color", tuple(float(v) for v in p.part.base_color))
                self._set(pm, "u_alpha_test", bool(p.part.alpha_test))
                self._set(pm, "u_cutoff", float(p.part.cutoff))
                self._vao(p, "mesh", pm, g.inst).render(moderngl.TRIANGLES, instances=n)
                stats["triangles"] += p.n_tri * n
                stats["draw_calls"] += 1
        if samples > 1:
            ctx.copy_framebuffer(tg["resolved"], tg["ms"])
        ctx.finish()
        t_tone = time.perf_counter()

        # tone mapping
        ctx.disable(moderngl.DEPTH_TEST)
        tg["ldr"].use()
        tg["hdr"].use(5)
        self._set(self.p_tonemap, "u_hdr", 5)
        self._set(self.p_tonemap, "u_exposure", float(st.exposure))
        self._set(self.p_tonemap, "u_curve", 0 if st.tonemap == "aces" else 1)
        self.vao_tone.render(moderngl.TRIANGLES, vertices=3)
        ctx.finish()
        t_end = time.perf_counter()
        img = np.frombuffer(tg["ldr"].read(components=4), np.uint8).reshape(h, w, 4)[::-1].copy()
        lin = np.frombuffer(tg["hdr"].read(), np.float32).reshape(h, w, 4)[::-1].copy()
        stats["seconds"] = {"shadow": t_main - t_sh, "main": t_tone - t_main,
                            "tonemap": t_end - t_tone, "frame": t_end - t0}
        stats["size"] = [w, h]
        return RenderResult(img, lin, stats)

    def _upload_instances(self, g: _ProtoGPU, mats: np.ndarray, index: np.ndarray):
        a = np.zeros(len(mats), _INST_DTYPE)
        a["m"] = np.transpose(mats, (0, 2, 1)).reshape(-1, 16)
        a["i"] = index
        g.inst.write(a.tobytes())
