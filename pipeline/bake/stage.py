"""Texture bake: per billboard an unlit colour texture with alpha and the SH illumination textures,
with alpha-dilated, coverage-preserving mip chains, packed into atlases.

Per billboard (pipeline/raster.py for the rasteriser and its overlap rule):

* **alpha** = supersampled coverage of the opaque (alpha-test passing) surface: the fraction of the
  ``supersample x supersample`` samples of a texel that hit a leaf (leaf texture alpha test x
  coverage), rescaled per billboard (``preserve_area``) so that the texels passing the cutoff
  cover as much as the surface does. The same for both sides.
* **colour** (``Atlas.color``, front view) = mean over the covered samples of the nearest-to-front
  surface's colour (leaf/bark texture via the faces' per-corner UVs, nearest texel, times the
  material base colour), averaged in linear light with the samples' transfer DC as weights (so
  that colour x SH keeps the mean of the products where a texel mixes surfaces:
  ``pipeline.bake.lit_color``), stored sRGB with straight alpha.
  ``Atlas.color_back`` = the same for the surface nearest the back side, kept only where it
  differs (``back_color="auto"``: when any covered texel differs by more than 2/255).
* **SH** (``Atlas.sh[side]``) = the plant's transfer of the visible surface, interpolated over the
  face from its three vertices with the sample's barycentrics (``transfer.coeffs[plant.faces]``,
  the paper's way) and averaged over the covered samples; or, with ``per_texel``, computed by
  ``pipeline.transfer.transfer_at_points`` at the texel's surface point on the original face.
  Side 0 is the billboard's front view, side 1 its back view. A face whose normal points away
  from the viewer shows its back transfer (transfer side 1), otherwise its front (side 0).
* **sun** (``Atlas.sun[side]``, same chain as the SH) = what the renderer needs to shade the
  direct sun itself (docs/renderer.md, "The sun"): the mean (not renormalised) normal of the surface seen (turned
  to the viewer's side for two-sided transfer), its translucency ratio tau/rho, the second moment
  of those normals (their spread about the sun's terminator), and the
  ``Atlas.bounce[side]`` the interreflected transfer ``transfer.bounce`` interpolated like the
  SH (also with ``per_texel``: light that bounced is smooth over a leaf), at half the SH's
  resolution; each averaged over the covered samples.
* **sun visibility** (``Atlas.sun_visibility[side]``, the bounce's chain; ``sun_table``, with
  a self-shadowing transfer) = the plant's own sun shadow of the surface seen, for the directions of
  ``pipeline.bake.sun_table``, traced against the original plant: the renderer reads the plant's
  own sun shadow there instead of from the flattened cloud in its shadow map.

Mips (pipeline/mips.py): levels 0..mip_levels-1 are built per billboard cell (coverage-weighted
averages, push-pull filling under alpha 0, Castano coverage-preserving alpha per billboard); the
cell gutter of ``2**mip_levels`` texels between billboards keeps them apart at every one of these
levels. With ``full_chain`` the chain continues on the whole atlas down to 1x1 (same three rules,
coverage preserved atlas-wide), so a tiled EXR holds a complete chain that every consumer can use
as is; at those levels a texel may mix neighbouring billboards (they are a few pixels on screen).
Atlas texels outside every cell get the mean of the cells' values (never sampled).

Transfer fill radius: the transfer's levels (SH, sun, bounce) keep their push-pull values only
within ``transfer_fill_radius`` texels (Chebyshev, at each level) of a covered texel; farther
texels hold the atlas's mean, one constant that the EXR's zip compresses to almost nothing. The
renderer never samples them: its coverage test keeps a fragment only where a bilinear tap of the
colour's trilinear pair touches a covered texel, so every transfer tap (the SH's level has the
colour level's resolution or less, sh_scale 2 and 4 included) lies within 4 texels of one (docs/renderer.md,
"What the billboard shaders sample"; tests/bake/test_fill_radius.py renders both ways, pixel for pixel). The
colour keeps the full fill: its PNG is read by viewers that make their own plain mips.

Texel density: ``texels_per_meter``; or ``texels_per_diameter`` (texels across the plant's
bounding-box diagonal); or, by default, the density that gives the billboards ``target_texels``
texels in total (2**20, about 1K x 1K, so a typical tree lands in one 1K-2K atlas with its
gutters; the accuracy reports show 2**17 -> 2**21 changing image error by < 0.01 FLIP at 256 px
while the asset grows ~9x, and the SH atlases dominate the asset size).

Over 500 lines: the settings, the one bake loop (its per-billboard steps share the layout, the
atlas buffers and the timers) and the stats stay together; the per-texel path is the part to
move out next.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any, Literal

import numpy as np

from pipeline.bake.atlas import pack_cells
from pipeline.bake.lit_color import dc_weights, divide, divide_levels, multiply, sample_weights
from pipeline.errors import InputError, SettingsError
from pipeline.bake.mips import (
    alpha_test_coverage,
    area_preserving_alpha,
    build_mip_chain,
    coverage_preserving_scale,
    downsample,
    near_mask,
    push_pull,
    scale_alpha,
)
from pipeline.leaf_model import transmission_ratio
from pipeline.model import (BOUNCE_COEFFS, SH_SCALES, SUN_CHANNELS, SUN_TABLE_QUANTUM, SUN_TABLE_SCALES, SUN_TABLE_DIRECTIONS, normal_moments, Atlas, AtlasPlacement, BakedTextures, Billboard,
                            BillboardCloud, Plant, Transfer)
from pipeline.bake.raster import CellGrid, NearSide, SampleBuffer, rasterize_billboard, sample_material
from pipeline.bake.sun_gain import fit_gain
from pipeline.bake.relief import (MIN_SLAB_TEXELS, RELIEF_CHANNELS, billboard_span, flat_for_sure, median_slab,
                                  texel_heights)
from pipeline.bake.sun_table import block_visibility, crowded, rays_per_block
from pipeline.color import linear_to_srgb
from pipeline.transfer.stage import (TransferSettings, back_side_faces, make_backend, prepare_scene,
                                     transfer_at_points)

# Linear grey used for colour where a billboard has no opaque texel at all (never visible).
EMPTY_LINEAR_GREY = 0.18


# Texels around the covered ones whose transfer is filled (module docstring): 4 is the farthest
# tap of a fragment the coverage test keeps.
TRANSFER_FILL_RADIUS = 4


@dataclass
class BakeSettings:
    """Settings of the texture bake (see the module docstring for what each rule does).

    texels_per_meter / texels_per_diameter / target_texels: texel density (first one given wins;
        giving both densities is an error). Default: ``target_texels`` = 2**20 billboard texels,
        and, when ``min_texels_per_diameter`` is given, at least that many texels across the
        plant's diameter (the bounding-box diagonal; the job takes it from the quality preset).
    max_atlas_size: largest atlas side (power of two); more atlases when one is not enough.
    min_texels / max_texels: clamp of a billboard rectangle's side in texels.
    supersample: samples per texel per axis for coverage and colour (4 -> 16 samples).
    mip_levels: levels built per billboard with the gutter guarantee (gutter = 2**mip_levels).
    full_chain: continue the chain atlas-wide down to 1x1.
    alpha_cutoff: the alpha-test cutoff the coverage-preserving alpha is built for.
    preserve_area: level 0's alpha rescaled per billboard (pipeline.bake.mips) so that as many
        texels pass the cutoff as the opaque surface covers in area (thin strands survive the
        atlas); False keeps level 0 = the raw supersampled coverage.
    per_texel: compute transfer per texel with ``pipeline.transfer.transfer_at_points``
        (``transfer_settings`` is passed through; None derives one from the Transfer).
    back_color: "auto" | "always" | "never" -- whether ``Atlas.color_back`` is kept.
    lit_color: average each texel's colour with its samples' transfer DC as weights, so that
        colour x SH keeps the mean of the products where a texel mixes surfaces
        (``pipeline.bake.lit_color``); not with ``per_texel``. False: the plain mean.
    near_side: where a view's nearest surface is a one-sided face (bark) turned away from it,
        the sample shows the nearest other side of that twig instead (``raster.NearSide``;
        docs/accuracy/ground-truth.md, "The colour of what is drawn"); False: as rasterised.
    sun_table: "auto" | "always" | "never" (True / False mean always / never) -- whether
        ``Atlas.sun_visibility`` is baked (the plant's own sun shadow per texel for a table of
        directions, ``pipeline.bake.sun_table``; needs a self-shadowing transfer). "auto": where
        the billboards are drawn flat (the relief left out), whose shadow map holds the flattened
        cloud, and where the cloud is crowded (``sun_table.crowded``: its planes hold leaves that
        shade one another); where they keep the relief over a sparse cloud, the renderer's
        shadow-map lookup on the sun ray through the surface seen does better, and the table is
        not traced (the relief is decided before the bake: ``relief.flat_for_sure``, else
        ``relief_slab``). "never": the shadow map alone.
    relief: "auto" | "always" | "never" -- whether ``Atlas.relief`` is kept (per texel and side
        the height of the surface seen above the billboard's plane, ``pipeline.bake.relief``),
        which the renderer's billboards intersect their view rays with; "auto": where the slab
        it spans is ``relief.MIN_SLAB_TEXELS`` texels thick or more; "never": flat billboards.
    max_fragments: rasteriser working-set bound (candidate face-sample pairs per chunk).
    """

    texels_per_meter: float | None = None
    texels_per_diameter: float | None = None
    target_texels: int = 1 << 20
    # the floor of target_texels' density: a cloud of many cards spreads 2**20 texels thinly, and
    # thin strands need the texels (the shared willow at error bound 0.01: 4.2 texels a metre,
    # FLIP 0.453 against the path tracer, coverage 0.93; held at its 0.02 cloud's 188 texels a
    # diameter it kept its coverage; docs/accuracy/ground-truth.md, "The error bound")
    min_texels_per_diameter: float | None = None
    max_atlas_size: int = 4096
    min_texels: int = 8
    max_texels: int = 2048
    supersample: int = 4
    mip_levels: int = 5
    full_chain: bool = True
    alpha_cutoff: float = 0.5
    preserve_area: bool = True
    per_texel: bool = False
    # 2 (the stage's default): the lighting chains (SH, sun, bounce) start at the colour's level 1
    # (half resolution). SH transfer is smooth (low-frequency light) while colour carries leaf
    # edges, and the SH atlases (2 sides x K*C half channels) are most of an asset's bytes: half
    # resolution cuts them 4x, with identical images wherever the colour samples mip level >= 1
    # (docs/benchmarks.md: the willow's textures 47 MB). The gutter and the mips are the colour's,
    # so the same (u, v) samples both. 1: SH at the colour's full resolution. 4: a quarter, the
    # default preset's with its colour at one texel a pixel (pipeline/plan/effects.py: the light
    # keeps its earlier texel size; the willow's and the aspen's FLIP against the path tracer
    # unchanged to the third digit by it). SH_SCALES (pipeline/model.py).
    sh_scale: int = 2
    # see the module docstring ("Transfer fill radius"); None fills every texel as the colour is
    transfer_fill_radius: int | None = TRANSFER_FILL_RADIUS
    transfer_settings: Any = None
    back_color: Literal["auto", "always", "never"] = "auto"
    max_fragments: int = 1 << 21
    # a one-sided face (bark) seen from behind shows its twig's near side (raster.NearSide)
    near_side: bool = True
    # the colour averaged with the transfer's DC as weights (pipeline.bake.lit_color)
    lit_color: bool = True
    # the plant's own sun shadow traced per texel for a table of directions (pipeline.bake.sun_table),
    # by default where the billboards are flat or their cloud crowded: against the path tracer it
    # brings the oak's and the pine's billboards from 1.047 / 1.038 to 1.016 / 1.007 of the
    # reference's luminance flat, from 1.041 / 1.038 to 1.026 / 1.025 with the relief, and darkens
    # the sparse relief plants' (the conifer 0.986 -> 0.943; docs/accuracy/ground-truth.md,
    # "The billboards' own sun shadow where they are flat", "One texel a pixel")
    sun_table: Literal["auto", "always", "never"] | bool = "auto"
    # the table's texel in colour texels a side (SUN_TABLE_SCALES, pipeline/model.py); None: one
    # level coarser than the bounce chain (table_scale: 4 x sh_scale, 16 at sh_scale 4)
    sun_table_scale: int | None = None
    # the surface's height above each billboard's plane (pipeline.bake.relief): the renderer draws
    # each leaf where it is, not where the plane flattens it (docs/accuracy/ground-truth.md,
    # "The billboards' relief")
    relief: Literal["auto", "always", "never"] = "auto"

    @classmethod
    def from_plan(cls, plan, **overrides) -> "BakeSettings":
        """Settings for an EffectPlan (its ``per_texel`` decision), with explicit overrides."""
        kw = {"per_texel": bool(getattr(plan, "per_texel", False))}
        kw.update(overrides)
        return cls(**kw)

    def sun_table_mode(self) -> str:
        """``sun_table`` as "auto" | "always" | "never" (a bool from an older settings file or
        the ``--sun-table`` flag: True always, False never)."""
        if isinstance(self.sun_table, (bool, np.bool_)):
            return "always" if self.sun_table else "never"
        return self.sun_table

    def table_scale(self) -> int:
        """The sun table's texel in colour texels a side: ``sun_table_scale``, else one level
        coarser than the bounce chain (which is one coarser than the SH's): 4 x ``sh_scale``."""
        return int(self.sun_table_scale) if self.sun_table_scale is not None else 4 * int(self.sh_scale)

    @property
    def gutter(self) -> int:
        return 2 ** self.mip_levels

    def validate(self) -> None:
        def bad(msg):
            raise SettingsError(f"bake settings: {msg}")

        for name in ("texels_per_meter", "texels_per_diameter", "min_texels_per_diameter"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                bad(f"{name} must be a positive number, got {v}")
        if self.texels_per_meter is not None and self.texels_per_diameter is not None:
            bad("give texels_per_meter or texels_per_diameter, not both")
        if self.sh_scale not in SH_SCALES:
            bad(f"sh_scale must be 1 (full), 2 (half) or 4 (a quarter of the colour's resolution), got {self.sh_scale}")
        if not (1 <= int(self.target_texels) <= 1 << 28):
            bad(f"target_texels must be in 1..2**28, got {self.target_texels}")
        m = int(self.max_atlas_size)
        if m < 16 or m > 32768 or (m & (m - 1)):
            bad(f"max_atlas_size must be a power of two in 16..32768, got {self.max_atlas_size}")
        if not (1 <= self.mip_levels <= 10):
            bad(f"mip_levels must be in 1..10, got {self.mip_levels}")
        if self.gutter * 2 >= m:
            bad(f"mip_levels {self.mip_levels} leaves no room in a {m} atlas (gutter {self.gutter})")
        if not (1 <= self.min_texels <= self.max_texels):
            bad(f"need 1 <= min_texels <= max_texels, got {self.min_texels}, {self.max_texels}")
        if not (1 <= self.supersample <= 8):
            bad(f"supersample must be in 1..8, got {self.supersample}")
        if not (0.0 < self.alpha_cutoff < 1.0):
            bad(f"alpha_cutoff must be in (0, 1), got {self.alpha_cutoff}")
        if self.back_color not in ("auto", "always", "never"):
            bad(f"back_color must be auto, always or never, got {self.back_color!r}")
        if self.relief not in ("auto", "always", "never"):
            bad(f"relief must be auto, always or never, got {self.relief!r}")
        if self.sun_table_mode() not in ("auto", "always", "never"):
            bad(f"sun_table must be auto, always or never (or true / false), got {self.sun_table!r}")
        if self.sun_table_scale is not None and self.sun_table_scale not in SUN_TABLE_SCALES:
            bad(f"sun_table_scale must be one of {', '.join(map(str, SUN_TABLE_SCALES))} (colour texels a "
                f"table texel) or null, got {self.sun_table_scale!r}")
        if self.max_fragments < 1024:
            bad("max_fragments must be at least 1024")
        r = self.transfer_fill_radius
        if r is not None and not (isinstance(r, (int, np.integer)) and 0 <= r <= 1 << 15):
            bad(f"transfer_fill_radius must be None or an integer >= 0, got {r!r}")


def _validate_inputs(plant: Plant, transfer: Transfer, cloud: BillboardCloud) -> None:
    c = transfer.coeffs
    src = plant.source
    if c.ndim != 4 or c.shape[0] != plant.n_vertices:
        raise InputError(f"transfer coeffs shape {c.shape} does not match {plant.n_vertices} vertices (V,S,K,C)", src)
    if c.shape[3] != transfer.bands ** 2:
        raise InputError(f"transfer has {c.shape[3]} coefficients for {transfer.bands} bands", src)
    if not np.isfinite(c).all():
        raise InputError("transfer has non-finite coefficients", src)
    if not np.isfinite(plant.positions).all():
        raise InputError("plant has non-finite vertex positions", src)
    if not np.isfinite(plant.uvs).all():
        raise InputError("plant has non-finite texture coordinates", src)
    for m in plant.materials:
        if not np.isfinite(np.asarray(m.base_color, np.float64)).all():
            raise InputError(f"material '{m.name}' has a non-finite base colour", src)
    for i, bb in enumerate(cloud.billboards):
        f = np.asarray(bb.faces)
        if len(f) and (f.min() < 0 or f.max() >= plant.n_faces):
            raise InputError(f"billboard {i} refers to faces outside the plant", src)
        vals = np.concatenate([np.ravel(bb.normal), np.ravel(bb.origin), np.ravel(bb.axis_u), np.ravel(bb.axis_v), np.ravel(bb.size)])
        if not np.isfinite(vals).all():
            raise InputError(f"billboard {i} has non-finite geometry", src)


def texel_density(plant: Plant, cloud: BillboardCloud, settings: BakeSettings) -> float:
    """Texels per metre used for the bake."""
    if settings.texels_per_meter is not None:
        return float(settings.texels_per_meter)
    diameter = max(plant.bounding_sphere_diameter(), 1e-9)
    if settings.texels_per_diameter is not None:
        return float(settings.texels_per_diameter) / diameter
    area = cloud.card_area()
    if area <= 0:
        return float(settings.min_texels) / diameter
    floor = 0.0 if settings.min_texels_per_diameter is None else float(settings.min_texels_per_diameter) / diameter
    return max(math.sqrt(settings.target_texels / area), floor)


def billboard_texel_sizes(cloud: BillboardCloud, tpm: float, settings: BakeSettings) -> np.ndarray:
    """(N, 2) content size (w, h) in texels of each billboard rectangle."""
    pad = settings.gutter // 2
    hi = min(settings.max_texels, settings.max_atlas_size - 2 * pad)
    lo = min(settings.min_texels, hi)
    out = np.zeros((len(cloud.billboards), 2), np.int64)
    for i, bb in enumerate(cloud.billboards):
        for a in range(2):
            out[i, a] = int(np.clip(math.ceil(float(bb.size[a]) * tpm - 1e-6), lo, hi))
    return out


def _round_up(n: np.ndarray, a: int) -> np.ndarray:
    return (n + a - 1) // a * a


def billboard_grids(plant: Plant, cloud: BillboardCloud, settings: BakeSettings):
    """The bake's layout: (texels per metre, content sizes (N, 2) in texels, cells (N, 2) with
    their gutter, rounded to the mip chain's alignment, and per billboard its CellGrid)."""
    tpm = texel_density(plant, cloud, settings)
    content = billboard_texel_sizes(cloud, tpm, settings)
    pad = settings.gutter // 2
    cells = _round_up(content + 2 * pad, 2 ** (settings.mip_levels - 1))
    grids = [CellGrid(int(content[i, 0]), int(content[i, 1]), pad, settings.supersample,
                      int(cells[i, 0]), int(cells[i, 1])) for i in range(len(cloud.billboards))]
    return tpm, content, cells, grids


# ----------------------------------------------------------------------------------------------
# Resolve: sample buffers -> per-texel colour and SH


def resolve_color(plant: Plant, buf: SampleBuffer, chunk: int = 1 << 20, weight=None) -> np.ndarray:
    """(T, 3) float32 linear RGB: mean over a texel's covered samples (0 where none). ``weight``:
    callable (faces (N,), bary (N, 2)) -> (N, 3) multiplying each sample's colour
    (``pipeline.bake.lit_color``: the mean is then X = mean(c w))."""
    t, n = buf.face.shape
    face = buf.face.ravel()
    idx = np.nonzero(face >= 0)[0]
    sums = np.zeros((t, 3), np.float64)
    for s in range(0, len(idx), chunk):
        ids = idx[s:s + chunk]
        f = face[ids]
        b = buf.bary.reshape(-1, 2)[ids]
        uvf = plant.uvs[f]
        uv = (1.0 - b[:, :1] - b[:, 1:]) * uvf[:, 0] + b[:, :1] * uvf[:, 1] + b[:, 1:] * uvf[:, 2]
        rgb = np.zeros((len(ids), 3), np.float32)
        mats = plant.face_material[f]
        for m in np.unique(mats):
            rows = np.nonzero(mats == m)[0]
            rgb[rows] = sample_material(plant.materials[int(m)], uv[rows])[:, :3]
        if weight is not None:
            rgb *= weight(f, b)
        texel = ids // n
        for c in range(3):
            sums[:, c] += np.bincount(texel, weights=rgb[:, c], minlength=t)
    count = (buf.face >= 0).sum(1)
    return np.where(count[:, None] > 0, sums / np.maximum(count, 1)[:, None], 0.0).astype(np.float32)


def resolve_surface(buf: SampleBuffer):
    """Group each texel's covered samples by face.

    Returns a list of rounds (rows, face, b1, b2, count): in each round every texel in ``rows``
    contributes its samples on one face (``count`` of them, mean barycentrics b1, b2). Round 0
    holds each covered texel's first face: its representative surface point.
    """
    t, n = buf.face.shape
    remaining = buf.face >= 0
    rows = np.nonzero(remaining.any(1))[0]
    rounds = []
    while len(rows):
        fr = buf.face[rows]
        rem = remaining[rows]
        first = fr[np.arange(len(rows)), np.argmax(rem, axis=1)]
        match = rem & (fr == first[:, None])
        cnt = match.sum(1)
        br = buf.bary[rows]
        b1 = (br[..., 0] * match).sum(1) / cnt
        b2 = (br[..., 1] * match).sum(1) / cnt
        rounds.append((rows, first, b1.astype(np.float64), b2.astype(np.float64), cnt))
        remaining[rows] = rem & ~match
        rows = rows[remaining[rows].any(1)]
    return rounds


def _face_sides(plant: Plant, bb: Billboard, faces: np.ndarray, sides: int, view: int,
                face_normals: np.ndarray | None = None) -> np.ndarray:
    """Transfer side each face shows to a viewer on the billboard's ``view`` side (0 front, 1 back)."""
    if sides == 1:
        return np.zeros(len(faces), np.int64)
    fn = plant.face_normals() if face_normals is None else face_normals
    facing = fn[faces] @ np.asarray(bb.normal, np.float64) >= 0.0
    own_front = facing if view == 0 else ~facing
    return np.where(own_front, 0, 1).astype(np.int64)


def interpolate_transfer(plant: Plant, coeffs_flat: np.ndarray, faces: np.ndarray, b1, b2, side) -> np.ndarray:
    """(N, K*C) transfer at barycentric points of faces, of the given transfer side per point."""
    vid = plant.faces[faces]  # (N, 3)
    w = np.stack([1.0 - b1 - b2, b1, b2], 1).astype(np.float32)
    vals = coeffs_flat[vid, side[:, None]]  # (N, 3, KC)
    return np.einsum("nk,nkc->nc", w, vals).astype(np.float32)


def resolve_sh(plant, bb, coeffs_flat, buf, sides, view, rounds=None, face_normals=None):
    """(T, K*C) float32 mean transfer over each texel's covered samples (0 where none)."""
    t = buf.face.shape[0]
    kc = coeffs_flat.shape[2]
    rounds = resolve_surface(buf) if rounds is None else rounds
    acc = np.zeros((t, kc), np.float32)
    total = np.zeros(t, np.int64)
    for rows, face, b1, b2, cnt in rounds:
        side = _face_sides(plant, bb, face, sides, view, face_normals)
        acc[rows] += interpolate_transfer(plant, coeffs_flat, face, b1, b2, side) * cnt[:, None]
        total[rows] += cnt
    return np.where(total[:, None] > 0, acc / np.maximum(total, 1)[:, None], 0.0).astype(np.float32)


def resolve_sun_surface(plant: Plant, bb: Billboard, buf: SampleBuffer, sides: int, view: int, rounds,
                        face_normals: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """(T, SUN_CHANNELS) float32 per texel: the mean of the unit normals of the surface seen from
    ``view`` (two-sided transfer: turned to the viewer's half-space; one-sided: the face's own),
    the mean translucency ratio ``ratio`` (M, 3) of its materials and the second moment E[n n^T]
    of those normals (6, model.SUN_MOMENTS), over the covered samples. The mean normal is not
    renormalised: max(0, m.s) is then the mean of the samples' max(0, n.s) wherever they all face
    the sun (renormalised, a texel of leaves 30 degrees either side of the sun read 1 / cos 30 =
    1.15 of their light). Where they straddle the sun's terminator the mean's cosine loses the
    light of the turned-away part (up to 5 % of the pine's and the oak's direct sun at the
    coarser mips); the moment gives the renderer the spread of n.s about m.s for that
    (docs/renderer.md, "The sun")."""
    t = buf.face.shape[0]
    acc = np.zeros((t, SUN_CHANNELS), np.float64)
    total = np.zeros(t, np.int64)
    toward = np.asarray(bb.normal, np.float64) * (1.0 if view == 0 else -1.0)
    for rows, face, _, _, cnt in rounds:
        n = face_normals[face].astype(np.float64)
        if sides == 2:
            n = np.where((n @ toward >= 0.0)[:, None], n, -n)
        acc[rows, :3] += n * cnt[:, None]
        acc[rows, 3:6] += ratio[plant.face_material[face]] * cnt[:, None]
        acc[rows, 6:] += normal_moments(n) * cnt[:, None]
        total[rows] += cnt
    out = acc / np.maximum(total, 1)[:, None]
    return out.astype(np.float32)


def surface_points(plant: Plant, face: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """(N, 3) world points on faces (N,) at barycentrics (weights of corners 1 and 2) b1, b2 (N,)."""
    c = plant.positions[plant.faces[face]]
    return (1.0 - b1 - b2)[:, None] * c[:, 0] + b1[:, None] * c[:, 1] + b2[:, None] * c[:, 2]


def _per_texel_transfer(plant, transfer, bb, buf, views, settings, rounds, face_normals=None):
    """Per-texel transfer at each covered texel's representative surface point.

    Returns {view: (T, K*C)} for the requested views (covered texels only, 0 elsewhere)."""
    t = buf.face.shape[0]
    s, k, c = transfer.coeffs.shape[1:]
    out = {v: np.zeros((t, k * c), np.float32) for v in views}
    if not rounds:
        return out
    rows, face, b1, b2, _ = rounds[0]
    pts = surface_points(plant, face, b1, b2)
    nrm = (plant.face_normals() if face_normals is None else face_normals)[face]
    ts = settings.transfer_settings if settings.transfer_settings is not None else _transfer_settings_for(transfer)
    # a texel's point casts a leaf vertex's rays (samples x the covered points that vertex stands for)
    ts = replace(ts, samples=int(ts.samples) * int(ts.covered_density), covered_density=1)
    per_point = np.asarray(transfer_at_points(plant, pts, nrm, ts, faces=face.astype(np.int64),
                                              vertex_transfer=transfer), np.float32)
    per_point = per_point.reshape(len(rows), per_point.shape[1], k * c)
    for v in views:
        side = np.minimum(_face_sides(plant, bb, face, s, v, face_normals), per_point.shape[1] - 1)
        out[v][rows] = per_point[np.arange(len(rows)), side]
    return out


def _transfer_settings_for(transfer: Transfer) -> TransferSettings:
    """A TransferSettings matching an existing Transfer's bands, samples and seed."""
    return TransferSettings(bands=transfer.bands, samples=transfer.samples, seed=transfer.seed,
                            covered_density=int(transfer.stats.get("covered_density", 1)))


# ----------------------------------------------------------------------------------------------


@dataclass
class _Timer:
    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + (t1 - t0)
        return t1


def _content_span(plant: Plant, bb: Billboard, grid: CellGrid, texels: np.ndarray, front_heights: np.ndarray,
                  alpha0: np.ndarray, settings: BakeSettings, tpm: float) -> float | None:
    """``relief.billboard_span`` of one billboard: its front surface's level-0 heights (per covered
    texel, ``texel_heights``) and its level-0 alpha (cell image), over its content rectangle."""
    heights = np.zeros(grid.texels, np.float32)
    heights[texels] = front_heights
    sl = (slice(grid.pad, grid.pad + grid.h), slice(grid.pad, grid.pad + grid.w))
    return billboard_span(heights.reshape(grid.cell_h, grid.cell_w)[sl], alpha0[sl], settings.alpha_cutoff, tpm)


def relief_slab(plant: Plant, cloud: BillboardCloud, grids, tpm: float, settings: BakeSettings,
                near_side: NearSide | None = None) -> float:
    """The slab (texels of level 0) the cloud's relief would span, before anything is baked:
    per billboard its front surface rasterised and resolved as the bake does, the level-0 heights
    and alpha of its content rectangle, ``relief.billboard_span``; their ``median_slab``. Equal to
    ``relief.slab_texels`` of the same bake with the relief kept (tests/bake/test_relief_slab.py)."""
    ss, spans = settings.supersample, []
    for bb, grid in zip(cloud.billboards, grids):
        texels, front, _ = rasterize_billboard(plant, bb, grid, max_fragments=settings.max_fragments,
                                               near_side=near_side)
        cov0 = np.zeros(grid.texels, np.float32)
        cov0[texels] = (front.face >= 0).sum(1) / float(ss * ss)
        cov0 = cov0.reshape(grid.cell_h, grid.cell_w)
        alpha0 = area_preserving_alpha(cov0, settings.alpha_cutoff) if settings.preserve_area else cov0
        spans.append(_content_span(plant, bb, grid, texels, texel_heights(plant, bb, resolve_surface(front), len(texels)),
                                   alpha0, settings, tpm))
    return median_slab(spans)


def bake_textures(plant: Plant, transfer: Transfer, cloud: BillboardCloud,
                  settings: BakeSettings | None = None, progress=None, reuse: dict | None = None) -> BakedTextures:
    """Bake colour + SH atlases with explicit mip chains for every billboard of ``cloud``.

    progress: optional callable(done, total) called after each billboard.
    reuse: a dict shared by the bakes of one plant (the level-of-detail chain's): the sun table's
    ray scene and backend are built once and kept there.
    Returns BakedTextures with placements[i] for cloud.billboards[i].
    """
    settings = settings or BakeSettings()
    settings.validate()
    _validate_inputs(plant, transfer, cloud)
    timer = _Timer()
    t_start = t0 = time.perf_counter()

    S, K, C = transfer.coeffs.shape[1:]
    KC = K * C
    coeffs_flat = np.ascontiguousarray(transfer.coeffs.reshape(len(transfer.coeffs), S, KC), np.float32)
    face_normals = plant.face_normals()
    L = settings.mip_levels
    align = 2 ** (L - 1)
    pad = settings.gutter // 2
    ss = settings.supersample
    cutoff = settings.alpha_cutoff
    need_back = S == 2 or settings.back_color != "never"
    # the sun's data: normal + ratio, then the interreflected part (zero without interreflection)
    KB = K * BOUNCE_COEFFS
    bounce = transfer.bounce if transfer.bounce is not None else np.zeros((len(transfer.coeffs), S, K, BOUNCE_COEFFS))
    bounce_flat = np.ascontiguousarray(np.asarray(bounce).reshape(len(transfer.coeffs), S, KB), np.float32)
    ratio = np.stack([transmission_ratio(m, "translucency" in transfer.effects) for m in plant.materials]) \
        if plant.materials else np.zeros((1, 3))
    NS = SUN_CHANNELS + KB
    # the colour weighted by the sky light each sample receives (pipeline.bake.lit_color); not with
    # per-texel transfer, whose SH is one point's, not the samples' mean the weights must match
    lit = None if settings.per_texel or not settings.lit_color else dc_weights(coeffs_flat, C)
    lit_dc = [k * C for k in range(K)]

    def lit_weight(bb, v):
        if lit is None:
            return None
        return lambda f, b: sample_weights(plant, lit[0], lit[1], f, b, _face_sides(plant, bb, f, S, v, face_normals))

    near_side = None
    if settings.near_side:
        one_sided = ~back_side_faces(plant, ratio)
        if one_sided.any():
            near_side = NearSide(plant.faces, one_sided, face_normals)
    # One stacked image per cell and level: [rgb front | rgb back | SH side 0 | SH side 1 |
    # sun + bounce side 0 | sun + bounce side 1].
    c_rgb_b = 3 if need_back else 0
    c_sh = 3 + c_rgb_b
    c_sun = c_sh + S * KC
    tpm, content, cells, grids = billboard_grids(plant, cloud, settings)
    t0 = timer.add("layout", t0)
    # [... | relief: front height, back height] (pipeline.bake.relief). "auto" decides before the
    # loop, so that neither the relief of a flat cloud nor the sun table of a relief one is ever
    # built: flat without a pass where fewer than half the billboards could span MIN_SLAB_TEXELS
    # at all (relief.flat_for_sure), else by the slab of a raster pass over the front surfaces
    # (relief_slab; about a tenth of the aspen's bake stage)
    bound_flat = settings.relief == "auto" and flat_for_sure(plant, cloud, tpm)
    slab_pre = relief_slab(plant, cloud, grids, tpm, settings, near_side) \
        if settings.relief == "auto" and not bound_flat else None
    t0 = timer.add("relief_slab", t0)
    relief_on = settings.relief == "always" or (slab_pre is not None and slab_pre >= MIN_SLAB_TEXELS)
    # each billboard's span, measured in the loop below where no pass measured them (the stats'
    # slab; where the bound decided, also the check that it was right)
    spans: list | None = [] if slab_pre is None and settings.relief != "never" else None
    NR = RELIEF_CHANNELS if relief_on else 0
    # [... | own sun visibility side 0 | side 1] (pipeline.bake.sun_table), when traced ("auto":
    # where the billboards are drawn flat, or their cloud is crowded)
    table_mode = settings.sun_table_mode()
    wanted = table_mode == "always" or (table_mode == "auto" and (
        not relief_on or crowded(cloud, plant.bounding_sphere_diameter())))
    table = wanted and "shadowing" in transfer.effects
    NV = SUN_TABLE_DIRECTIONS if table else 0
    c_vis = c_sun + S * NS
    c_rel = c_vis + S * NV
    n_ch = c_rel + NR
    rays = None
    if table:
        ts = settings.transfer_settings if settings.transfer_settings is not None else _transfer_settings_for(transfer)
        rays = reuse.get("sun_table_rays") if reuse is not None else None
        if rays is None:
            ray_scene = prepare_scene(plant, ts)
            rays = (ray_scene, make_backend(ray_scene, ts))
            if reuse is not None:
                reuse["sun_table_rays"] = rays
    grey = np.full(3, EMPTY_LINEAR_GREY, np.float32)
    positions, atlas_sizes = pack_cells(cells, settings.max_atlas_size, align)
    t0 = timer.add("pack", t0)

    # Atlas levels 0..L-1 per channel group: "rgb" = [front | back] linear colour, "sh<v>".
    groups = {"rgb": slice(0, c_sh)}
    if NR:
        groups["relief"] = slice(c_rel, c_rel + NR)
    for v in range(S):
        if NV:
            groups[f"sunvis{v}"] = slice(c_vis + v * NV, c_vis + (v + 1) * NV)
    for v in range(S):
        groups[f"sh{v}"] = slice(c_sh + v * KC, c_sh + (v + 1) * KC)
    for v in range(S):
        groups[f"sun{v}"] = slice(c_sun + v * NS, c_sun + v * NS + SUN_CHANNELS)
        groups[f"bounce{v}"] = slice(c_sun + v * NS + SUN_CHANNELS, c_sun + (v + 1) * NS)
    atl = []
    for (aw, ah) in atlas_sizes:
        dims = [(max(1, ah >> lev), max(1, aw >> lev)) for lev in range(L)]
        # levels the atlas keeps per group (the SH chain drops the colour's first log2(sh_scale)
        # levels, the bounce one more): the dropped ones are never assembled (None)
        total = int(math.ceil(math.log2(max(aw, ah)))) + 1 if settings.full_chain else L
        drop = min(SH_SCALES.index(settings.sh_scale), total - 1)
        half = drop + 1 if total > drop + 1 else drop
        # (the per-cell chain's last level is always kept: the atlas-wide tail continues from it)
        # the sun table at its scale (BakeSettings.table_scale: unset, one level coarser than the
        # bounce: its block's value is a mean of rays, which carries no detail finer than a few)
        coarse = min(int(math.log2(settings.table_scale())), total - 1)
        first = {g: min(0 if g in ("rgb", "relief") else half if g.startswith("bounce") else coarse if g.startswith("sunvis")
                        else drop, L - 1)
                 for g in groups}
        atl.append({
            "first": first, "drop": drop, "half": half,
            "img": {g: [np.empty(d + (sl.stop - sl.start,), np.float32) if lev >= first[g] else None
                        for lev, d in enumerate(dims)] for g, sl in groups.items()},
            "cov": [np.zeros(d, np.float32) for d in dims],
            "alpha": [np.zeros(d, np.float32) for d in dims],
            "inside": [np.zeros(d, bool) for d in dims],
            "sum": np.zeros(n_ch, np.float64),
            "count": 0,
        })
    # A billboard's channels go through the mip chain in parts, each from the level its groups
    # start at in the atlas: [colour], [SH, sun, bounce], [sun table], [relief]. Filling the
    # colour's finer levels for the lighting, which the atlas keeps from coarser ones only, was
    # most of the mip cost (the willow's mips with the table 16.5 -> 8.3 s from its part alone). The
    # colour part carries a copy of the SH's DC, which the lit colour is divided by at each of its
    # levels (divide_levels below).
    spec = [(0, c_sh, "rgb"), (c_sh, c_vis, "sh0"), (c_vis, c_rel, "sunvis0"), (c_rel, n_ch, "relief")]
    parts = [(lo, hi) for lo, hi, _ in spec if hi > lo]
    part_of = {g: next((k, slice(sl.start - lo, sl.stop - lo)) for k, (lo, hi) in enumerate(parts)
                       if lo <= sl.start < hi) for g, sl in groups.items()}
    part_first = [[lv["first"][g] for lo, hi, g in spec if hi > lo] for lv in atl]
    lit_sides = ((0, min(1, S - 1)) if need_back else (0,)) if lit is not None else ()
    dc_cols = [c_sh + v * KC + i for v in lit_sides for i in lit_dc]  # the copy's channels in the stack
    t0 = timer.add("allocate", t0)

    placements: list[AtlasPlacement] = []
    warnings: list[str] = []
    covered_texels = 0
    back_differs = False
    n_bb = len(cloud.billboards)
    for i, bb in enumerate(cloud.billboards):
        w, h = int(content[i, 0]), int(content[i, 1])
        a, cx, cy = (int(v) for v in positions[i])
        grid = grids[i]
        placements.append(AtlasPlacement(a, cx + pad, cy + pad, w, h))
        texels, front, back = rasterize_billboard(plant, bb, grid, max_fragments=settings.max_fragments,
                                                  near_side=near_side)
        t0 = timer.add("raster", t0)

        # Resolve only the covered texels (Tc rows), then scatter into the cell image.
        cov0 = np.zeros(grid.texels, np.float32)
        cov0[texels] = (front.face >= 0).sum(1) / float(ss * ss)
        covered_texels += len(texels)
        if len(bb.faces) and not len(texels):
            warnings.append(f"billboard {i}: no opaque texel (its faces are fully transparent or edge-on)")
        vals = np.zeros((len(texels), n_ch), np.float32)
        fallback = np.zeros(n_ch, np.float32)
        fallback[:3] = grey
        fallback[3:c_sh] = grey[:c_rgb_b]
        rounds = {0: resolve_surface(front), 1: resolve_surface(back) if need_back else None}
        vals[:, :3] = resolve_color(plant, front, weight=lit_weight(bb, 0))
        if need_back:
            vals[:, 3:6] = resolve_color(plant, back, weight=lit_weight(bb, min(1, S - 1)))
        t0 = timer.add("resolve_color", t0)
        bufs = {0: front, 1: back}
        if settings.per_texel:
            for v in range(S):
                sh = _per_texel_transfer(plant, transfer, bb, bufs[v], [v], settings, rounds[v], face_normals)[v]
                vals[:, c_sh + v * KC:c_sh + (v + 1) * KC] = sh
            t0 = timer.add("per_texel_transfer", t0)
        else:
            for v in range(S):
                vals[:, c_sh + v * KC:c_sh + (v + 1) * KC] = resolve_sh(
                    plant, bb, coeffs_flat, bufs[v], S, v, rounds[v], face_normals)
            t0 = timer.add("resolve_sh", t0)
        for v in range(S):
            o = c_sun + v * NS
            vals[:, o:o + SUN_CHANNELS] = resolve_sun_surface(plant, bb, bufs[v], S, v, rounds[v], face_normals, ratio)
            vals[:, o + SUN_CHANNELS:o + NS] = resolve_sh(plant, bb, bounce_flat, bufs[v], S, v, rounds[v], face_normals)
        t0 = timer.add("resolve_sun", t0)
        if rays is not None:
            blk = 2 ** atl[a]["first"]["sunvis0"]
            cw_ = grid.cell_w
            for v in range(S):
                # from the covered samples themselves, not a texel's mean point (which need not
                # lie on the covered surface)
                rows, col = np.nonzero(bufs[v].face >= 0)
                if not len(rows):
                    continue
                face = bufs[v].face[rows, col].astype(np.int64)
                b = bufs[v].bary[rows, col].astype(np.float64)
                pts = surface_points(plant, face, b[:, 0], b[:, 1])
                cell = texels[rows]
                block = (cell // cw_ // blk) * (cw_ // blk + 1) + (cell % cw_) // blk
                inv, vis = block_visibility(rays[0], rays[1], pts, face_normals[face], face, block,
                                             rays_per_direction=rays_per_block(blk), seed=i)
                per_texel = np.zeros((len(texels), NV), np.float32)
                per_texel[rows] = vis[inv]
                vals[:, c_vis + v * NV:c_vis + (v + 1) * NV] = per_texel
            t0 = timer.add("sun_table", t0)
        front_h = texel_heights(plant, bb, rounds[0], len(texels)) if NR or spans is not None else None
        if NR:
            vals[:, c_rel] = front_h
            # the back surface's (resolved here when the colour did not need it)
            vals[:, c_rel + 1] = texel_heights(plant, bb, rounds[1] if rounds[1] is not None
                                               else resolve_surface(back), len(texels))
            t0 = timer.add("relief", t0)
        vsel = plant.faces[np.asarray(bb.faces, np.int64)].ravel() if len(bb.faces) else slice(None)
        fsel = np.asarray(bb.faces, np.int64) if len(bb.faces) else slice(None)
        for v in range(S):
            fallback[c_sh + v * KC:c_sh + (v + 1) * KC] = coeffs_flat[vsel, v].mean(0)
            o = c_sun + v * NS
            fallback[o:o + 3] = np.asarray(bb.normal, np.float32) * (1.0 if v == 0 else -1.0)
            fallback[o + 3:o + 6] = ratio[plant.face_material[fsel]].mean(0)
            fallback[o + 6:o + SUN_CHANNELS] = normal_moments(fallback[None, o:o + 3])[0]
            fallback[o + SUN_CHANNELS:o + NS] = bounce_flat[vsel, v].mean(0)
            fallback[c_vis + v * NV:c_vis + (v + 1) * NV] = 1.0
        if lit is not None:  # the colour layers hold X = c w: so do their fallbacks
            for v, o in ((0, 0), (min(1, S - 1), 3))[:2 if need_back else 1]:
                fallback[o:o + 3] *= np.broadcast_to(fallback[c_sh + v * KC:c_sh + (v + 1) * KC][lit_dc] + lit[1], 3)
        del front, back, bufs, rounds
        stack = np.zeros((grid.texels, n_ch), np.float32)
        stack[texels] = vals

        ch_, cw_ = grid.cell_h, grid.cell_w
        img = stack.reshape(ch_, cw_, n_ch)  # in parts (above), the colour's with the DC's copy
        layers = [img[..., lo:hi] for lo, hi in parts]
        layers[0] = np.concatenate([layers[0], img[..., dc_cols]], -1)
        fbs = [fallback[lo:hi] for lo, hi in parts]
        fbs[0] = np.concatenate([fbs[0], fallback[dc_cols]])
        alphas, covs, chains = build_mip_chain(cov0.reshape(ch_, cw_), layers, L, cutoff, fbs,
                                               preserve_area=settings.preserve_area, first=part_first[a])
        for j in range(len(lit_sides)):  # the lit colour, divided by the DC's copy
            divide_levels(chains[0], slice(3 * j, 3 * j + 3), [c_sh + j * len(lit_dc) + i for i in range(len(lit_dc))],
                          lit[1])
        if spans is not None:
            spans.append(_content_span(plant, bb, grid, texels, front_h, alphas[0], settings, tpm))
        t0 = timer.add("mips", t0)

        dst = atl[a]
        for lev in range(L):
            y0, x0 = cy >> lev, cx >> lev
            hh, ww = alphas[lev].shape
            sl = (slice(y0, y0 + hh), slice(x0, x0 + ww))
            dst["cov"][lev][sl] = covs[lev]
            dst["alpha"][lev][sl] = alphas[lev]
            dst["inside"][lev][sl] = True
            for g in groups:
                if lev >= dst["first"][g]:
                    k, local = part_of[g]
                    dst["img"][g][lev][sl] = chains[k][lev][..., local]
        # For the atlas texels outside every cell: the mean of the cells (their smallest level).
        small = np.concatenate([c[L - 1][..., :hi - lo] for c, (lo, hi) in zip(chains, parts)], -1)
        dst["sum"] += small.sum((0, 1), dtype=np.float64)
        dst["count"] += small.shape[0] * small.shape[1]
        if need_back and not back_differs and cov0.any():
            m = cov0.reshape(ch_, cw_) > 0
            lvl0 = chains[0][0][m]
            back_differs = bool(np.abs(linear_to_srgb(lvl0[:, :3]) - linear_to_srgb(lvl0[:, 3:6])).max() > 2.0 / 255.0)
        t0 = timer.add("assemble", t0)
        if progress is not None:
            progress(i + 1, n_bb)

    keep_back = need_back and (settings.back_color == "always" or (settings.back_color == "auto" and back_differs))

    atlases = []
    for lv in atl:
        # the cells' mean values: for the texels outside every cell, and beyond the fill radius
        mean = (lv["sum"] / max(int(lv["count"]), 1)).astype(np.float32)
        # Texels outside every cell: the mean of the cells' values (defined, never sampled).
        for lev in range(L):
            inside = lv["inside"][lev]
            if not inside.all():
                for g, gsl in groups.items():
                    if lev >= lv["first"][g]:
                        np.copyto(lv["img"][g][lev], mean[gsl], where=~inside[..., None])
        del lv["inside"]
        t0 = timer.add("assemble", t0)
        if settings.full_chain:
            target = alpha_test_coverage(lv["alpha"][0], cutoff)
            cov = lv["cov"][-1]
            # lit colour: the tail averages X = colour x (DC + delta), divided again per level
            views = [(slice(0, 3), "sh0")] + ([(slice(3, 6), f"sh{min(1, S - 1)}")] if need_back else [])
            x = None
            if lit is not None:
                x = lv["img"]["rgb"][-1].copy()
                for cs, g in views:
                    x[..., cs] = multiply(x[..., cs], lv["img"][g][-1][..., lit_dc], lit[1])
            while cov.shape != (1, 1):
                prev = cov
                for g in groups:
                    img = x if g == "rgb" and x is not None else lv["img"][g][-1]
                    fallback = img.reshape(-1, img.shape[-1]).mean(0)  # for an all-empty level
                    cov, (img,) = downsample(prev, [img])
                    lv["img"][g].append(push_pull(img, cov > 0, fallback))
                if x is not None:
                    x = lv["img"]["rgb"][-1]
                    c = x.copy()
                    for cs, g in views:
                        c[..., cs] = divide(x[..., cs], lv["img"][g][-1][..., lit_dc], lit[1])
                    lv["img"]["rgb"][-1] = c
                lv["cov"].append(cov)
                lv["alpha"].append(scale_alpha(cov, coverage_preserving_scale(cov, target, cutoff)))
            t0 = timer.add("tail_mips", t0)
        if settings.transfer_fill_radius is not None:
            for lev, cov in enumerate(lv["cov"]):
                far = ~near_mask(cov > 0, int(settings.transfer_fill_radius))
                if far.any():
                    for g, gsl in groups.items():
                        if g not in ("rgb", "relief") and lev >= lv["first"][g]:
                            np.copyto(lv["img"][g][lev], mean[gsl], where=far[..., None])
            t0 = timer.add("fill_radius", t0)
        rgb, alpha = lv["img"]["rgb"], lv["alpha"]
        color = [np.concatenate([linear_to_srgb(c[..., :3]), al[..., None]], -1) for c, al in zip(rgb, alpha)]
        color_back = None
        if keep_back:
            color_back = [np.concatenate([linear_to_srgb(c[..., 3:6]), al[..., None]], -1) for c, al in zip(rgb, alpha)]
        drop, half = lv["drop"], lv["half"]
        sh = [lv["img"][f"sh{v}"][drop:] for v in range(S)]
        sun = [lv["img"][f"sun{v}"][drop:] for v in range(S)]
        bounce = [lv["img"][f"bounce{v}"][half:] for v in range(S)]
        # rounded to 1 / SUN_TABLE_QUANTUM (pipeline/model.py): what the files hold and the gain fit reads
        sun_vis = [[np.round(x * SUN_TABLE_QUANTUM) / SUN_TABLE_QUANTUM for x in lv["img"][f"sunvis{v}"][lv["first"]["sunvis0"]:]]
                   for v in range(S)] if NV else None
        relief = lv["img"]["relief"] if NR else None
        del lv["img"]
        atlases.append(Atlas(color=color, sh=sh, coverage_threshold=cutoff, color_back=color_back, sun=sun,
                             bounce=bounce, sun_visibility=sun_vis, relief=relief))
        t0 = timer.add("encode", t0)

    # the slab the baked front surfaces span: the pass's where it ran (the same spans,
    # tests/bake/test_relief_slab.py), else measured in the loop; 0 with the relief "never"
    slab = median_slab(spans) if spans is not None else (slab_pre or 0.0)
    if bound_flat and slab >= MIN_SLAB_TEXELS:  # only if most billboards had no covered texel
        warnings.append(f"the relief was left out by its bound, but the billboards span {slab:.2f} texels "
                        f"(>= {MIN_SLAB_TEXELS:g}): bake with --relief always to keep it")
    if rays is not None and atlases:
        # the table's gain by the angle between camera and sun, fitted against the plant
        # (pipeline.bake.sun_gain: the hot spot)
        gain = fit_gain(plant, cloud, rays[0], rays[1], partial(_table_at, cloud, placements, atlases), ts,
                        cache=reuse)
        for a in atlases:
            a.sun_gain = gain
        t0 = timer.add("sun_gain", t0)
    total_s = time.perf_counter() - t_start
    stats = _stats(atlases, placements, content, tpm, settings, covered_texels, timer, total_s, warnings)
    stats["relief_slab_texels"] = round(slab, 2)
    # how "auto" decided: by the corners' bound (no pass), or by the pass before the loop
    stats["relief_decided_by"] = ("bound" if bound_flat else "pass") if settings.relief == "auto" else "setting"
    stats["relief"] = bool(atlases and atlases[0].relief is not None)
    stats["sun_table"] = bool(atlases and atlases[0].sun_visibility is not None)
    return BakedTextures(
        atlases=atlases,
        placements=placements,
        texels_per_meter=float(tpm),
        bands=int(transfer.bands),
        sides=int(S),
        channels=int(K),
        gutter=int(settings.gutter),
        stats=stats,
    )


def _table_at(cloud: BillboardCloud, placements, atlases, b: int, side: int, pts: np.ndarray) -> np.ndarray:
    """(M, SUN_TABLE_DIRECTIONS) billboard b's baked sun table (level 0, nearest texel) at world
    points pts (M, 3) on its plane, side 0 its front; a one-sided asset's back reads its front's,
    as the renderer draws it (docs/renderer.md "Shading")."""
    pl = placements[b]
    atlas = atlases[pl.atlas]
    chain = atlas.sun_visibility[min(side, len(atlas.sun_visibility) - 1)]
    f = 2 ** (len(atlas.color) - len(chain))
    rows, cols = pl.texels_at(cloud.billboards[b], pts)
    img = chain[0]
    return img[np.clip((rows / f).astype(np.int64), 0, img.shape[0] - 1),
               np.clip((cols / f).astype(np.int64), 0, img.shape[1] - 1)]


def timer_parts(bakes) -> dict[str, float]:
    """The timers of one or more bakes (``BakedTextures.stats["seconds"]``) summed by name, seconds
    (the manifest's ``parts`` of the bake and lod stages, pipeline/job.py)."""
    out: dict[str, float] = {}
    for k, v in ((k, v) for b in bakes for k, v in (b.stats.get("seconds") or {}).items()):
        out[k] = round(out.get(k, 0.0) + float(v), 4)
    return out


def _stats(atlases, placements, content, tpm, settings, covered_texels, timer, total_s, warnings):
    def nbytes(levels):
        return int(sum(x.nbytes for x in levels)) if levels else 0

    per_atlas = []
    for a in atlases:
        sh_ch = a.sh[0][0].shape[-1] if a.sh else 0
        texels = int(sum(x.shape[0] * x.shape[1] for x in a.color))
        per_atlas.append({
            "size": list(a.size),
            "levels": a.levels,
            "sh_channels": int(sh_ch),
            "sides": len(a.sh),
            "color_back": a.color_back is not None,
            # In memory (float32) and as written (half-float EXR, uncompressed estimate).
            "bytes_float32": nbytes(a.color) + sum(nbytes(s) for s in a.sh) + nbytes(a.color_back),
            "bytes_half_estimate": texels * 2 * (4 * (1 + (a.color_back is not None)) + sh_ch * len(a.sh)),
        })
    content_texels = int((content[:, 0] * content[:, 1]).sum()) if len(content) else 0
    atlas_texels = int(sum(a.size[0] * a.size[1] for a in atlases))
    return {
        "billboards": len(placements),
        "atlases": per_atlas,
        "atlas_texels": atlas_texels,
        "content_texels": content_texels,
        "covered_texels": int(covered_texels),
        "fill_ratio": content_texels / atlas_texels if atlas_texels else 0.0,
        "texels_per_meter": float(tpm),
        "supersample": settings.supersample,
        "mip_levels_per_cell": settings.mip_levels,
        "gutter": settings.gutter,
        "per_texel": settings.per_texel,
        "bytes_float32": int(sum(p["bytes_float32"] for p in per_atlas)),
        "bytes_half_estimate": int(sum(p["bytes_half_estimate"] for p in per_atlas)),
        "seconds": {k: round(v, 4) for k, v in timer.seconds.items()},
        "seconds_total": round(total_s, 4),
        "warnings": warnings,
    }
