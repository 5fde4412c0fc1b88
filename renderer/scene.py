"""GPU-ready scene data: prototypes (one per asset, both LoDs) and their instances.

A prototype is built from the pipeline's artifacts (``prototype_from_artifacts``), i.e. from
``pipeline.usd_read.read_asset(path) -> AssetData`` for files. A scene is either one asset
(identity instance) or a forest USD (UsdGeomPointInstancer of referenced assets, a ground mesh,
UsdLux lights). Everything here is numpy; render.py uploads it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError, SettingsError
from pipeline.bake.lod_chain import cloud_error
from pipeline.leaf_model import has_back_side, transmission_ratio
from pipeline.model import BOUNCE_COEFFS, Atlas, BakedTextures, BillboardCloud, Plant, Transfer
from renderer.usd_lights import read_lights, xform_matrix
from pipeline.sh import clamped_cosine_coeffs
from pipeline.export.usd_read import read_asset
from renderer.material_override import apply_material_overrides


@dataclass
class MeshPart:
    """De-indexed triangles of one material, lit by per-vertex transfer.

    positions/normals (3T, 3) float32 (normals: geometric face normal), uvs (3T, 2) float32
    (GL convention, v up), vertex_ids (3T,) uint32 rows of the prototype's transfer block
    ``transfer``; texture (H, W, 4) uint8 sRGB straight alpha or None; base_color (4,) linear;
    ratio (3,) the material's translucency tau/rho (0 for bark or without translucency), for the
    direct sun the shaders compute themselves. front_only: the faces have no back side in the
    leaf model (bark, one-sided opaque leaves: ``leaf_model.has_back_side``), so a back seen is
    drawn black, as the path tracer draws it, whatever the transfer's side count.
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    vertex_ids: np.ndarray
    transfer: int
    texture: np.ndarray | None
    base_color: np.ndarray
    alpha_test: bool
    cutoff: float
    ratio: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    front_only: bool = False

    @property
    def triangles(self) -> int:
        return len(self.positions) // 3


@dataclass
class BillboardPart:
    """The billboards stored in one atlas: quads (4 vertices, 2 triangles each)."""

    positions: np.ndarray  # (4n, 3) float32
    normals: np.ndarray    # (4n, 3)
    uvs: np.ndarray        # (4n, 2) GL convention
    indices: np.ndarray    # (6n,) uint32
    atlas: Atlas

    @property
    def triangles(self) -> int:
        return len(self.indices) // 3


@dataclass
class CoarseLevel:
    """A further billboard cloud for far plants: its quads, its bark mesh parts (if any) and its
    geometric error in metres (largest distance of a leaf sample from its card)."""

    billboards: list[BillboardPart]
    meshes: list[MeshPart]
    error: float
    name: str = ""

    @property
    def triangles(self) -> int:
        return sum(b.triangles for b in self.billboards) + sum(m.triangles for m in self.meshes)


@dataclass
class Prototype:
    """One asset, ready for the GPU: its levels of detail with their transfer.

    transfers: list of (V, S, K, C) float32 blocks referenced by MeshPart.transfer; bounces: the
    same blocks' interreflected part (V, S, K, BOUNCE_COEFFS) (Transfer.bounce; None: none).
    sun_split: the asset carries what the shaders need to shade the direct sun themselves
    (bounce parts where it has interreflection, Atlas.sun in every atlas); False for assets
    baked before it, which fall back to the transfer's T(w_sun) (docs/renderer.md, "The sun").
    bounds: (2, 3) local bounding box of everything drawn (every LoD); radius: its
    bounding-sphere radius about its centre (culling, near/far, LoD sizes). plant_box: (2, 3)
    box of the original plant's own mesh, which cameras frame, so a view does not move with the
    bake (None: ``bounds``).
    Levels (renderer/lod.py): 0 original_meshes, 1 billboards + billboard_meshes (error
    ``billboard_error`` metres), 2.. ``coarse``.
    """

    name: str
    bands: int
    sides: int
    channels: int
    billboards: list[BillboardPart]
    billboard_meshes: list[MeshPart]
    original_meshes: list[MeshPart]
    transfers: list[np.ndarray]
    bounds: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)
    plant_box: np.ndarray | None = None
    coarse: list[CoarseLevel] = field(default_factory=list)
    billboard_error: float = 0.0
    bounces: list[np.ndarray | None] = field(default_factory=list)
    sun_split: bool = False

    @property
    def framing_bounds(self) -> np.ndarray:
        return self.bounds if self.plant_box is None else self.plant_box

    @property
    def level_errors(self) -> list[float]:
        """Errors (metres) of levels 1.. (the billboard cloud, then the coarse clouds)."""
        return [self.billboard_error] + [c.error for c in self.coarse]

    @property
    def centre(self) -> np.ndarray:
        return self.bounds.mean(0)

    @property
    def radius(self) -> float:
        return 0.5 * float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    def triangles(self, lod: str) -> int:
        if lod == "original":
            return sum(m.triangles for m in self.original_meshes)
        if lod.startswith("coarse"):  # coarse<k>, k = 1.. (level k + 1)
            return self.coarse[int(lod[6:] or 1) - 1].triangles
        return sum(b.triangles for b in self.billboards) + sum(m.triangles for m in self.billboard_meshes)


@dataclass
class Scene:
    """Prototypes, their instances (local -> world matrices), optional ground, lights, path."""

    prototypes: list[Prototype]
    instances: list[np.ndarray]  # per prototype (N, 4, 4) float64
    ground: Prototype | None = None
    lights: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_instances(self) -> int:
        return int(sum(len(m) for m in self.instances))

    def instance_spheres(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world centres and (N,) radii of prototype i's instances."""
        return bounding_spheres(self.prototypes[i], self.instances[i])

    def plant_bounds(self, framing: bool = True) -> np.ndarray:
        """(2, 3) box around every plant instance (spheres), without the ground. A single
        asset: its own box, the original plant's mesh (``framing``, what cameras frame) or
        everything drawn (``framing=False``, for near/far)."""
        lo, hi = [], []
        for i in range(len(self.prototypes)):
            if len(self.instances[i]) == 0:
                continue
            c, r = self.instance_spheres(i)
            if len(self.instances[i]) == 1:  # a single asset: its own box is tighter
                m = self.instances[i][0]
                b = self.prototypes[i].framing_bounds if framing else self.prototypes[i].bounds
                corners = np.array([[b[a][0], b[bb][1], b[cc][2]] for a in (0, 1) for bb in (0, 1) for cc in (0, 1)])
                w = corners @ m[:3, :3].T + m[:3, 3]
                lo.append(w.min(0))
                hi.append(w.max(0))
            else:
                lo.append((c - r[:, None]).min(0))
                hi.append((c + r[:, None]).max(0))
        if not lo:
            return np.zeros((2, 3))
        return np.stack([np.min(lo, 0), np.max(hi, 0)])

    def bounds(self) -> np.ndarray:
        b = self.plant_bounds(framing=False)
        if self.ground is not None:
            b = np.stack([np.minimum(b[0], self.ground.bounds[0]), np.maximum(b[1], self.ground.bounds[1])])
        return b


def bounding_spheres(proto: Prototype, mats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) world centres and (N,) radii (m) of the bounding spheres of instances (N, 4, 4)
    local -> world of ``proto`` (einsum, not matmul: no BLAS thread pool woken every frame)."""
    m = np.asarray(mats, np.float64).reshape(-1, 4, 4)
    c = np.einsum("nij,j->ni", m[:, :3, :3], np.asarray(proto.centre, np.float64)) + m[:, :3, 3]
    return c, np.linalg.norm(m[:, :3, :3], axis=1).max(1) * proto.radius


# --------------------------------------------------------------------------------------------
# artifacts -> prototype
# --------------------------------------------------------------------------------------------

def _mesh_parts(positions, faces, uvs, face_material, materials, transfer_index, keep=None,
                translucency: bool = True, double_sided=None):
    """MeshParts (one per material and side rule) of triangles ``keep`` (indices into faces);
    ``translucency``: whether the transfer has it (the parts' ratio); ``double_sided`` (F,) bool
    per face of ``faces`` (None: as the material says), for ``MeshPart.front_only``."""
    faces = np.asarray(faces)
    if keep is None:
        keep = np.arange(len(faces))
    keep = np.asarray(keep, np.int64)
    parts = []
    if len(keep) == 0:
        return parts
    p = np.asarray(positions, np.float64)
    tri = p[faces[keep]]  # (n, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)
    fm = np.asarray(face_material)[keep]
    ds = None if double_sided is None else np.asarray(double_sided, bool)[keep]
    groups = []
    for mi in np.unique(fm):
        mat = materials[int(mi)] if materials is not None and int(mi) < len(materials) else None
        in_m = fm == mi
        if mat is None:
            groups.append((mat, np.nonzero(in_m)[0], False))
            continue
        face_ds = np.full(len(fm), bool(mat.double_sided)) if ds is None else ds
        for two in (True, False):
            sel = np.nonzero(in_m & (face_ds == two))[0]
            if len(sel):
                groups.append((mat, sel, not has_back_side(mat, two)))
    for mat, sel, front_only in groups:
        uv = np.asarray(uvs, np.float32)[keep[sel]].reshape(-1, 2)
        parts.append(MeshPart(
            positions=tri[sel].reshape(-1, 3).astype(np.float32),
            normals=np.repeat(n[sel], 3, axis=0).astype(np.float32),
            uvs=uv,
            vertex_ids=faces[keep[sel]].reshape(-1).astype(np.uint32),
            transfer=transfer_index,
            texture=None if mat is None else mat.texture,
            base_color=np.ones(4, np.float32) if mat is None else np.asarray(mat.base_color, np.float32),
            alpha_test=bool(mat is not None and mat.alpha_tested),
            cutoff=0.5 if mat is None else float(mat.alpha_cutoff),
            ratio=np.zeros(3, np.float32) if mat is None else transmission_ratio(mat, translucency).astype(np.float32),
            front_only=front_only,
        ))
    return parts


def billboard_parts(cloud: BillboardCloud, baked: BakedTextures) -> list[BillboardPart]:
    """Quads of every billboard grouped by atlas, with atlas UVs from the placements."""
    if len(baked.placements) != len(cloud.billboards):
        raise InputError(f"{len(cloud.billboards)} billboards but {len(baked.placements)} atlas placements")
    out = []
    for ai, atlas in enumerate(baked.atlases):
        w, h = atlas.size
        ids = [i for i, pl in enumerate(baked.placements) if pl.atlas == ai]
        if not ids:
            continue
        pos, nrm, uvs = [], [], []
        for i in ids:
            b, pl = cloud.billboards[i], baked.placements[i]
            pos.append(b.corners())
            nrm.append(np.repeat(np.asarray(b.normal, np.float64)[None], 4, 0))
            u0, u1 = pl.x / w, (pl.x + pl.w) / w
            vb, vt = 1.0 - (pl.y + pl.h) / h, 1.0 - pl.y / h
            uvs.append([[u0, vb], [u1, vb], [u1, vt], [u0, vt]])
        q = np.arange(len(ids), dtype=np.uint32)[:, None] * 4
        idx = (q + np.array([0, 1, 2, 0, 2, 3], np.uint32)[None]).reshape(-1)
        out.append(BillboardPart(np.concatenate(pos).astype(np.float32),
                                 np.concatenate(nrm).astype(np.float32),
                                 np.asarray(uvs, np.float32).reshape(-1, 2), idx, atlas))
    return out


def _cloud_meshes(plant: Plant, cloud: BillboardCloud, transfers: list[np.ndarray],
                  bounces: list[np.ndarray | None], translucency: bool) -> list[MeshPart]:
    """Bark of a cloud as meshes: its simplified bark mesh with its own transfer (appended to
    ``transfers``, no bounce part) when present, else the plant's bark faces (transfer block 0)."""
    bm = cloud.bark_mesh
    if bm is not None and len(bm.faces) and bm.coeffs is not None:
        transfers.append(np.asarray(bm.coeffs, np.float32))
        bounces.append(None)
        return _mesh_parts(bm.positions, bm.faces, bm.uvs, bm.face_material, plant.materials,
                           len(transfers) - 1, translucency=translucency)
    if len(cloud.bark_faces):
        return _mesh_parts(plant.positions, plant.faces, plant.uvs, plant.face_material,
                           plant.materials, 0, keep=cloud.bark_faces, translucency=translucency,
                           double_sided=plant.double_sided)
    return []


def prototype_from_artifacts(plant: Plant, transfer: Transfer, cloud: BillboardCloud,
                             baked: BakedTextures, name: str | None = None,
                             coarse: list[tuple[BillboardCloud, BakedTextures]] | None = None) -> Prototype:
    """Every LoD of one asset. Original: the cleaned plant with per-vertex transfer. Billboards:
    the cloud's quads with SH atlases, plus bark as a mesh (the cloud's simplified bark mesh with
    its own transfer when present, else the plant's bark faces). ``coarse``: further (cloud,
    baked) pairs of the same plant and transfer, finest first (levels 2..)."""
    tc = np.asarray(transfer.coeffs, np.float32)
    if tc.ndim != 4 or tc.shape[0] != plant.n_vertices:
        raise InputError(f"transfer has shape {tc.shape}, expected ({plant.n_vertices}, S, K, C)")
    if not np.all(np.isfinite(tc)):
        raise InputError("transfer holds NaN or infinite coefficients")
    _, s, k, c = tc.shape
    transfers = [tc]
    tb = None if transfer.bounce is None else np.asarray(transfer.bounce, np.float32)
    if tb is not None and tb.shape != (plant.n_vertices, s, k, BOUNCE_COEFFS):
        raise InputError(f"transfer bounce has shape {tb.shape}, expected ({plant.n_vertices}, {s}, {k}, {BOUNCE_COEFFS})")
    bounces = [tb]
    tl = "translucency" in transfer.effects
    original = _mesh_parts(plant.positions, plant.faces, plant.uvs, plant.face_material,
                           plant.materials, 0, translucency=tl, double_sided=plant.double_sided)
    bb_meshes = _cloud_meshes(plant, cloud, transfers, bounces, tl)
    bbs = billboard_parts(cloud, baked)
    levels = []
    for i, (ccloud, cbaked) in enumerate(coarse or []):
        levels.append(CoarseLevel(billboard_parts(ccloud, cbaked), _cloud_meshes(plant, ccloud, transfers, bounces, tl),
                                  cloud_error(ccloud), f"coarse{i + 1}"))
    for part in bbs + [b for lv in levels for b in lv.billboards]:
        for side in part.atlas.sh:
            if side[0].shape[2] != k * c:
                raise InputError(f"SH atlas has {side[0].shape[2]} channels, transfer has K*C = {k * c}")
    # the sun's own data: a bounce part wherever light bounced, the sun atlas in every atlas
    has_bounce = tb is not None or "interreflection" not in transfer.effects
    sun_split = has_bounce and all(b.atlas.sun is not None and b.atlas.bounce is not None
                                   for b in bbs + [b for lv in levels for b in lv.billboards])
    pts = [plant.positions] + [b.positions for b in bbs] + [b.positions for lv in levels for b in lv.billboards]
    allp = np.concatenate([np.asarray(p, np.float64).reshape(-1, 3) for p in pts])
    bounds = np.stack([allp.min(0), allp.max(0)])
    return Prototype(name or plant.name, int(transfer.bands), s, k, bbs, bb_meshes, original,
                     transfers, bounds, info={"billboards": len(cloud.billboards),
                                              "effects": list(transfer.effects),
                                              "coarse_billboards": [len(c.billboards) for c, _ in coarse or []]},
                     plant_box=plant.bounds(), coarse=levels, billboard_error=cloud_error(cloud),
                     bounces=bounces, sun_split=sun_split)


def ground_prototype(positions, faces, albedo=(0.16, 0.15, 0.11), bands: int = 3,
                     name: str = "ground") -> Prototype:
    """A ground mesh lit as an unoccluded diffuse surface (cosine-lobe transfer per vertex)."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    vn = np.zeros_like(p)
    fn = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    for j in range(3):
        np.add.at(vn, f[:, j], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
    coeffs = np.stack([clamped_cosine_coeffs(n, bands) for n in vn])[:, None, None, :].astype(np.float32)
    uvs = np.zeros((len(f), 3, 2), np.float32)
    part = _mesh_parts(p, f, uvs, np.zeros(len(f), np.int32), None, 0)[0]
    part.base_color = np.array([*albedo, 1.0], np.float32)
    return Prototype(name, bands, 1, 1, [], [part], [part], [coeffs],
                     np.stack([p.min(0), p.max(0)]), bounces=[None], sun_split=True)


def single_asset_scene(proto: Prototype, path=None) -> Scene:
    return Scene([proto], [np.eye(4)[None]], path=Path(path) if path else None)


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------

def load_asset_prototype(path, material_overrides: dict | None = None) -> Prototype:
    """Prototype of an asset USD via ``pipeline.usd_read.read_asset``; ``material_overrides``
    (LoadSettings.material_overrides format) are remixed into its transfer
    (renderer.material_override)."""
    a = read_asset(path)
    plant, transfer, cloud, baked = a.plant, a.transfer, a.cloud, a.baked
    info = {}
    coarse = [(c, b) for _, c, b in a.lod_chain]
    if material_overrides:
        # the coarser clouds carry the unmixed materials: the remixed asset draws without them
        coarse = []
        try:
            plant, transfer, cloud, baked, info = apply_material_overrides(
                plant, transfer, cloud, baked, material_overrides)
        except SettingsError as exc:
            raise SettingsError(f"{a.name}: {exc.message}") from None
    proto = prototype_from_artifacts(plant, transfer, cloud, baked, name=a.name, coarse=coarse)
    if info:
        proto.info.update(info)
    return proto


def load_scene(path, material_overrides: dict | None = None) -> Scene:
    """A forest (has a UsdGeomPointInstancer) or a single asset USD file; ``material_overrides``
    apply to every asset (see load_asset_prototype)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("scene file does not exist", path)
    from pxr import Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    except Exception as exc:
        raise InputError(f"cannot open USD: {str(exc).splitlines()[0][:200]}", path) from None
    if stage is None:
        raise InputError("cannot open USD", path)
    inst = [p for p in stage.TraverseAll() if p.IsA(UsdGeom.PointInstancer)]
    if inst or _is_assembly(stage):  # a forest of no species has no instancer
        return load_forest(path, material_overrides)
    proto = load_asset_prototype(path, material_overrides)
    sc = single_asset_scene(proto, path)
    sc.lights = read_lights(path)
    return sc


def load_forest(path, material_overrides: dict | None = None) -> Scene:
    """Forest USD (contracts.md layout): PointInstancer prototypes -> assets (read once each),
    instance transforms via ComputeInstanceTransformsAtTime, /Forest/Ground, UsdLux lights."""
    from pxr import Usd, UsdGeom

    path = Path(path)
    stage = Usd.Stage.Open(str(path))
    pis = [p for p in stage.Traverse() if p.IsA(UsdGeom.PointInstancer)]
    if not pis and not _is_assembly(stage):
        raise InputError("no UsdGeomPointInstancer in the scene", path)
    protos, instances = [], []
    for pi_prim in pis:
        pi = UsdGeom.PointInstancer(pi_prim)
        targets = pi.GetPrototypesRel().GetTargets()
        xf = pi.ComputeInstanceTransformsAtTime(Usd.TimeCode.Default(), Usd.TimeCode.Default())
        mats = np.array([np.array(m, np.float64).T for m in xf]).reshape(-1, 4, 4)
        parent = xform_matrix(pi_prim)
        mats = parent[None] @ mats if len(mats) else mats
        idx = np.asarray(pi.GetProtoIndicesAttr().Get() or [], np.int64)
        for ti, t in enumerate(targets):
            asset = _referenced_asset(stage, t, path)
            proto = load_asset_prototype(asset, material_overrides)
            # the prototype prim may carry its own transform (e.g. a unit change)
            own = xform_matrix(stage.GetPrimAtPath(t))
            protos.append(proto)
            instances.append(mats[idx == ti] @ (np.linalg.inv(parent) @ own)[None]
                             if len(mats) else np.zeros((0, 4, 4)))
    ground = None
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh) and prim.GetName() == "Ground":
            mesh = UsdGeom.Mesh(prim)
            pts = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), np.int64)
            fidx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64)
            m = xform_matrix(prim)
            pts = pts @ m[:3, :3].T + m[:3, 3]
            tris, o = [], 0
            for cnt in counts:
                for j in range(1, cnt - 1):
                    tris.append((fidx[o], fidx[o + j], fidx[o + j + 1]))
                o += cnt
            albedo = _ground_albedo(prim)
            bands = max([p.bands for p in protos] or [3])
            ground = ground_prototype(pts, np.asarray(tris), albedo, bands)
            break
    return Scene(protos, instances, ground, read_lights(path), path,
                 info={"prototypes": [p.name for p in protos]})


def _is_assembly(stage) -> bool:
    """The stage's default prim is an assembly (a forest scene, with or without plants)."""
    from pxr import Usd

    root = stage.GetDefaultPrim()
    return bool(root) and Usd.ModelAPI(root).GetKind() == "assembly"


def _ground_albedo(prim) -> tuple[float, float, float]:
    """diffuseColor of the bound UsdPreviewSurface, else displayColor, else a soil colour."""
    from pxr import UsdGeom, UsdShade

    mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    if mat:
        for shader_prim in mat.GetPrim().GetChildren():
            sh = UsdShade.Shader(shader_prim)
            inp = sh.GetInput("diffuseColor") if sh else None
            if inp and inp.Get() is not None:
                return tuple(float(v) for v in inp.Get())
    dc = UsdGeom.Mesh(prim).GetDisplayColorAttr().Get()
    if dc is not None and len(dc):
        return tuple(float(v) for v in dc[0])
    return (0.16, 0.15, 0.11)


def _referenced_asset(stage, proto_path, scene_path: Path) -> Path:
    """The asset file a prototype prim references (first reference/payload layer)."""
    prim = stage.GetPrimAtPath(proto_path)
    for spec in prim.GetPrimStack():
        for lst in (spec.referenceList, spec.payloadList):
            for item in list(lst.prependedItems) + list(lst.explicitItems) + list(lst.appendedItems):
                if item.assetPath:
                    p = Path(item.assetPath)
                    if not p.is_absolute():
                        p = (Path(spec.layer.realPath).parent / p).resolve()
                    return p
    raise InputError(f"prototype {proto_path} references no asset file", scene_path)
