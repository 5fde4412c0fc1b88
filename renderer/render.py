"""The frame: sun shadow map, sky background, billboard / original-mesh pass, tone mapping.

Shading, ``sun_mode="direct"`` (the default; docs/renderer.md, "The sun"): per fragment and
channel k, with n the normal of the leaf side seen, r its translucency ratio, s the sun
direction and B the transfer's interreflected part (Transfer.bounce, bands 0-1),
    radiance_k = base_k * [ max(0, sum_c Lsky[k,c] T[s,k,c])
                            + vis * E_k (max(0, n.s) + r_k max(0, -n.s)) / pi
                            + max(0, E_k sum_c B[s,k,c] Y_c(s)) ]
with vis from a shadow map that holds every plant, this one included. Assets without sun data
fall back per prototype to ``sun_mode="transfer"`` (passes/geometry.py draw_sun_mode):
    radiance_k = base_k * [ max(0, sum_c Lsky[k,c] T[s,k,c]) + vis * max(0, E_k * T_s,k(w_sun)) ]
with T the transfer of the side seen (front when the view is on the normal's side), base the
sRGB-decoded colour, T_s,k(w) = sum_c T[s,k,c] Y_c(w) the reconstructed transfer function (the
1/pi BRDF, cosine and self-shadowing are inside it, so a directional sun of perpendicular
irradiance E adds base * E * T(w_sun)), vis the PCF-filtered alpha-tested shadow map.
``sun_mode="paper"``: the paper's simpler rule, base * max(0, (Lsky + Lsun) . T) * vis, where
Lsun = E Y(w_sun) is the sun projected into SH (the shadow attenuates the whole SH term).

The sky SH and the sun are rotated per instance into the plant's local frame (SH rotation) on
the CPU and read by the shaders from a storage buffer. One instanced draw per prototype part and
level of detail; with MSAA, plants projected smaller than ``msaa_pixels`` are drawn at one
sample first and copied into the multisampled target (passes/one_sample.py). The passes live in
renderer/passes/ (shadow, sky, geometry, one_sample, tonemap), the GPU
copies in renderer/gpu.py, the per-instance level of detail in renderer/lod.py; this module
orders them and times each (``stats["seconds"]``: shadow, sky, main (with the one-sample pass and
its copy), tonemap, other = the CPU
work between them (uploads of new prototypes, light buffers, LoD selection; ``upload`` alone
beside it), frame = their sum, passes = the four passes, readback of the images).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.errors import SettingsError
from pipeline.limits import check_int
from renderer import lod as lodsel
from renderer.camera import Camera
from renderer.context import create_context
from renderer.gpu import BILLBOARD_VARIANTS, SHADOW_VARIANTS, ProtoGPU, load_source
from renderer.packing import (frustum_visible, instance_rotations, mat_bytes, packed_layers,  # noqa: F401
                              packed_light, packed_sh_levels, packed_transfer, srgb_uint8)
from renderer.passes.one_sample import one_sample_instances, splat_into
from renderer.passes.geometry import SUN_MODE_IDS, draw_sun_mode, frame_uniforms, geometry_pass
from renderer.passes.shadow import (LOOKUP_TEXELS, MAX_CASTERS, ShadowMap, empty_shadow_texture, light_matrix,
                                    shadow_pass, shadow_reaches_view)
from renderer.passes.sky import sky_pass
from renderer.passes.tonemap import read_back, tonemap_pass
from renderer.scene import Prototype, Scene, bounding_spheres
from renderer.sky_sh import Lighting
from renderer.tonemap import box_downsample, tonemap_rgba

LODS = ("billboards", "original", "auto")
SUN_MODES = ("direct", "transfer", "paper")
DEFAULT_MSAA_PIXELS = 40.0  # px: RenderSettings.msaa_pixels (passes/one_sample.py; measured in docs/renderer.md)
SUPERSAMPLES = (1, 2, 3, 4)  # RenderSettings.supersample's choices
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
    sun_mode: str = "direct"
    background: bool = True
    sun_disk: bool = True
    cull: bool = True
    lod_pixels: float = lodsel.DEFAULT_PIXELS  # auto: projected size (px) below which billboards take over
    lod_band: float = lodsel.BAND  # auto: cross-fade band, a factor (1 + band) either side (0: hard switch)
    read_linear: bool = True       # read the linear HDR image back (the viewer does not need it)
    only_level: int | None = None  # main pass draws this level's plants only, no ground (overlays)
    shadow_level: int | None = None  # diagnostics: the sun's shadow casters drawn at this level (bench shadow-split)
    # with msaa > 1: plants projected smaller than this (px) drawn at one sample (passes/one_sample.py); 0: none
    msaa_pixels: float = DEFAULT_MSAA_PIXELS
    # billboards with a baked relief (Atlas.relief) intersect their view rays with it (shaders/
    # relief.glsl); False draws them flat, as assets before it
    relief: bool = True
    # relief billboards cast from their relief too (shaders/shadow.frag RELIEF); False casts from
    # their planes, cheaper on a CPU rasteriser (docs/renderer.md, "The billboards' relief")
    relief_shadows: bool = True
    # the shadow pass's relief march: at most this many steps a level-0 texel where the map
    # magnifies the atlas (a map texel a step at most, found coarse to fine: shaders/relief.glsl
    # relief_refined). 1, a texel a step, is the default: its rim widens each caster by up to a
    # texel; 8 casts the relief exactly, but against the path tracer the rim was offsetting a
    # shading excess both LoDs share (docs/accuracy/ground-truth.md, "The shadow pass's steps")
    relief_shadow_steps: int = 1
    # render at this many times the width and height and box-filter down in linear light, then
    # tone-map (renderer/tonemap.py): f^2 x msaa samples a pixel for stills, at f^2 the fill cost.
    # The LoD and one-sample thresholds (lod_pixels, msaa_pixels) are scaled by f, so a plant
    # keeps the level it has at 1x (docs/renderer.md, "Supersampling")
    supersample: int = 1

    def validate(self) -> "RenderSettings":
        if not (8 <= self.width <= 16384 and 8 <= self.height <= 16384):
            raise SettingsError(f"image size {self.width}x{self.height} is outside 8..16384")
        check_int("relief_shadow_steps", self.relief_shadow_steps)
        if self.supersample not in SUPERSAMPLES:
            raise SettingsError(f"supersample {self.supersample} must be one of {', '.join(map(str, SUPERSAMPLES))}")
        if max(self.width, self.height) * self.supersample > 16384:
            raise SettingsError(f"image size {self.width}x{self.height} x supersample {self.supersample} "
                                "is over 16384 pixels across")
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
        if not (np.isfinite(self.lod_pixels) and 1 <= self.lod_pixels <= 1e5):
            raise SettingsError(f"lod pixels {self.lod_pixels} must be in 1..100000")
        if not (np.isfinite(self.lod_band) and 0 <= self.lod_band <= 1):
            raise SettingsError(f"lod band {self.lod_band} must be in 0..1")
        if self.shadow_level is not None and not 0 <= self.shadow_level <= 16:
            raise SettingsError(f"shadow level {self.shadow_level} must be in 0..16")
        if not (np.isfinite(self.msaa_pixels) and 0 <= self.msaa_pixels <= 1e5):
            raise SettingsError(f"msaa pixels {self.msaa_pixels} must be in 0..100000")
        if not 64 <= self.shadow_size <= 16384:
            raise SettingsError(f"shadow map size {self.shadow_size} is outside 64..16384")
        return self


@dataclass
class RenderResult:
    """image: (H, W, 4) uint8 sRGB tone-mapped, alpha = coverage; linear: (H, W, 4) float32
    radiance (kcd/m^2 under daylight), alpha = coverage; row 0 = top of the image."""

    image: np.ndarray
    linear: np.ndarray | None
    stats: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# the renderer
# --------------------------------------------------------------------------------------------

_GROUND_INSTANCE = np.eye(4)[None]  # one array, so the ground's cache key never changes


@dataclass
class _Group:
    """All instances of one prototype in a frame (a prototype listed twice is drawn once)."""

    gpu: ProtoGPU
    mats: np.ndarray          # (N, 4, 4) local -> world
    key: tuple                # identity of the scene's instance arrays (cache key)
    ground: bool
    ssbo: object = None       # per-instance light buffer
    lam: np.ndarray | None = None  # (N,) LoD level coordinates
    caster_base: int = 0      # shadow-map caster id of instance 0 (passes/shadow.py)
    spheres: tuple | None = None   # ((N, 3) centres, (N,) radii): Renderer._spheres


class Renderer:
    """Owns a GL context (headless EGL unless one is given) and the GPU copies of prototypes."""

    def __init__(self, ctx=None):
        self.ctx = ctx if ctx is not None else create_context("egl")
        c = self.ctx
        prog = lambda vs, fs, d=(): c.program(vertex_shader=load_source(vs, d), fragment_shader=load_source(fs, d))
        # gpu.BILLBOARD_VARIANTS: flat, and with the relief (passes/geometry.py picks per part)
        self.p_billboards = {k: prog("billboard.vert", "billboard.frag", d) for k, d in BILLBOARD_VARIANTS.items()}
        self.p_billboard = self.p_billboards["flat"]
        self.p_mesh = prog("mesh.vert", "mesh.frag")
        # gpu.SHADOW_VARIANTS: flat, and relief billboards marching the sun's ray (passes/shadow.py)
        self.p_shadows = {k: prog("shadow.vert", "shadow.frag", d) for k, d in SHADOW_VARIANTS.items()}
        self.p_sky = prog("fullscreen.vert", "sky.frag")
        self.p_tonemap = prog("fullscreen.vert", "tonemap.frag")
        self.vao_full = c.vertex_array(self.p_sky, [])
        self.vao_tone = c.vertex_array(self.p_tonemap, [])
        self.p_splat = prog("fullscreen.vert", "splat.frag")
        self.vao_splat = c.vertex_array(self.p_splat, [])
        self._protos: dict[int, ProtoGPU] = {}
        self._targets = None
        self._shadow = None
        self._env = None
        self._env_src = None
        self._white_depth = empty_shadow_texture(c)
        self.relief = True  # the frame's RenderSettings.relief (passes/geometry.py and shadow.py read it)
        self.relief_shadows = True  # and its relief_shadows
        self.relief_shadow_steps = 1  # and its relief_shadow_steps

    # -- resources ------------------------------------------------------------------------
    def _proto(self, proto: Prototype) -> ProtoGPU:
        g = self._protos.get(id(proto))
        if g is None or g.proto is not proto:
            if g is not None:
                g.release()
            g = ProtoGPU(self.ctx, proto)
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
            t["ms_color"] = c.texture((w, h), 4, samples=samples, dtype="f4")  # tone-mapped from directly
            t["ms_depth"] = c.depth_renderbuffer((w, h), samples=samples)
            t["ms"] = c.framebuffer([t["ms_color"]], t["ms_depth"])
        t["hdr"] = c.texture((w, h), 4, dtype="f4")
        t["depth"] = c.depth_texture((w, h))  # read by the one-sample copy (passes/one_sample.py)
        t["depth"].compare_func = ""
        t["resolved"] = c.framebuffer([t["hdr"]], t["depth"])
        t["ldr_tex"] = c.renderbuffer((w, h), 4)
        t["ldr"] = c.framebuffer([t["ldr_tex"]])
        self._targets = (key, t)
        return t

    @staticmethod
    def set_uniform(prog, name, value):
        if name in prog:
            u = prog[name]
            if isinstance(value, (bytes, bytearray)):
                u.write(value)
            else:
                u.value = value

    def light_matrix(self, scene: Scene, sun_dir: np.ndarray, size: int):
        """See renderer.passes.shadow.light_matrix."""
        return light_matrix(scene, sun_dir, size)

    def _light_ssbo(self, grp: _Group, lighting: Lighting, sun_mode: str):
        g = grp.gpu
        key = (id(lighting), grp.key, sun_mode)
        if g.light_key == key and g.ssbo_light is not None:
            return g.ssbo_light
        data = packed_light(lighting, g.proto.bands, g.proto.channels, instance_rotations(grp.mats), sun_mode)
        if g.ssbo_light is not None:
            g.ssbo_light.release()
        g.ssbo_light = self.ctx.buffer(data.tobytes() if data.size else np.zeros(4, np.float32).tobytes())
        g.light_key = key
        g._light_refs = (lighting, grp.mats)  # keep ids valid
        return g.ssbo_light

    # -- what to draw -------------------------------------------------------------------
    def _groups(self, scene: Scene) -> list[_Group]:
        items = list(zip(scene.prototypes, scene.instances))
        if scene.ground is not None:
            items.append((scene.ground, _GROUND_INSTANCE))
        grouped: dict[int, list] = {}
        for proto, mats in items:
            if len(mats):
                grouped.setdefault(id(proto), [proto, []])[1].append(mats)
        out = []
        for proto, arrays in grouped.values():
            g = self._proto(proto)
            key = tuple(id(a) for a in arrays)
            if len(arrays) == 1:  # a view, no copy: edits of the array show
                mats = np.asarray(arrays[0], np.float64).reshape(-1, 4, 4)
            elif getattr(g, "_mats_key", None) == key:
                mats = g._mats  # the same arrays as the last frame: reuse the stacked copy
            else:
                mats = np.concatenate([np.asarray(a, np.float64).reshape(-1, 4, 4) for a in arrays])
                g._mats, g._mats_key, g._mats_refs = mats, key, arrays
            out.append(_Group(g, mats, key, proto is scene.ground))
        return out

    @staticmethod
    def _spheres(grp: _Group) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world centres and (N,) radii (m) of the group's bounding spheres (computed
        once per frame)."""
        if grp.spheres is None:
            grp.spheres = bounding_spheres(grp.gpu.proto, grp.mats)
        return grp.spheres

    def _levels(self, grp: _Group, camera: Camera, st: RenderSettings) -> np.ndarray:
        """(N,) level coordinate of every instance (renderer.lod)."""
        n, g = len(grp.mats), grp.gpu
        if grp.ground or st.lod == "original":
            return np.zeros(n)
        if st.lod == "billboards":
            return np.ones(n)
        c, rad = self._spheres(grp)
        held = g.lod_held if g.lod_key == grp.key else None
        lam, g.lod_held = lodsel.instance_levels(c, rad, camera.eye, camera.fov_deg, st.height,
                                                 g.proto.level_errors, st.lod_pixels, held, band=st.lod_band)
        g.lod_key = grp.key
        return lam

    @staticmethod
    def _upload(grp: _Group, which: np.ndarray | None, stats: dict | None, only: int | None = None,
                eye: np.ndarray | None = None, sun: np.ndarray | None = None, level: int | None = None):
        """Write the instances ``which`` (all when None) into each level's buffer (main pass,
        with ``stats``: of level ``only`` alone when given), nearest first to the ``eye`` (or to
        the ``sun``, a direction) so that the depth test rejects what is hidden before it is
        shaded; ``level``: every instance at that level instead of its own; returns [(level, n)]
        of the levels that received any."""
        g = grp.gpu
        sel = np.arange(len(grp.mats)) if which is None else which
        if len(sel) > 1 and (eye is not None or sun is not None):
            pos = grp.mats[sel, :3, 3]
            key = -np.einsum("ij,j->i", pos, sun) if sun is not None else np.einsum("ij,ij->i", pos - eye, pos - eye)
            sel = sel[np.argsort(key, kind="stable")]
        out = []
        lam = grp.lam[sel] if level is None or grp.ground else np.full(len(sel), float(level))
        for k, (idx, fade) in enumerate(lodsel.level_batches(lam, len(g.levels))):
            if len(idx) == 0 or not g.levels[k].parts or (
                    stats is not None and only is not None and (grp.ground or k != only)):
                continue  # (overlays: the main pass draws one level's plants, no ground)
            n = g.levels[k].upload(grp.mats[sel[idx]], sel[idx], fade)
            out.append((g.levels[k], n))
            if stats is not None and not grp.ground:
                stats["levels"][k] += n
                stats["lod_fading"] += int(np.count_nonzero(fade))
        return out

    # -- the frame ----------------------------------------------------------------------
    def render(self, scene: Scene, lighting: Lighting, camera: Camera,
               settings: RenderSettings | None = None) -> RenderResult:
        """One frame of ``scene`` under ``lighting`` seen by ``camera``."""
        st = (settings or RenderSettings()).validate()
        # several contexts may live in one process: raw GL calls go to the current one
        with self.ctx:
            if st.supersample == 1:
                res = self._render(scene, lighting, camera, st)
                res.stats["supersample"] = 1  # every frame's stats say it (render --json)
                return res
            f = st.supersample
            big = replace(st, width=st.width * f, height=st.height * f, supersample=1, read_linear=True,
                          lod_pixels=st.lod_pixels * f, msaa_pixels=st.msaa_pixels * f)
            res = self._render(scene, lighting, camera, big)
            lin = box_downsample(res.linear, f)
            res.stats["supersample"] = f
            return RenderResult(tonemap_rgba(lin, st.exposure, st.tonemap), lin if st.read_linear else None,
                                res.stats)

    def _render(self, scene, lighting, camera, st) -> RenderResult:
        ctx = self.ctx
        clock = [time.perf_counter()]
        seconds = {}

        def lap(name):
            ctx.finish()
            now = time.perf_counter()
            seconds[name] = seconds.get(name, 0.0) + now - clock[0]
            clock[0] = now

        w, h = st.width, st.height
        samples = min(st.msaa, ctx.max_samples) if st.msaa > 1 else 0
        tg = self._render_targets(w, h, samples)
        sun_on = lighting.has_sun
        sun_mode = SUN_MODE_IDS[st.sun_mode] if sun_on else SUN_MODE_IDS["none"]
        groups = self._groups(scene)  # uploads prototypes met for the first time
        seconds["upload"] = time.perf_counter() - clock[0]  # part of "other"
        n_levels = max([len(grp.gpu.levels) for grp in groups] or [2])
        stats = {"lod": st.lod, "instances": 0, "instances_total": 0, "triangles": 0,
                 "shadow_triangles": 0, "shadow_casters": 0, "draw_calls": 0, "shadow_pass": False,
                 "levels": [0] * n_levels, "lod_fading": 0}
        caster_end = 0
        for grp in groups:
            grp.ssbo = self._light_ssbo(grp, lighting, st.sun_mode)
            grp.lam = self._levels(grp, camera, st)
            # caster ids: a base per prototype + the instance's index (exact in float32)
            grp.caster_base = caster_end
            caster_end += 0 if grp.ground else len(grp.mats)
        if caster_end >= MAX_CASTERS:
            raise SettingsError(f"{caster_end} plant instances in one scene: at most {MAX_CASTERS - 1}")
        lap("other")

        self.relief = bool(st.relief)  # the shadow pass's casters and the geometry pass
        self.relief_shadows = self.relief and bool(st.relief_shadows)
        self.relief_shadow_steps = int(st.relief_shadow_steps)
        shadow = ShadowMap(self._white_depth, np.eye(4))
        planes = camera.frustum_planes()
        if sun_on and st.shadows:
            sun = np.asarray(lighting.sun_direction, float)
            floor_y = float(scene.bounds()[0][1])

            def casters(texel):  # the ground receives, it casts onto nothing above it
                out = []
                for grp in groups:
                    if grp.ground:
                        continue
                    which = None
                    if st.cull:  # only casters whose shadow can reach what the camera sees
                        c, r = self._spheres(grp)
                        which = np.nonzero(shadow_reaches_view(c, r + LOOKUP_TEXELS * texel, sun, floor_y, planes))[0]
                    stats["shadow_casters"] += len(grp.mats) if which is None else len(which)
                    out += [(grp.gpu, lv, n, grp.caster_base) for lv, n in self._upload(grp, which, None, sun=sun,
                                                                                        level=st.shadow_level)]
                return out

            shadow = shadow_pass(self, scene, lighting.sun_direction, st.shadow_size, casters, stats)
        lap("shadow")

        target = tg["ms"] if samples > 1 else tg["resolved"]
        frame_uniforms(self, camera, lighting, shadow, sun_mode)
        eye = np.asarray(camera.eye, float)
        stats["one_sample"] = 0
        draws = []  # (group, visible instances, own caster base)
        for grp in groups:
            mats, g = grp.mats, grp.gpu
            if st.cull:
                vis = np.nonzero(frustum_visible(*self._spheres(grp), planes))[0]
            else:
                vis = np.arange(len(mats))
            stats["instances_total"] += len(mats)
            if len(vis) == 0:
                continue
            if not grp.ground:
                stats["instances"] += len(vis)
            # the plant's own leaves are left out of its sun shadow where its transfer holds them
            # (modes transfer and paper; the direct mode's sun has no visibility of its own)
            own_in_transfer = draw_sun_mode(sun_mode, g.proto) != SUN_MODE_IDS["direct"] \
                and "shadowing" in g.proto.info.get("effects", ())
            draws.append((grp, vis, grp.caster_base if not grp.ground and own_in_transfer else None))

        def batches(part):
            out = []
            for grp, vis, own in part:
                base = None if grp.ground else grp.caster_base
                out += [(grp.gpu, grp.ssbo, lv, n, own, base)
                        for lv, n in self._upload(grp, vis, stats, st.only_level, eye=eye)]
            return out

        small = []  # small plants at one sample per pixel (passes/one_sample.py)
        if samples > 1 and st.msaa_pixels > 0:
            for i, (grp, vis, own) in enumerate(draws):
                if grp.ground:
                    continue
                c, rad = self._spheres(grp)
                one = one_sample_instances(c[vis], rad[vis], eye, camera.fov_deg, h, st.msaa_pixels)
                if one.any():
                    small.append((grp, vis[one], own))
                    draws[i] = (grp, vis[~one], own)
                    stats["one_sample"] += int(one.sum())
        if small:
            tg["resolved"].use()
            ctx.viewport = (0, 0, w, h)
            tg["resolved"].clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            geometry_pass(self, batches(small), stats, sun_mode)
        target.use()
        ctx.viewport = (0, 0, w, h)
        target.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if small:
            splat_into(self, tg)
        geometry_pass(self, batches([d for d in draws if len(d[1])]), stats, sun_mode)
        lap("main")
        sky_pass(self, lighting, camera, st.sun_disk, st.background)  # behind the geometry
        lap("sky")

        tonemap_pass(self, tg, st.exposure, st.tonemap, samples, resolve=st.read_linear)
        lap("tonemap")
        img, lin = read_back(tg, w, h, st.read_linear)
        lap("readback")
        seconds["frame"] = sum(seconds[k] for k in ("other", "shadow", "sky", "main", "tonemap"))
        seconds["passes"] = sum(seconds[k] for k in ("shadow", "sky", "main", "tonemap"))
        stats["seconds"] = seconds
        stats["size"] = [w, h]
        stats["msaa"] = samples  # samples per pixel of the main pass (0: one, no multisample target)
        stats["gpu_buffer_bytes"] = sum(grp.gpu.bytes() for grp in groups)
        return RenderResult(img, lin, stats)
