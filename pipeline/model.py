"""Artifacts passed between the stages: load -> cleanup -> transfer -> cluster -> bake -> export.

Every artifact is a plain dataclass over numpy arrays. Conventions used everywhere:

* World frame: right-handed, **Y up**, **metres** (loaders normalise glTF/USD/OBJ into this).
* Faces are triangles, counter-clockwise seen from the front; the geometric normal of face f is
  normalize(cross(p1 - p0, p2 - p0)).
* UVs are per corner (``uvs[f, k]`` is the UV of corner k of face f), V up (OpenGL convention:
  v=0 is the bottom row of the image).
* Colours: textures are straight-alpha (unassociated), colour channels sRGB-encoded, as stored
  in the source file. ``base_color`` factors are linear.
* SH: real spherical harmonics, index ``i = l*l + l + m`` for band l (0-based) and -l <= m <= l;
  "bands B" means l = 0..B-1, i.e. B*B coefficients (B=2 -> the paper's 4 coefficients).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

AlphaMode = Literal["OPAQUE", "MASK", "BLEND"]
Role = Literal["leaf", "bark"]

# Documented defaults (PROSPECT-like green leaf: reflectance 0.11-0.15 and transmittance
# 0.12-0.15 in green, red and blue much lower): reflectance and transmittance per
# linear RGB channel. Only the ratio transmittance/reflectance and the bounce albedo use them;
# the visible colour comes from the base-colour texture.
DEFAULT_LEAF_REFLECTANCE = (0.05, 0.13, 0.03)
DEFAULT_LEAF_TRANSMITTANCE = (0.04, 0.14, 0.02)
DEFAULT_BARK_ALBEDO = (0.20, 0.15, 0.10)
# SH coefficients kept of the interreflected transfer (bands 0 and 1): light that bounced is
# smooth in the sun's direction (Transfer.bounce, Atlas.sun)
BOUNCE_COEFFS = 4
SUN_CHANNELS = 12  # Atlas.sun: mean normal (3) + translucency ratio (3) + normals' second moment (6)
SUN_MOMENTS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # Atlas.sun[..., 6:12]: E[n_i n_j]

# Atlas.sun_visibility: the plant's own sun visibility toward SUN_TABLE_RINGS rings of
# SUN_TABLE_AZIMUTHS directions from SUN_TABLE_LOWEST degrees of elevation up, and the zenith
# (asset frame, +Y up; pipeline/bake/sun_table.py)
SUN_TABLE_RINGS = 5
SUN_TABLE_AZIMUTHS = 12
SUN_TABLE_LOWEST = 10.0
SUN_TABLE_DIRECTIONS = SUN_TABLE_RINGS * SUN_TABLE_AZIMUTHS + 1
# BakeSettings.sun_table_scale: the table's texel, in colour texels a side (a colour level's)
SUN_TABLE_SCALES = (2, 4, 8, 16, 32)
# the baked table (and so its files) holds its values rounded to multiples of 1 / SUN_TABLE_QUANTUM: a texel's value
# is a mean of 1-8 rays (multiples of 1/8 stay exact), the rounding (<= 0.008) is under their noise,
# and the filled texels' smooth values then compress: the willow's 4 x 4 table 39 -> 22 MB a side
SUN_TABLE_QUANTUM = 64
# Atlas.sun_gain: the table's gain in SUN_GAIN_BINS bins of the angle between camera and sun
# (0-180 degrees, bin centres; pipeline/bake/sun_gain.py)
SUN_GAIN_BINS = 12
# Atlas.sh's resolutions (BakeSettings.sh_scale): the lighting chains (SH, sun, bounce) start at
# the colour's level SH_SCALES.index(scale), at 1, 1/2 or 1/4 of its resolution.
SH_SCALES = (1, 2, 4)


def normal_moments(n: np.ndarray) -> np.ndarray:
    """(..., 3) normals -> (..., 6) their outer products n n^T in SUN_MOMENTS order (Atlas.sun)."""
    n = np.asarray(n)
    return np.stack([n[..., i] * n[..., j] for i, j in SUN_MOMENTS], -1)


@dataclass
class Material:
    """One surface material of a plant.

    texture: (H, W, 4) uint8 RGBA, straight alpha, sRGB colour, row 0 = top of the image
             (as read from the file), or None.
    base_color: (4,) float32 linear RGBA factor multiplied with the texture.
    reflectance / transmittance: (3,) float32 linear RGB (transmittance 0 for bark).
    """

    name: str
    base_color: np.ndarray = field(default_factory=lambda: np.ones(4, np.float32))
    texture: np.ndarray | None = None
    texture_path: str | None = None
    alpha_mode: AlphaMode = "OPAQUE"
    alpha_cutoff: float = 0.5
    double_sided: bool = False
    role: Role = "bark"
    reflectance: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_BARK_ALBEDO, np.float32))
    transmittance: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))

    @property
    def alpha_tested(self) -> bool:
        """True when rays and rasterisation must test the texture alpha against the cutoff."""
        return self.texture is not None and self.alpha_mode in ("MASK", "BLEND")

    @property
    def translucent(self) -> bool:
        return bool(np.any(np.asarray(self.transmittance) > 0.0))

    def alpha_at(self, uv: np.ndarray) -> np.ndarray:
        """(N,) float32 alpha the alpha test uses (nearest texel x base alpha) at (N, 2) UVs."""
        a = np.full(len(uv), float(self.base_color[3]), np.float32)
        if self.texture is not None and self.texture.ndim == 3 and self.texture.shape[2] >= 4:
            a *= texel_lookup(self.texture, uv)[:, 3].astype(np.float32) / 255.0
        return a

    def opaque_at(self, uv: np.ndarray) -> np.ndarray:
        """(N,) bool: a fragment at these UVs passes the alpha test (always, if not alpha-tested)."""
        if not self.alpha_tested:
            return np.ones(len(uv), bool)
        return self.alpha_at(uv) >= float(self.alpha_cutoff)


def texel_lookup(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texel of an (H, W, C) uint8 texture (row 0 = top) at (N, 2) UVs, V up, repeat."""
    th, tw = texture.shape[:2]
    u = uv[:, 0] - np.floor(uv[:, 0])
    v = uv[:, 1] - np.floor(uv[:, 1])
    col = np.minimum((u * tw).astype(np.int64), tw - 1)
    row = np.minimum(((1.0 - v) * th).astype(np.int64), th - 1)
    return texture[row, col]


def first_corner(faces: np.ndarray, n_vertices: int, face_keys: np.ndarray | None = None) -> np.ndarray:
    """(V,) int64: per vertex, the first face corner that uses it, 3 * face key + corner (the key
    of face f is ``face_keys[f]`` (F,) or f itself). A vertex no face uses gets one past every
    corner plus its own index, so it sorts after them in its order. The cleanup numbers vertices
    by it and the transfer names its sample points by it (pipeline/transfer/points.py)."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    fk = np.arange(len(f), dtype=np.int64) if face_keys is None else np.asarray(face_keys, np.int64)
    corner = (3 * fk[:, None] + np.arange(3)[None, :]).ravel()
    none = np.iinfo(np.int64).max
    first = np.full(int(n_vertices), none, np.int64)
    np.minimum.at(first, f.ravel(), corner)
    free = first == none
    first[free] = int(corner.max(initial=-1)) + 1 + np.flatnonzero(free)
    return first


@dataclass
class Plant:
    """A triangle mesh with materials, in the normalised world frame (Y up, metres).

    positions: (V, 3) float64 metres.
    faces: (F, 3) int32 vertex indices.
    uvs: (F, 3, 2) float32 per-corner texture coordinates (zeros when the source has none).
    face_material: (F,) int32 index into ``materials``.
    double_sided: (F,) bool; a face flagged double-sided is seen (and transfers light) from both
        sides. Cleanup merges a card and its reversed twin into one face flagged so.
    leaf_id: (F,) int32 id of the leaf card (connected leaf component) a face belongs to, -1 for
        bark; clustering never splits a leaf id across billboards. Filled by cleanup.
    source_face: (F,) int64 index of each face among the loaded mesh's faces (cleanup keeps it
        while it drops faces); None: the faces are the loaded ones. The transfer keys its
        per-point random numbers on it (pipeline/transfer/points.py ``sample_keys``), so a weld or a dropped face elsewhere
        does not re-draw every later point's directions.
    """

    name: str
    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_material: np.ndarray
    materials: list[Material]
    double_sided: np.ndarray | None = None
    leaf_id: np.ndarray | None = None
    source_face: np.ndarray | None = None
    source: Path | None = None
    source_sha256: str | None = None
    source_up_axis: str = "Y"
    source_meters_per_unit: float = 1.0
    cleanup_report: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        f = len(self.faces)
        if self.double_sided is None:
            self.double_sided = np.array(
                [self.materials[m].double_sided for m in self.face_material], bool
            ).reshape(f)
        if self.leaf_id is None:
            self.leaf_id = np.full(f, -1, np.int32)

    def face_keys(self) -> np.ndarray:
        """(F,) int64 ``source_face``, or the face indices where the faces are the loaded ones."""
        if self.source_face is None:
            return np.arange(self.n_faces, dtype=np.int64)
        keys = np.asarray(self.source_face, np.int64)
        if keys.shape != (self.n_faces,):
            raise ValueError(f"source_face has shape {keys.shape} for {self.n_faces} faces "
                             "(faces were replaced without it)")
        return keys

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    @property
    def n_vertices(self) -> int:
        return int(len(self.positions))

    def face_normals(self) -> np.ndarray:
        """(F, 3) float64 unit geometric normals (zero rows for degenerate faces)."""
        p = self.positions[self.faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)

    def face_areas(self) -> np.ndarray:
        """(F,) float64 triangle areas in m^2."""
        p = self.positions[self.faces]
        return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)

    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corner."""
        return np.stack([self.positions.min(0), self.positions.max(0)])

    def bounding_sphere_diameter(self) -> float:
        lo, hi = self.bounds()
        return float(np.linalg.norm(hi - lo))

    def is_leaf_face(self) -> np.ndarray:
        """(F,) bool: face uses a material whose role is leaf."""
        roles = np.array([m.role == "leaf" for m in self.materials], bool)
        return roles[self.face_material]


def effect_names(shadowing: bool, translucency: bool, interreflection: bool) -> list[str]:
    """The effects switched on, by name, in the one order every report and asset uses."""
    return [n for n, on in (("shadowing", shadowing), ("translucency", translucency),
                            ("interreflection", interreflection)) if on]


@dataclass
class EffectPlan:
    """What a bake simulates, each decision with its reason (see pipeline/plan.py)."""

    shadowing: bool = True
    translucency: bool = True
    interreflection: bool = False
    bounces: int = 0
    two_sided: bool = True
    bands: int = 3
    samples: int = 1024
    covered_density: int = 1  # covered transfer points per leaf vertex, ``samples`` rays each
    per_texel: bool = False
    sun: Literal["shadow_map", "none"] = "shadow_map"
    reasons: dict[str, str] = field(default_factory=dict)
    forced: list[str] = field(default_factory=list)

    def effects(self) -> list[str]:
        return effect_names(self.shadowing, self.translucency, self.interreflection and self.bounces > 0)

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


@dataclass
class Transfer:
    """SH transfer of the original plant, per vertex of the cleaned mesh.

    coeffs: (V, S, K, C) float32. S = 2 sides (0 = front, +n side; 1 = back, -n side) or 1 when
        no face has a back side (no double-sided or translucent leaf); K = 3 linear RGB channels
        (or 1 when every effect is colour-neutral); C = bands**2 SH coefficients.
    Relit exitant radiance of side s, channel k, for a sky with SH coefficients L[k, c] is
        base_color_linear[k] * max(0, sum_c L[k, c] * coeffs[v, s, k, c])
    i.e. the transfer already contains the 1/pi of the diffuse BRDF, the cosine, visibility,
    translucency (scaled by transmittance/reflectance) and interreflection, but not the albedo
    shown by the colour texture.
    bounce: (V, S, K, BOUNCE_COEFFS) float32 or None: the interreflected part of ``coeffs`` (what
        the last bounce gathered), in its first BOUNCE_COEFFS = 4 coefficients (bands 0 and 1,
        zero where the transfer has fewer). None without interreflection. The renderer shades
        the direct sun itself (exact cosine, shadow map) and adds E * bounce(w_sun) for the sun's
        light that reached the point off other leaves (docs/renderer.md, "The sun").
    stats: rays cast, seconds per phase, rays/s, device, standard error estimate, ...
    """

    coeffs: np.ndarray
    bands: int
    effects: list[str]
    samples: int
    seed: int = 0
    backend: str = "opencl"
    stats: dict[str, Any] = field(default_factory=dict)
    bounce: np.ndarray | None = None

    @property
    def sides(self) -> int:
        return int(self.coeffs.shape[1])

    @property
    def channels(self) -> int:
        return int(self.coeffs.shape[2])


@dataclass
class Billboard:
    """One textured plane of the cloud.

    normal: (3,) unit plane normal (front side); plane is dot(normal, x) = offset.
    origin: (3,) world position of the rectangle's corner (u=0, v=0), on the plane.
    axis_u, axis_v: (3,) orthonormal in-plane axes; cross(axis_u, axis_v) = normal.
    size: (2,) rectangle extent along axis_u and axis_v in metres.
    faces: (n,) int32 plant faces carried (projected onto this plane).
    max_error: largest distance (m) of a carried face's vertex to the plane.
    coverage: fraction of the rectangle area covered by the projected faces (0..1).
    """

    normal: np.ndarray
    offset: float
    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    size: np.ndarray
    faces: np.ndarray
    max_error: float
    coverage: float = 0.0

    def corners(self) -> np.ndarray:
        """(4, 3) corners in order (0,0), (1,0), (1,1), (0,1) of the (u, v) rectangle."""
        u = self.axis_u * self.size[0]
        v = self.axis_v * self.size[1]
        o = self.origin
        return np.stack([o, o + u, o + u + v, o + v])


@dataclass
class BarkMesh:
    """Simplified bark kept as a mesh. Same conventions as Plant; transfer per vertex.

    positions (V,3), faces (F,3), uvs (F,3,2), face_material (F,), coeffs (V,S,K,C) or None.
    """

    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_material: np.ndarray
    coeffs: np.ndarray | None = None


@dataclass
class BillboardCloud:
    """The clustered plant.

    billboards: the planes; bark_faces: (n,) int32 plant faces kept as a mesh (not billboarded);
    bark_mesh: their simplified version (filled by the cluster stage when bark is 'mesh').
    Every plant face is in exactly one billboard's faces or in bark_faces.
    stats: billboards, triangles_in, triangles_out, max_error, mean_error, texture_area_m2, ...
    """

    billboards: list[Billboard]
    bark_faces: np.ndarray
    bark_mesh: BarkMesh | None
    epsilon: float
    stats: dict[str, Any] = field(default_factory=dict)

    def card_area(self) -> float:
        """Summed rectangle area of the cards, m^2."""
        return float(sum(float(b.size[0]) * float(b.size[1]) for b in self.billboards))


@dataclass
class AtlasPlacement:
    """Where billboard i lives: atlas index and the texel rectangle at level 0 (x, y, w, h),
    x to the right, y down from the top row of the image; the billboard's (u, v) = (0, 0) corner
    maps to texel corner (x, y + h) (bottom-left), u to the right, v up."""

    atlas: int
    x: int
    y: int
    w: int
    h: int

    def texels_at(self, billboard: "Billboard", points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) (M,) float64 level-0 texel coordinates of world points (M, 3) on the
        billboard's plane: its rectangle spans the placement's w x h texels, as the quads' st
        do (pipeline/export/usd_asset.py)."""
        d = np.asarray(points, np.float64) - billboard.origin
        u = (d @ billboard.axis_u) / float(billboard.size[0])
        v = (d @ billboard.axis_v) / float(billboard.size[1])
        return self.y + self.h * (1.0 - v), self.x + self.w * u


@dataclass
class Atlas:
    """One texture atlas with its explicit mip chains (level 0 first, each half the size).

    color: list of (H_l, W_l, 4) float32, straight alpha, sRGB-encoded colour in [0, 1]; alpha is
        the coverage-preserving alpha of that level.
    sh: per side a list of levels, each (H_l, W_l, K*C) float32 linear SH transfer (channel
        order k-major: channel index k*C + c), filled under empty texels within the bake's
        transfer fill radius of a covered texel, one constant beyond (never sampled). The chain is the
        colour's from level len(color) - len(sh) on: 0 (full resolution), 1 (half) or 2 (a
        quarter: the default preset's, light being smoother than leaf edges; SH_SCALES); the same
        (u, v) samples both.
    coverage_threshold: the alpha-test cutoff the alpha mips were built for.
    sun: per side a list of levels (the SH chain's), each (H_l, W_l, SUN_CHANNELS) float32: the
        mean of the unit normals of the surface seen from that side (length <= 1, not renormalised:
        pipeline.bake.stage.resolve_sun_surface; asset frame, pointing to the
        viewer's half-space; 3), its translucency ratio tau/rho per RGB channel (3) and the second
        moment E[n n^T] of those normals (6, in SUN_MOMENTS order: xx, yy, zz, xy, xz, yz), so a
        texel's spread of normals about the sun's terminator is lit as its leaves are (the renderer's
        E|n.s| from the mean and variance of n.s; docs/renderer.md, "The sun"). Assets written with
        6 channels read back with E[n n^T] = m m^T: no spread, the mean normal's rule.
    bounce: per side a list of levels, each (H_l, W_l, K*BOUNCE_COEFFS) float32: the
        interreflected transfer (Transfer.bounce, channel k-major), the SH chain from its level 1
        on (half the SH's resolution: light that bounced is smooth over the crown; the SH chain
        itself when it has one level). sun and bounce are None when the bake had no sun data
        (assets before it: the renderer falls back to T(w_sun)).
    sun_visibility: per side a list of levels (the bounce chain's), each (H_l, W_l,
        SUN_TABLE_DIRECTIONS) float32 in [0, 1]: the fraction of the surface seen from that side
        that the plant itself leaves lit from each direction of ``pipeline.bake.sun_table``,
        traced against the original plant (docs/renderer.md, "The billboards' own sun shadow").
        None: the plant's own sun shadow comes from the shadow map (no self-shadowing in the
        transfer, or assets baked before it).
    sun_gain: (SUN_GAIN_BINS,) float32 or None, with ``sun_visibility``: the table's gain by the
        angle between camera and sun, the plant's seen lit fraction over the table's at what
        the billboards show (``pipeline.bake.sun_gain``: the hot spot). None: the table alone.
    relief: list of levels (the colour's chain), each (H_l, W_l, 2) float32: the height (m, asset
        frame, along the billboard's normal from its plane) of the surface seen from the front
        (channel 0) and from the back (channel 1), the covered samples' mean, push-pull filled
        under empty texels (``pipeline.bake.relief``). None: flat billboards (assets before it).
    """

    color: list[np.ndarray]
    sh: list[list[np.ndarray]]
    coverage_threshold: float = 0.5
    color_back: list[np.ndarray] | None = None  # only when the back's colour differs
    sun: list[list[np.ndarray]] | None = None
    bounce: list[list[np.ndarray]] | None = None
    sun_visibility: list[list[np.ndarray]] | None = None
    sun_gain: np.ndarray | None = None
    relief: list[np.ndarray] | None = None

    @property
    def size(self) -> tuple[int, int]:
        h, w = self.color[0].shape[:2]
        return (w, h)

    @property
    def levels(self) -> int:
        return len(self.color)


@dataclass
class BakedTextures:
    """Output of the bake stage. placements[i] belongs to cloud.billboards[i]."""

    atlases: list[Atlas]
    placements: list[AtlasPlacement]
    texels_per_meter: float
    bands: int
    sides: int
    channels: int
    gutter: int
    stats: dict[str, Any] = field(default_factory=dict)
