"""Hard cases of issue 11 as plant files on disk, plus the tiny OBJ / GLB writers that make them.

Each ``HardCase`` writes one plant file (OBJ+MTL+PNG or GLB) into a folder and says what it
guards against (``guards``), whether the pipeline must reject it with a clear ``InputError``
(``rejects``: a fragment of the message) or bake it, and any stage setting or lighting it needs.
The writers are our own (not ``pipeline.examples.generate``) so that broken data -- NaN, Inf, reversed
normals, missing UVs -- reaches the loaders exactly as a broken file from a plant library would,
and so that coordinates far from the origin keep all their digits (``%.17g``).

Geometry is kept tiny (a few leaf cards and a bark stick, < 100 triangles) so every case runs
every stage in about a second. Units: metres, Y up.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.examples.glb import glb_bytes, png_bytes

# ---------------------------------------------------------------------------------------------
# mesh description and textures


@dataclass
class MaterialSpec:
    """name; texture (H, W, 4) uint8 straight alpha or None; the OBJ writer names the same PNG
    in map_Kd and map_d (alpha-tested cut-out) when ``cutout``; glTF alpha mode / cutoff."""

    name: str
    texture: np.ndarray | None = None
    cutout: bool = True
    kd: tuple[float, float, float] = (1.0, 1.0, 1.0)
    alpha_mode: str = "MASK"
    alpha_cutoff: float = 0.5
    double_sided: bool = True

    @property
    def base_color(self) -> tuple[float, float, float, float]:
        """glTF baseColorFactor: Kd with opaque alpha."""
        return (*self.kd, 1.0)


@dataclass
class MeshSpec:
    """positions (V, 3) float64; faces (F, 3) int; uvs (F, 3, 2) per corner or None (no vt /
    TEXCOORD_0 written); normals (V, 3) per vertex or None (no vn / NORMAL written);
    face_material (F,) index into materials."""

    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None
    face_material: np.ndarray
    materials: list[MaterialSpec]
    normals: np.ndarray | None = None

    def copy(self) -> "MeshSpec":
        return MeshSpec(self.positions.copy(), self.faces.copy(),
                        None if self.uvs is None else self.uvs.copy(), self.face_material.copy(),
                        list(self.materials), None if self.normals is None else self.normals.copy())

    def face_normals(self) -> np.ndarray:
        p = self.positions[self.faces]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)

    def vertex_normals(self) -> np.ndarray:
        """Area-weighted vertex normals (what a DCC tool would write), unit, +Y for unused."""
        p = self.positions[self.faces]
        wn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        acc = np.zeros_like(self.positions)
        for k in range(3):
            np.add.at(acc, self.faces[:, k], wn)
        ln = np.linalg.norm(acc, axis=1, keepdims=True)
        return np.where(ln > 0, acc / np.where(ln > 0, ln, 1.0), [0.0, 1.0, 0.0])


def leaf_texture(n: int = 16, alpha: str | int = "ellipse", seed: int = 0) -> np.ndarray:
    """(n, n, 4) uint8 green leaf; alpha "ellipse" (255 inside, 0 outside), "opaque" (255),
    "transparent" (0) or an int written to every texel."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((n, n, 4), np.uint8)
    tex[..., 0] = rng.integers(30, 80, (n, n))
    tex[..., 1] = rng.integers(110, 200, (n, n))
    tex[..., 2] = rng.integers(20, 50, (n, n))
    if alpha == "ellipse":
        yy, xx = (np.mgrid[0:n, 0:n] + 0.5) / n - 0.5
        tex[..., 3] = np.where((xx / 0.48) ** 2 + (yy / 0.36) ** 2 <= 1.0, 255, 0)
    elif alpha == "opaque":
        tex[..., 3] = 255
    elif alpha == "transparent":
        tex[..., 3] = 0
    else:
        tex[..., 3] = int(alpha)
    return tex


def bark_material() -> MaterialSpec:
    return MaterialSpec("bark", None, cutout=False, kd=(0.35, 0.25, 0.15), alpha_mode="OPAQUE",
                        double_sided=False)


def leaf_material(alpha: str | int = "ellipse", cutoff: float = 0.5) -> MaterialSpec:
    return MaterialSpec("leaf", leaf_texture(alpha=alpha), cutout=True, alpha_mode="MASK",
                        alpha_cutoff=cutoff, double_sided=True)


CARD_UV = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], np.float32)


def card(centre, u, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quad card: corners (4, 3) = centre -u -v, +u -v, +u +v, -u +v; faces (2, 3); uvs (2, 3, 2).
    Its front (CCW) normal is along cross(u, v)."""
    c, u, v = (np.asarray(x, np.float64) for x in (centre, u, v))
    p = np.stack([c - u - v, c + u - v, c + u + v, c - u + v])
    return p, np.array([[0, 1, 2], [0, 2, 3]]), CARD_UV.copy()


def stick(base, top, radius: float, sides: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed prism from ``base`` to ``top`` (bark): positions, outward faces, zero UVs."""
    base, top = np.asarray(base, float), np.asarray(top, float)
    axis = top - base
    axis /= np.linalg.norm(axis)
    a = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    t = 2 * np.pi * np.arange(sides) / sides
    ring = radius * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    p = np.concatenate([base + ring, top + ring, [base, top]])
    faces = []
    for i in range(sides):
        j = (i + 1) % sides
        faces += [[i, j, sides + j], [i, sides + j, sides + i]]
        faces += [[2 * sides, j, i], [2 * sides + 1, sides + i, sides + j]]
    return p, np.array(faces), np.zeros((len(faces), 3, 2), np.float32)


def assemble(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]],
             materials: list[MaterialSpec]) -> MeshSpec:
    """MeshSpec from (positions, faces, uvs, material index) parts."""
    pos, faces, uvs, fm = [], [], [], []
    off = 0
    for p, f, uv, m in parts:
        pos.append(np.asarray(p, np.float64))
        faces.append(np.asarray(f, np.int64) + off)
        uvs.append(np.asarray(uv, np.float32))
        fm.append(np.full(len(f), m, np.int64))
        off += len(p)
    return MeshSpec(np.concatenate(pos), np.concatenate(faces), np.concatenate(uvs),
                    np.concatenate(fm), materials)


def base_plant(n_cards: int = 6, seed: int = 0, bark: bool = True,
               leaf: MaterialSpec | None = None) -> MeshSpec:
    """A tiny plant ~1 m tall: a bark stick and ``n_cards`` leaf cards (0.1-0.15 m) around it in
    random orientations, separated so no two intersect."""
    rng = np.random.default_rng(seed)
    parts = []
    mats = [leaf or leaf_material()]
    for i in range(n_cards):
        ang = 2 * np.pi * i / n_cards
        centre = np.array([0.25 * np.cos(ang), 0.45 + 0.5 * i / max(n_cards - 1, 1), 0.25 * np.sin(ang)])
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        half = rng.uniform(0.1, 0.15)
        parts.append((*card(centre, q[:, 0] * half, q[:, 1] * half * 0.7), 0))
    if bark:
        mats.append(bark_material())
        parts.append((*stick([0, 0, 0], [0, 1.0, 0], 0.02), 1))
    return assemble(parts, mats)


# ---------------------------------------------------------------------------------------------
# writers


def _g(x: float) -> str:
    """Full-precision number as OBJ text; NaN / Inf as 'nan' / 'inf' (what broken exporters write)."""
    return repr(float(x))


def write_obj(mesh: MeshSpec, path: Path) -> Path:
    """OBJ + MTL (+ one PNG per textured material): v with 17 significant digits, vt per corner
    (when ``mesh.uvs``), vn per vertex (when ``mesh.normals``), faces grouped by usemtl."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stem = path.stem
    mtl = []
    for m in mesh.materials:
        mtl += [f"newmtl {m.name}", "Kd " + " ".join(f"{c:.6f}" for c in m.kd)]
        if m.texture is not None:
            png = f"{stem}_{m.name}.png"
            path.with_name(png).write_bytes(png_bytes(m.texture))
            mtl.append(f"map_Kd {png}")
            if m.cutout:
                mtl.append(f"map_d {png}")
    path.with_suffix(".mtl").write_text("\n".join(mtl) + "\n")

    lines = [f"# hard case {stem}", f"mtllib {stem}.mtl"]
    lines += [f"v {_g(x)} {_g(y)} {_g(z)}" for x, y, z in mesh.positions]
    if mesh.normals is not None:
        lines += [f"vn {_g(x)} {_g(y)} {_g(z)}" for x, y, z in mesh.normals]
    if mesh.uvs is not None:
        lines += [f"vt {_g(u)} {_g(v)}" for u, v in mesh.uvs.reshape(-1, 2)]
    for mi, m in enumerate(mesh.materials):
        sel = np.flatnonzero(mesh.face_material == mi)
        if not len(sel):
            continue
        lines.append(f"usemtl {m.name}")
        for f in sel:
            corners = []
            for k in range(3):
                v = int(mesh.faces[f, k]) + 1
                vt = f"{3 * f + k + 1}" if mesh.uvs is not None else ""
                vn = f"/{v}" if mesh.normals is not None else ""
                corners.append(f"{v}/{vt}{vn}" if (vt or vn) else f"{v}")
            lines.append("f " + " ".join(corners))
    path.write_text("\n".join(lines) + "\n")
    return path


def write_glb(mesh: MeshSpec, path: Path) -> Path:
    """Binary glTF 2.0 by the project's writer (pipeline.examples.glb), un-welded: one primitive
    per material with 3 vertices per face; NORMAL / TEXCOORD_0 only when given; non-finite
    values reach the file as they are (accessor min/max skip them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(glb_bytes(mesh.positions, mesh.faces, mesh.face_material, mesh.materials,
                               uvs=mesh.uvs, normals=mesh.normals, weld=False, name=path.stem,
                               generator="plantbake hard cases"))
    return path


def write_mesh(mesh: MeshSpec, path: Path) -> Path:
    return write_glb(mesh, path) if Path(path).suffix.lower() == ".glb" else write_obj(mesh, path)


# ---------------------------------------------------------------------------------------------
# the cases


@dataclass
class HardCase:
    """name; guards: the failure it guards against; make() -> MeshSpec; suffix of the file;
    rejects: None (must bake through every stage) or a fragment of the expected InputError
    message (lower case); transfer: TransferSettings overrides; sun: (3,) direction to the sun
    for the render (None: the scene's default daylight); visible: something must cover pixels
    in the render; notes: extra expectations a test may check."""

    name: str
    guards: str
    make: Callable[[], MeshSpec]
    suffix: str = ".obj"
    rejects: str | None = None
    transfer: dict[str, Any] = field(default_factory=dict)
    sun: tuple[float, float, float] | None = None
    sun_irradiance: float = 100.0
    visible: bool = True

    def write(self, folder: Path) -> Path:
        return write_mesh(self.make(), Path(folder) / f"{self.name}{self.suffix}")


def _zero_area_and_slivers() -> MeshSpec:
    m = base_plant(4, seed=1)
    p0 = np.array([[0.4, 0.6, 0.0], [0.5, 0.6, 0.0], [0.6, 0.6, 0.0]])  # collinear: zero area
    p1 = np.array([[0.4, 0.8, 0.1], [0.5, 0.8, 0.1]])  # second triangle repeats a vertex index
    p2 = np.array([[0.0, 0.7, 0.4], [0.3, 0.7, 0.4], [0.15, 0.7 + 1e-7, 0.4]])  # sliver, aspect 1e-6
    p3 = np.array([[0.0, 0.9, -0.4], [0.2, 0.9, -0.4], [0.1, 0.9 + 1e-12, -0.4]])  # needle: area 1e-13 m^2
    v = len(m.positions)
    extra_f = np.array([[v, v + 1, v + 2], [v + 3, v + 4, v + 3], [v + 5, v + 6, v + 7],
                        [v + 8, v + 9, v + 10]])
    m.positions = np.concatenate([m.positions, p0, p1, p2, p3])
    m.faces = np.concatenate([m.faces, extra_f])
    m.uvs = np.concatenate([m.uvs, np.tile(CARD_UV[:1], (4, 1, 1))])
    m.face_material = np.concatenate([m.face_material, [0, 0, 0, 1]])
    return m


def _duplicated_and_coincident() -> MeshSpec:
    m = base_plant(4, seed=2)
    # the same face indices twice (exact duplicate) ...
    dup = m.faces[:2]
    # ... and a coincident copy of card 1 with its own vertices (welding makes it a duplicate)
    p = m.positions[m.faces[2:4]].reshape(-1, 3)
    v = len(m.positions)
    m.positions = np.concatenate([m.positions, p])
    m.faces = np.concatenate([m.faces, dup, np.arange(v, v + 6).reshape(2, 3)])
    m.uvs = np.concatenate([m.uvs, m.uvs[:2], m.uvs[2:4]])
    m.face_material = np.concatenate([m.face_material, [0, 0, 0, 0]])
    return m


def _double_sided_pairs() -> MeshSpec:
    m = base_plant(4, seed=3)
    leaf = np.flatnonzero(m.face_material == 0)
    twin = m.faces[leaf][:, ::-1]  # reversed winding: the back face of every card
    m.faces = np.concatenate([m.faces, twin])
    m.uvs = np.concatenate([m.uvs, m.uvs[leaf][:, ::-1]])
    m.face_material = np.concatenate([m.face_material, m.face_material[leaf]])
    return m


def _non_manifold_fan() -> MeshSpec:
    m = base_plant(2, seed=4)
    # five leaf triangles sharing one edge (a "book" of pages), plus a bow-tie vertex
    a, b = np.array([0.0, 0.5, 0.3]), np.array([0.0, 0.7, 0.3])
    pages = [a, b] + [a + 0.5 * (b - a) + 0.12 * np.array([np.cos(t), 0, np.sin(t)])
                      for t in np.linspace(0, 2 * np.pi, 5, endpoint=False)]
    v = len(m.positions)
    fan = [[v, v + 1, v + 2 + i] for i in range(5)]
    c = np.array([0.3, 0.9, -0.2])
    bow = [c, c + [0.1, 0.05, 0], c + [0.1, -0.05, 0], c + [-0.1, 0.05, 0.01], c + [-0.1, -0.05, 0.01]]
    w = v + len(pages)
    bow_f = [[w, w + 1, w + 2], [w, w + 3, w + 4]]
    m.positions = np.concatenate([m.positions, pages, bow])
    m.faces = np.concatenate([m.faces, fan, bow_f])
    m.uvs = np.concatenate([m.uvs, np.tile(CARD_UV[:1], (7, 1, 1))])
    m.face_material = np.concatenate([m.face_material, np.zeros(7, np.int64)])
    return m


def _inverted_normals() -> MeshSpec:
    m = base_plant(6, seed=5)
    # half the cards wound the other way, and every written normal opposite the winding
    leaf = np.flatnonzero(m.face_material == 0)
    flip = leaf[: len(leaf) // 2]
    m.faces[flip] = m.faces[flip][:, ::-1]
    m.uvs[flip] = m.uvs[flip][:, ::-1]
    # the bark stick inside out
    bark = np.flatnonzero(m.face_material == 1)
    m.faces[bark] = m.faces[bark][:, ::-1]
    m.normals = -m.vertex_normals()
    return m


def _missing_uvs() -> MeshSpec:
    m = base_plant(5, seed=6)
    m.uvs = None  # textured, alpha-tested leaves but no vt at all: every corner samples uv (0, 0)
    return m


def _moved(offset: float = 0.0, scale: float = 1.0, seed: int = 7) -> Callable[[], MeshSpec]:
    def make() -> MeshSpec:
        m = base_plant(6, seed=seed)
        m.positions = m.positions * scale + offset
        return m
    return make


def _coplanar() -> MeshSpec:
    # every face in the plane z = 0.2: leaf cards side by side and a flat "bark" strip
    parts = [(*card([x, y, 0.2], [0.1, 0, 0], [0, 0.07, 0]), 0)
             for x in (-0.3, 0.0, 0.3) for y in (0.3, 0.6)]
    parts.append((*card([0, 0.05, 0.2], [0.5, 0, 0], [0, 0.02, 0]), 1))
    return assemble(parts, [leaf_material(), bark_material()])


def _single_triangle() -> MeshSpec:
    p = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.3, 0.05]])
    return MeshSpec(p, np.array([[0, 1, 2]]), CARD_UV[:1].copy(), np.zeros(1, np.int64),
                    [leaf_material("opaque")])


EDGE_ON_SUN = (0.6, 0.8, 0.0)  # unit direction to the sun used by the edge-on case


def _edge_on_card() -> MeshSpec:
    # one opaque leaf card whose plane contains the sun direction: it receives no direct sun and
    # casts a zero-width shadow
    s = np.asarray(EDGE_ON_SUN)
    return assemble([(*card([0, 0.5, 0], s * 0.2, [0, 0, 0.15]), 0)], [leaf_material("opaque")])


def _with_leaf(alpha: str | int, cutoff: float = 0.5) -> Callable[[], MeshSpec]:
    def make() -> MeshSpec:
        return base_plant(6, seed=8, leaf=leaf_material(alpha, cutoff))
    return make


def _broken(what: str, value: float) -> Callable[[], MeshSpec]:
    """base plant with one bad number in positions, normals or uvs."""
    def make() -> MeshSpec:
        m = base_plant(4, seed=9)
        m.normals = m.vertex_normals()
        if what == "positions":
            m.positions[3, 1] = value
        elif what == "normals":
            m.normals[2, 0] = value
        else:
            m.uvs[1, 2, 0] = value
        return m
    return make


CUTOFF_AT = 128 / 255  # texture alpha 128 is exactly this cutoff (glTF: opaque when alpha >= cutoff)

CASES: list[HardCase] = [
    HardCase("zero_area_and_slivers", "degenerate triangles give zero-length normals -> NaN "
             "transfer, divide-by-zero in the billboard rectangle, lost faces", _zero_area_and_slivers),
    HardCase("duplicated_and_coincident_faces", "z-fighting / double-counted area and occlusion, "
             "a face shadowing its own copy", _duplicated_and_coincident),
    HardCase("double_sided_leaf_pairs", "a card and its reversed twin shadow each other (black "
             "leaves) or one side is deleted", _double_sided_pairs),
    HardCase("non_manifold_fan", "more than two faces on an edge / bow-tie vertices break "
             "welding, vertex normals and leaf-card components", _non_manifold_fan),
    HardCase("inverted_normals", "normals written opposite the winding (and inside-out bark) "
             "flip front/back transfer or self-shadow every leaf", _inverted_normals),
    HardCase("missing_normals", "no NORMAL attribute: a reader that needs shading normals "
             "crashes or uses zeros", _moved(seed=10), suffix=".glb"),
    HardCase("missing_uvs", "textured cut-out leaves without UVs: index errors or garbage "
             "alpha lookups", _missing_uvs),
    HardCase("far_from_origin_1e5", "float32 rays 1e5 m from the origin self-intersect or miss "
             "(the offset is in ULPs), the bake loses texel precision", _moved(offset=1e5)),
    HardCase("scale_1e-4", "a 0.1 mm plant: absolute epsilons (weld, ray offset, zero area, "
             "camera near plane) swallow the whole plant", _moved(scale=1e-4)),
    HardCase("scale_1e3", "a 1 km plant: absolute epsilons and ray lengths too short, atlas "
             "density overflow", _moved(scale=1e3)),
    HardCase("all_coplanar", "every face on one plane: zero bounding-box thickness, degenerate "
             "plane fitting and shadow frustum", _coplanar),
    HardCase("single_triangle", "one face: no neighbours, a single billboard, tiny atlas, "
             "k-means with k > n", _single_triangle),
    HardCase("edge_on_card", "a card edge-on to the sun: n.l = 0 exactly, zero-area shadow-map "
             "footprint, 0/0 in the sun term", _edge_on_card, sun=EDGE_ON_SUN),
    HardCase("transparent_leaf_texture", "alpha 0 everywhere: empty billboards, 0/0 in the "
             "coverage-weighted mips and push-pull", _with_leaf("transparent")),
    HardCase("opaque_leaf_texture", "alpha 255 everywhere under a MASK material: nothing to "
             "fill, coverage 1 at every level", _with_leaf("opaque")),
    HardCase("alpha_at_cutoff", "alpha exactly at the cutoff: the bake, the rays and the "
             "renderer must agree (>= passes, glTF)", _with_leaf(128, CUTOFF_AT), suffix=".glb"),
    HardCase("one_sample", "1 sample per point: stratification with a 1x1 grid, variance 0/0 "
             "in the error estimate", _moved(seed=11), transfer={"samples": 1}),
    HardCase("one_band", "1 band (1 coefficient): shaders and packing with a partly filled "
             "vec4, SH rotation of band 0 only", _moved(seed=12), transfer={"bands": 1}),
    HardCase("eight_bands", "8 bands (64 coefficients x 3 channels): buffer sizes, shader "
             "uniform limits, float32 SH recurrence", _moved(seed=13), transfer={"bands": 8}),
    HardCase("sun_at_horizon", "sun elevation 0: shadow map along the ground plane, grazing "
             "n.l, sky model at the horizon", _moved(seed=14), sun=(0.0, 0.0, -1.0)),
    HardCase("sun_below_horizon", "sun below the horizon must add nothing (no light from below "
             "the ground, no NaN from a negative elevation)", _moved(seed=15), sun=(0.3, -0.5, 0.8)),
    HardCase("sun_at_zenith", "sun straight overhead: the shadow camera's up vector is parallel "
             "to its view direction", _moved(seed=16), sun=(0.0, 1.0, 0.0)),
    # rejected with one clear InputError naming the file (never propagated as NaN)
    HardCase("nan_in_positions", "NaN coordinates poison bounds, BVH and every transfer value",
             _broken("positions", float("nan")), rejects="nan"),
    HardCase("inf_in_positions", "Inf coordinates make the bounds infinite (scale = inf -> NaN)",
             _broken("positions", float("inf")), rejects="nan or inf"),
    HardCase("nan_in_positions_glb", "NaN in a glTF POSITION accessor",
             _broken("positions", float("nan")), suffix=".glb", rejects="nan"),
    HardCase("nan_in_uvs", "NaN texture coordinates give garbage texel indices (int cast of NaN)",
             _broken("uvs", float("nan")), rejects="nan"),
    HardCase("inf_in_uvs_glb", "Inf texture coordinates in a glTF TEXCOORD_0 accessor",
             _broken("uvs", float("inf")), suffix=".glb", rejects="nan or inf"),
    HardCase("nan_in_normals", "NaN vertex normals (vn) in an OBJ: a corrupt file that must be "
             "refused, not silently half-read", _broken("normals", float("nan")), rejects="normal"),
    HardCase("inf_in_normals_glb", "Inf in a glTF NORMAL accessor",
             _broken("normals", float("inf")), suffix=".glb", rejects="normal"),
]

BAKE_CASES = [c for c in CASES if c.rejects is None]
REJECT_CASES = [c for c in CASES if c.rejects is not None]
BY_NAME = {c.name: c for c in CASES}


# ---------------------------------------------------------------------------------------------
# every stage on one file (small settings), each output kept for the invariant checks

FAST_TRANSFER = {"samples": 32, "bands": 3}
FAST_BAKE = {"target_texels": 4096, "mip_levels": 2, "max_atlas_size": 256, "supersample": 2}
RENDER_SIZE = 64


@dataclass
class StageOutputs:
    """What each stage produced for one input file (None where a stage did not run)."""

    path: Path
    raw: Any = None
    plant: Any = None
    plan: Any = None
    transfer: Any = None
    cloud: Any = None
    baked: Any = None
    usda: Path | None = None
    validation: list[str] | None = None
    asset: Any = None
    renders: dict[str, Any] = field(default_factory=dict)


def run_stages(path: Path, outdir: Path, transfer: dict | None = None, bake: dict | None = None,
               cluster: dict | None = None, until: str = "export",
               out: StageOutputs | None = None, name: str | None = None) -> StageOutputs:
    """load -> cleanup -> plan -> transfer -> cluster -> bake -> export -> validate -> read back,
    stopping after ``until`` (one of those names). Settings: FAST_* updated by the arguments;
    the plan is the draft preset, so what a draft job would run. ``out`` is filled stage by
    stage, so after an exception it holds what the earlier stages made."""
    from pipeline.bake.stage import BakeSettings, bake_textures
    from pipeline.cleanup.meshlab import cleanup_plant
    from pipeline.cluster.stage import ClusterSettings, cluster_plant
    from pipeline.export import ExportSettings, export_asset, validate_asset
    from pipeline.load.dispatch import load_plant
    from pipeline.plan.effects import make_plan
    from pipeline.transfer.stage import TransferSettings, compute_transfer
    from pipeline.export.usd_read import read_asset

    out = out if out is not None else StageOutputs(Path(path))
    out.path = Path(path)
    out.raw = load_plant(path)
    if until == "load":
        return out
    out.plant = cleanup_plant(out.raw)
    if until == "cleanup":
        return out
    out.plan = make_plan(out.plant, quality="draft")
    ts = TransferSettings.from_plan(out.plan, **{**FAST_TRANSFER, **(transfer or {})})
    out.transfer = compute_transfer(out.plant, ts)
    if until == "transfer":
        return out
    out.cloud = cluster_plant(out.plant, ClusterSettings(**(cluster or {})))
    if until == "cluster":
        return out
    bs = BakeSettings.from_plan(out.plan, transfer_settings=ts, **{**FAST_BAKE, **(bake or {})})
    out.baked = bake_textures(out.plant, out.transfer, out.cloud, bs)
    if until == "bake":
        return out
    out.usda = export_asset(out.plant, out.transfer, out.cloud, out.baked, out.plan,
                            ExportSettings(name=name or Path(path).stem), Path(outdir) / (name or Path(path).stem))
    out.validation = validate_asset(out.usda)
    out.asset = read_asset(out.usda)
    return out


def lighting_for(case: HardCase | None, scene=None):
    """The case's lighting: the scene's lights (renderer.lights.resolve_lighting) with the sun
    replaced by the case's direction and irradiance (klux) when it names one."""
    from renderer.lights import resolve_lighting

    lt = resolve_lighting(getattr(scene, "lights", None))
    if case is not None and case.sun is not None:
        d = np.asarray(case.sun, np.float64)
        lt.sun_direction = d / np.linalg.norm(d)
        lt.sun_irradiance = np.full(3, float(case.sun_irradiance))
    return lt


def render_asset(renderer, usda: Path, lighting=None, lod: str = "billboards", size: int = RENDER_SIZE,
                 camera: str | None = None):
    """Render an exported asset file headless the way ``plantbake render`` does
    (renderer.scene.load_scene -> renderer.camera.make_camera -> Renderer.render)."""
    from renderer.camera import make_camera
    from renderer.render import RenderSettings
    from renderer.scene import load_scene

    sc = load_scene(usda)
    cam = make_camera(camera, sc.plant_bounds(), 1.0, None, usda, sc.bounds())
    lt = lighting if lighting is not None else lighting_for(None, sc)
    st = RenderSettings(size, size, lod=lod, msaa=0, shadow_size=256, background=False)
    return renderer.render(sc, lt, cam, st)
