"""GPU copies of prototypes: vertex buffers, textures and per-level instance buffers.

Levels of detail (renderer/lod.py): 0 the original meshes, 1 the billboard cloud (+ its bark
mesh), 2.. the coarser clouds of ``Prototype.coarse``. Each level has its own instance buffer
(local -> world mat4, light index, LoD fade) so that every level is one instanced draw per part.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pipeline.bake.mips import build_mip_chain, coverage_fraction_levels
from pipeline.color import linear_to_srgb, srgb_to_linear
from pipeline.model import SUN_GAIN_BINS
from renderer.context import MipTexture, box_mips
from renderer.packing import (packed_bounce, packed_bounce_levels, packed_layers, packed_relief_levels,
                              packed_sh_levels, packed_sun_levels, packed_transfer, srgb_uint8)
from renderer.scene import Prototype

SHADERS = Path(__file__).with_name("shaders")
INST_DTYPE = np.dtype([("m", "<f4", 16), ("i", "<u4"), ("f", "<f4")])
_MESH_DTYPE = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("uv", "<f4", 2), ("vid", "<u4")])
_BB_DTYPE = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("uv", "<f4", 2)])
# Billboard atlases are uploaded with level 0 as their alpha-test mask (coverage_alpha). The
# relief's march (shaders/relief.glsl) and the shadow pass cut that mask's bilinear value here: a
# lone texel's bilinear cut at 0.42 covers 0.88 texel (at 0.5 only 0.61), a straight edge moves
# by 0.08 texel. What a magnified pixel covers is the mask's texels as squares (alpha.glsl
# level0_box), not this cut, which drew the pine's dithered needle texels 1.06x too wide.
ATLAS_MASK_CUT = 0.42
# the most steps a billboard's view ray takes through its relief (shaders/relief.glsl): one
# level-0 texel a step, so a ray crossing more texels of the slab takes longer strides
RELIEF_MAX_STEPS = 48
# the length of billboard.frag's u_vis_gain array (Atlas.sun_gain's SUN_GAIN_BINS values, ones after)
SUN_GAIN_UNIFORM = 16
assert SUN_GAIN_BINS <= SUN_GAIN_UNIFORM
_INAMES = ("i_m0", "i_m1", "i_m2", "i_m3")
_VAO_LAYOUT = {  # kind -> (vertex format and names, instance format and names)
    "bb": (("3f 3f 2f", "a_pos", "a_normal", "a_uv"), ("4f 4f 4f 4f 1u 1f /i", *_INAMES, "i_index", "i_fade")),
    "mesh": (("3f 3f 2f 1u", "a_pos", "a_normal", "a_uv", "a_vid"),
             ("4f 4f 4f 4f 1u 1f /i", *_INAMES, "i_index", "i_fade")),
    "bb_shadow": (("3f 12x 2f", "a_pos", "a_uv"), ("4f 4f 4f 4f 1u 1f /i", *_INAMES, "i_index", "i_fade")),
    "mesh_shadow": (("3f 12x 2f 4x", "a_pos", "a_uv"), ("4f 4f 4f 4f 1u 1f /i", *_INAMES, "i_index", "i_fade")),
}


# The billboard program's variants, features compiled in or out (``#define``): a part is drawn
# with the variant its asset has data for, so flat billboards pay nothing for the relief (its
# march, and the gl_FragDepth write that turns early depth testing off and gives every sample
# of a pixel one depth).
BILLBOARD_VARIANTS = {"flat": (), "relief": ("RELIEF",)}
# The shadow program's: relief billboards march the sun's ray through their height field
# (shaders/shadow.frag), everything else is drawn flat.
SHADOW_VARIANTS = {"flat": (), "relief": ("RELIEF",)}


def load_source(name: str, defines: tuple[str, ...] = ()) -> str:
    """A shader's source with its ``#include "file"`` lines expanded (one level) and
    ``#define D 1`` for each of ``defines`` after its ``#version`` line."""
    src = (SHADERS / name).read_text()
    src = re.sub(r'#include "([^"]+)"', lambda m: (SHADERS / m.group(1)).read_text(), src)
    if defines:
        head, _, rest = src.partition("\n")
        src = head + "\n" + "".join(f"#define {d} 1\n" for d in defines) + rest
    return src


def uv_island_mask(uvs: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
    """(H, W) bool: the texels that a part's triangles map (row 0 = top, v up): those whose
    centre lies in a triangle (edge functions at the centres, per distinct UV triangle over its
    bounding box), plus the texel under each corner so that no sliver maps nothing. None when
    the UVs leave [0, 1] (a tiled texture: every texel is inside) or cover the whole texture.
    uvs (3T, 2) per corner, size (W, H) texels. See pipeline.bake.mips.coverage_fraction_levels
    ``inside``."""
    uv = np.asarray(uvs, np.float64).reshape(-1, 3, 2)
    if len(uv) == 0 or uv.min() < -1e-6 or uv.max() > 1 + 1e-6:
        return None
    w, h = size
    px = np.stack([uv[..., 0] * w, (1.0 - uv[..., 1]) * h], -1)  # texel units, y down
    mask = np.zeros((h, w), bool)
    for tri in np.unique(np.round(px, 3).reshape(-1, 6), axis=0).reshape(-1, 3, 2):
        x0, y0 = np.floor(tri.min(0)).astype(int)
        x1, y1 = np.minimum(np.ceil(tri.max(0)).astype(int), (w, h))
        cx, cy = np.meshgrid(np.arange(x0, x1) + 0.5, np.arange(y0, y1) + 0.5)
        e = [(b[0] - a[0]) * (cy - a[1]) - (b[1] - a[1]) * (cx - a[0])
             for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))]
        e = np.stack(e)
        mask[y0:y1, x0:x1] |= (e.min(0) >= 0) | (e.max(0) <= 0)  # either winding
        c = np.minimum(tri.astype(int), (w - 1, h - 1))
        mask[c[:, 1], c[:, 0]] = True
    return None if mask.all() else mask


def _material_levels(texture: np.ndarray | None, alpha_test: bool = False,
                     cutoff: float = 0.5, inside: np.ndarray | None = None,
                     premultiply: bool = False) -> list[np.ndarray]:
    """Mip chain of a source material texture (original LoD), made on the CPU like the bake's:
    for cut-out textures colour averaged in linear space over the texels the cut keeps (alpha >=
    ``cutoff``: the coverage the shaders draw, not the texture's soft alpha, whose fringe texels
    the cut drops; weighting by the soft alpha made the aspen's leaves 6 % too bright at a
    distance, docs/accuracy/ground-truth.md), empty texels push-pull filled (no bleeding of the
    colour under transparent texels), the alpha of levels >= 1 a covered fraction
    (coverage_alpha), both over the texels ``inside`` the part's UV islands (uv_island_mask;
    None: all); plain box filtering otherwise or for non-power-of-two sizes."""
    if texture is None:
        return [np.full((1, 1, 4), 255, np.uint8)]
    t = np.asarray(texture)
    if t.ndim == 2:
        t = np.repeat(t[:, :, None], 3, 2)
    if t.shape[2] == 3:
        t = np.concatenate([t, np.full(t.shape[:2] + (1,), 255, t.dtype)], 2)
    f = t.astype(np.float32) / 255.0
    if _cut_chain(t, alpha_test):
        cut = (f[..., 3] >= np.float32(cutoff)).astype(np.float32)
        a = cut if inside is None else cut * inside
        _, _, (rgb,) = build_mip_chain(a, [srgb_to_linear(f[..., :3])], cutoff=cutoff)
        # alpha: level 0 the texture's own, coarser levels covered fractions (coverage_alpha)
        lv = [np.concatenate([linear_to_srgb(c), np.ones(c.shape[:2] + (1,), np.float32)], 2) for c in rgb]
        lv[0][..., 3] = f[..., 3]
        lv = coverage_alpha(lv, cutoff, inside=inside)
        if premultiply:  # levels >= 1: colour x covered fraction (PREMULTIPLIED_FROM)
            for c, level in zip(rgb[PREMULTIPLIED_FROM:], lv[PREMULTIPLIED_FROM:]):
                level[..., :3] = linear_to_srgb(c * level[..., 3:4])
        return srgb_uint8(lv)
    return srgb_uint8(box_mips(f))


# The original LoD's cut-out textures store their levels >= PREMULTIPLIED_FROM premultiplied by
# the covered fraction (colour x fraction, sRGB-encoded; the GPU decodes before it filters):
# a bilinear or trilinear fetch then averages colour x coverage, and mesh.frag divides by the
# filtered fraction. Straight colour filtered beside its fraction weighs a sparse texel's colour
# as much as a dense one's: a bright needle tip next to a dark, dense twig came out brighter.
PREMULTIPLIED_FROM = 1


def _cut_chain(texture, alpha_test: bool) -> bool:
    """The texture gets the cut's mip chain (covered fractions, kept-texel colour): alpha-tested,
    textured, power-of-two; otherwise plain box mips."""
    if not alpha_test or texture is None:
        return False
    h, w = np.asarray(texture).shape[:2]
    return (h & (h - 1)) == 0 and (w & (w - 1)) == 0


def premultiplied_levels(part) -> bool:
    """A mesh part whose colour levels >= PREMULTIPLIED_FROM are premultiplied (_material_levels
    with ``premultiply``): those with the cut's mip chain."""
    return _cut_chain(part.texture, part.alpha_test)


def coverage_alpha(levels: list[np.ndarray], cutoff: float, mask0: bool = False,
                   inside: np.ndarray | None = None) -> list[np.ndarray]:
    """Colour levels (H_l, W_l, 4) in [0, 1] with the alpha of levels >= 1 replaced by the fraction
    of each texel's footprint that a hard cut of level 0 at ``cutoff`` covers
    (pipeline.bake.mips.coverage_fraction_levels): the shaders test it per MSAA sample against a
    hashed threshold (shaders/alpha.glsl), so coverage holds at any distance. ``mask0``: level 0's
    alpha becomes that cut itself, 0 or 1 (billboard atlases, whose level 0 the bake already
    decided texel by texel: sampled near 1:1 its bilinear value is the covered fraction too, and
    magnified it is cut at ATLAS_MASK_CUT). ``inside``: see coverage_fraction_levels. float32
    levels, the colour untouched."""
    fr = coverage_fraction_levels(np.asarray(levels[0], np.float32)[..., 3], cutoff, len(levels), inside)
    if mask0:
        fr[0] = (fr[0] >= np.float32(cutoff)).astype(np.float32)
    return [np.concatenate([np.asarray(c, np.float32)[..., :3], a[..., None]], 2) for c, a in zip(levels, fr)]


def alpha_cut(part) -> float:
    """The cutoff a mesh part's cut applies to its texture's own alpha: the shaders test
    texture alpha x base alpha >= cutoff, so the texture's covered fractions are of this cut."""
    return min(float(part.cutoff) / max(float(part.base_color[3]), 1e-6), 1.0)


def _island_mask(part) -> np.ndarray | None:
    if not part.alpha_test or part.texture is None:
        return None
    return uv_island_mask(part.uvs, part.texture.shape[1::-1])


class PartGPU:
    """One part's buffers and textures; ``kind`` 'bb' (billboard quads) or 'mesh'."""

    def __init__(self, ctx, part, kind: str):
        self.part, self.kind, self.vaos = part, kind, {}
        self.premultiplied = False
        self.sun_gain: bytes | None = None
        if kind == "bb":
            v = np.zeros(len(part.positions), _BB_DTYPE)
            v["p"], v["n"], v["uv"] = part.positions, part.normals, part.uvs
            cut = float(part.atlas.coverage_threshold)
            # the quads' cells, gutters and free space out: what a far billboard's fraction counts
            inside = uv_island_mask(part.uvs[part.indices], part.atlas.color[0].shape[1::-1])
            front = coverage_alpha(part.atlas.color, cut, True, inside)
            self.textures = {"color": MipTexture(srgb_uint8(front), array=False, srgb=True),
                             "sh": MipTexture(packed_sh_levels(part.atlas.sh), array=True)}
            if part.atlas.sun is not None and part.atlas.bounce is not None:
                self.textures["sun"] = MipTexture(packed_sun_levels(part.atlas.sun), array=True)
                self.textures["bounce"] = MipTexture(packed_bounce_levels(part.atlas.bounce), array=True)
                if part.atlas.sun_visibility is not None:
                    # the table packs as the SH does: direction i in layer i // 4, component i % 4
                    self.textures["sunvis"] = MipTexture(packed_sh_levels(part.atlas.sun_visibility), array=True)
                    # the table's gain by the camera's angle to the sun (Atlas.sun_gain; 1: the table
                    # alone), as the shader's uniform array takes it
                    self.sun_gain = np.ones(SUN_GAIN_UNIFORM, np.float32)
                    if part.atlas.sun_gain is not None:
                        self.sun_gain[:SUN_GAIN_BINS] = part.atlas.sun_gain
                    self.sun_gain = self.sun_gain.tobytes()
            # the relief heights (Atlas.relief: front, back) as RGBA16F, and the largest |height|
            # (push-pull filled texels lie within the covered ones' range): the slab marched
            self.relief_bound = 0.0
            if part.atlas.relief is not None:
                self.textures["relief"] = MipTexture(packed_relief_levels(part.atlas.relief), array=False)
                self.relief_bound = float(np.abs(part.atlas.relief[0]).max())
            if part.atlas.color_back is not None:
                back = coverage_alpha(part.atlas.color_back, cut, True, inside)
                self.textures["color_back"] = MipTexture(srgb_uint8(back), array=False, srgb=True)
            self.ibo = ctx.buffer(part.indices.astype("u4").tobytes())
        else:
            v = np.zeros(len(part.positions), _MESH_DTYPE)
            v["p"], v["n"], v["uv"], v["vid"] = part.positions, part.normals, part.uvs, part.vertex_ids
            self.premultiplied = premultiplied_levels(part)
            levels = _material_levels(part.texture, part.alpha_test, alpha_cut(part), _island_mask(part),
                                      premultiply=self.premultiplied)
            self.textures = {"color": MipTexture(levels, array=False, srgb=True)}
            self.ibo = None
        self.vbo = ctx.buffer(v.tobytes())
        self.n_tri = part.triangles

    def vao(self, ctx, kind: str, prog, inst):
        # one per program too: a vertex array draws with the program it was made for (the
        # billboard variants share the kind)
        key = (kind, prog.glo)
        v = self.vaos.get(key)
        if v is None:
            (vfmt, *vnames), (ifmt, *inames) = _VAO_LAYOUT[kind]
            v = ctx.vertex_array(prog, [(self.vbo, vfmt, *vnames), (inst, ifmt, *inames)],
                                 index_buffer=self.ibo, skip_errors=True)
            self.vaos[key] = v
        return v

    def drop_vaos(self):
        for v in self.vaos.values():
            v.release()
        self.vaos.clear()

    def release(self):
        self.vbo.release()
        if self.ibo is not None:
            self.ibo.release()
        for t in self.textures.values():
            t.release()
        self.drop_vaos()


class LevelGPU:
    """The parts of one level of detail and its instance buffer (grown on demand)."""

    def __init__(self, ctx, billboards, meshes):
        self.ctx = ctx
        self.parts = [PartGPU(ctx, b, "bb") for b in billboards] + [PartGPU(ctx, m, "mesh") for m in meshes]
        self.capacity = 0
        self.inst = None

    def upload(self, mats: np.ndarray, index: np.ndarray, fade: np.ndarray | None = None) -> int:
        """Write instances (n, 4, 4) with light indices (n,) and fades (n,); returns n."""
        n = len(mats)
        if n > self.capacity or self.inst is None:
            if self.inst is not None:
                self.inst.release()
                for p in self.parts:
                    p.drop_vaos()
            self.capacity = max(n, 1)
            self.inst = self.ctx.buffer(reserve=self.capacity * INST_DTYPE.itemsize)
        if n:
            a = np.zeros(n, INST_DTYPE)
            a["m"] = np.transpose(mats, (0, 2, 1)).reshape(-1, 16)
            a["i"] = index
            if fade is not None:
                a["f"] = fade
            self.inst.write(a.tobytes())
        return n

    @property
    def triangles(self) -> int:
        return sum(p.n_tri for p in self.parts)

    def release(self):
        for p in self.parts:
            p.release()
        if self.inst is not None:
            self.inst.release()


class ProtoGPU:
    """Uploaded buffers and textures of one prototype (every level of detail), its per-instance
    light buffer (cached per lighting and instance set) and its LoD hysteresis state."""

    def __init__(self, ctx, proto: Prototype):
        self.proto = proto
        self.nl = packed_layers(proto.channels, proto.bands)
        self.ssbo_transfer = [ctx.buffer(packed_transfer(t).tobytes()) for t in proto.transfers]
        bounces = proto.bounces or [None] * len(proto.transfers)
        self.ssbo_bounce = [ctx.buffer(packed_bounce(b, t).tobytes()) for t, b in zip(proto.transfers, bounces)]
        self.levels = [LevelGPU(ctx, [], proto.original_meshes),
                       LevelGPU(ctx, proto.billboards, proto.billboard_meshes)]
        self.levels += [LevelGPU(ctx, c.billboards, c.meshes) for c in proto.coarse]
        self.light_key = None
        self.ssbo_light = None
        self.lod_key = None
        self.lod_held = None

    def release(self):
        for lv in self.levels:
            lv.release()
        for b in self.ssbo_transfer + self.ssbo_bounce:
            b.release()
        if self.ssbo_light is not None:
            self.ssbo_light.release()

    def bytes(self) -> int:
        """GPU memory of its buffers (textures excluded), bytes."""
        n = sum(b.size for b in self.ssbo_transfer + self.ssbo_bounce) + (self.ssbo_light.size if self.ssbo_light else 0)
        for lv in self.levels:
            n += (lv.inst.size if lv.inst is not None else 0) + sum(p.vbo.size for p in lv.parts)
            n += sum(p.ibo.size for p in lv.parts if p.ibo is not None)
        return int(n)
