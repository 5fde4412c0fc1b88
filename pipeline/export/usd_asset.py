"""USD export: the baked plant as a component asset (billboard cloud + original mesh + textures).

Layout written into the asset folder ``outdir`` (the job writes into a temporary folder and
renames it into place)::

    <name>.usda            root layer: defaultPrim /<name> (Xform, kind=component, assetInfo),
                           upAxis Y, metersPerUnit 1, the ``lod`` variant set, payload arc
    <name>_payload.usdc    geometry and materials under /<name>
    textures/              atlases (texture_io, explicit mips), colour previews, source textures
    manifest.json          what was made, from what, how, and what it cost

Prim tree (in the payload)::

    /<name>/Materials/Atlas<i>       one per atlas: UsdPreviewSurface (colour texture -> diffuse
                                     and opacity, opacityThreshold = cutoff) + plantbake:* inputs
                                     (SH files and their description)
    /<name>/Materials/<material>     one per plant material (original mesh and bark)
    /<name>/Geometry/Billboards/Cards  all billboard quads, GeomSubsets per atlas
    /<name>/Geometry/Billboards/Bark   the simplified bark mesh (when kept), per-vertex transfer
    /<name>/Geometry/Original/Mesh   cleaned original mesh, per-vertex transfer primvars
    /<name>/Geometry/<Level>/Cards   the coarser clouds of the level-of-detail chain (Coarse, Far;
    /<name>/Geometry/<Level>/Bark    pipeline.bake.lod_chain), with their own atlases
    /<name>/Materials/<Level>Atlas<i>  (textures/<level>_atlas<i>*), laid out like Billboards

The ``lod`` variants (``billboards`` default, ``original``, then ``coarse`` and ``far`` when
the asset has them) deactivate every other group, so a viewer draws one level of detail. Everything needed to rebuild the pipeline artifacts exactly
(``pipeline.export.usd_read``) is stored as ``plantbake:`` attributes beside the standard geometry.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt

from pipeline import __version__
from pipeline.export import schema
from pipeline.bake import texture_io
from pipeline.errors import InputError, SettingsError
from pipeline.export.manifest import ASSET_VERSION, source_label, to_json, update_manifest, write_manifest
from pipeline.export.usd_geom import (doubles, input_name, ints, preview_surface, save_layer, set_custom,
                                      stage_metadata, triangle_mesh, unique_ident, vec2f, vec3f,
                                      write_png)
from pipeline.model import (
    BakedTextures,
    BillboardCloud,
    EffectPlan,
    Material,
    Plant,
    Transfer,
)

LOD_VARIANTS = ("billboards", "original")  # always present; a lod chain adds "coarse", "far"


@dataclass
class ExportSettings:
    """name: asset / prim name (default: the plant's name made a valid identifier).
    payload_format: 'usdc' (binary, compact) or 'usda' (readable).
    manifest_extra: merged into manifest.json (the job adds input, settings, stages, warnings).
    """

    name: str | None = None
    payload_format: str = "usdc"
    manifest_extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.payload_format not in ("usdc", "usda"):
            raise SettingsError(f"payload_format must be usdc or usda, got {self.payload_format!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "payload_format": self.payload_format}


def asset_name(plant: Plant, name: str | None = None) -> str:
    """A valid USD prim identifier for the asset (also its folder and file stem)."""
    raw = name or plant.name or "plant"
    ident = Tf.MakeValidIdentifier(str(raw))
    return ident or "plant"


# --------------------------------------------------------------------------------------------
# the asset


def export_asset(plant: Plant, transfer: Transfer, cloud: BillboardCloud, baked: BakedTextures,
                 plan: EffectPlan, settings: ExportSettings | None, outdir: str | Path,
                 lod_chain: list[tuple[str, BillboardCloud, BakedTextures]] | None = None) -> Path:
    """Write the asset into the folder ``outdir`` (created; must be empty or absent) and return
    the root layer path ``outdir/<name>.usda``. ``lod_chain``: the coarser (name, cloud, baked)
    levels, finest first (names from pipeline.bake.lod_chain.LEVEL_NAMES)."""
    settings = settings or ExportSettings()
    _check_inputs(plant, transfer, cloud, baked)
    name = asset_name(plant, settings.name)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    texdir = outdir / "textures"
    texdir.mkdir(exist_ok=True)
    payload_name = f"{name}_payload.{settings.payload_format}"
    root_path = outdir / f"{name}.usda"
    payload_path = outdir / payload_name
    for p in (root_path, payload_path):
        if p.exists():
            p.unlink()

    # ---- payload layer: geometry and materials
    stage = Usd.Stage.CreateNew(str(payload_path))
    stage_metadata(stage, name)
    root = UsdGeom.Xform.Define(stage, f"/{name}")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Scope.Define(stage, f"/{name}/Materials")
    UsdGeom.Scope.Define(stage, f"/{name}/Geometry")

    # plant materials (original mesh and bark), with their source textures as PNG
    plant_mats = []
    used_names: set[str] = set()
    for i, m in enumerate(plant.materials):
        ident = unique_ident(m.name or f"material{i}", used_names, prefix="M_")
        color_file = None
        if m.texture is not None:
            fname = f"textures/{ident}.png"
            write_png(m.texture, outdir / fname)
            color_file = f"./{fname}"
        cutoff = float(m.alpha_cutoff) if m.alpha_mode == "MASK" else (
            0.0 if m.alpha_mode == "BLEND" else None)
        um = preview_surface(stage, f"/{name}/Materials/{ident}", color_file=color_file,
                              base_color=m.base_color, opacity_from_texture=m.alpha_tested,
                              cutoff=cutoff)
        _material_description(um, m, i)
        plant_mats.append(um)

    # atlases (texture_io files with explicit mips + a colour preview PNG for generic viewers)
    # and the quads (+ the bark mesh) of the billboard cloud, then of each coarser level
    atlas_files = _cloud_group(stage, name, "Billboards", "", cloud, baked, plant_mats, texdir, outdir)
    chain_files = {}
    for level, ccloud, cbaked in lod_chain or []:
        chain_files[level] = _cloud_group(stage, name, level.capitalize(), level.capitalize(), ccloud,
                                          cbaked, plant_mats, texdir, outdir, stem=f"{level}_")

    # LOD original: the cleaned mesh with per-vertex transfer
    UsdGeom.Scope.Define(stage, f"/{name}/Geometry/Original")
    orig = triangle_mesh(stage, f"/{name}/Geometry/Original/Mesh", plant.positions, plant.faces,
                 plant.uvs, plant.face_material, plant_mats,
                 double_sided=bool(np.any(plant.double_sided)), coeffs=transfer.coeffs,
                 bounce=transfer.bounce)
    _plant_attributes(orig.GetPrim(), plant, transfer)
    save_layer(stage.GetRootLayer(), payload_path)

    # ---- root layer: metadata, variants, payload
    info = {
        "name": name,
        "version": str(ASSET_VERSION),
        "identifier": Sdf.AssetPath(f"./{name}.usda"),
        "plantbake": {
            "version": __version__,
            "inputSha256": plant.source_sha256 or "",
            "input": source_label(plant),
            "settings": to_json(settings.manifest_extra.get("settings", settings.to_dict())),
            "plan": to_json(plan.to_dict()),
        },
    }
    rstage = Usd.Stage.CreateNew(str(root_path))
    stage_metadata(rstage, name)
    rprim = UsdGeom.Xform.Define(rstage, f"/{name}").GetPrim()
    rstage.SetDefaultPrim(rprim)
    Usd.ModelAPI(rprim).SetKind("component")
    Usd.ModelAPI(rprim).SetAssetInfo(info)
    rprim.GetPayloads().AddPayload(f"./{payload_name}", f"/{name}")
    vset = rprim.GetVariantSets().AddVariantSet("lod")
    groups = {"billboards": "Billboards", "original": "Original"}
    groups.update({level: level.capitalize() for level, _, _ in lod_chain or []})
    for variant in groups:
        vset.AddVariant(variant)
    for variant, shown in groups.items():
        vset.SetVariantSelection(variant)
        with vset.GetVariantEditContext():
            # 'over's deactivating the other levels of detail (their prims are not composed)
            for hide in groups.values():
                if hide != shown:
                    rstage.OverridePrim(f"/{name}/Geometry/{hide}").SetActive(False)
    vset.SetVariantSelection("billboards")
    save_layer(rstage.GetRootLayer(), root_path)

    write_manifest(outdir, name, plant, transfer, cloud, baked, plan, settings, atlas_files)
    if lod_chain:
        update_manifest(outdir, lod_chain=[
            {"name": level, "variant": level, "billboards": len(c.billboards),
             "bark_triangles": int(len(c.bark_mesh.faces)) if c.bark_mesh is not None else 0,
             "max_error_m": max((float(bb.max_error) for bb in c.billboards), default=0.0),
             "epsilon": float(c.epsilon), "atlas_sizes": [list(a.size) for a in b.atlases],
             "atlas_files": chain_files[level]} for level, c, b in lod_chain])
    return root_path


def _cloud_group(stage, name: str, group: str, prefix: str, cloud: BillboardCloud,
                 baked: BakedTextures, plant_mats, texdir: Path, outdir: Path,
                 stem: str = "") -> list[dict[str, str]]:
    """Atlas materials /<name>/Materials/<prefix>Atlas<i> (files textures/<stem>atlas<i>*) and
    the prims /<name>/Geometry/<group>/Cards (+ Bark) of one billboard cloud; returns the atlas
    files (relative paths per texture key)."""
    atlas_mats, atlas_files = [], []
    for a, atlas in enumerate(baked.atlases):
        paths = texture_io.write_atlas(atlas, texdir, f"{stem}atlas{a}")
        rel = {str(k): "./" + Path(os.path.relpath(Path(p), outdir)).as_posix()
               for k, p in paths.items()}
        preview = _color_preview(atlas, rel, texdir, f"{stem}atlas{a}", outdir)
        um = preview_surface(stage, f"/{name}/Materials/{prefix}Atlas{a}", color_file=preview,
                             base_color=np.ones(4), opacity_from_texture=True,
                             cutoff=float(atlas.coverage_threshold), wrap="clamp")
        _atlas_description(um, atlas, baked, rel, preview)
        atlas_mats.append(um)
        atlas_files.append(rel)
    UsdGeom.Scope.Define(stage, f"/{name}/Geometry/{group}")
    cards = _billboard_mesh(stage, f"/{name}/Geometry/{group}/Cards", cloud, baked, atlas_mats)
    if cloud.bark_mesh is not None and len(cloud.bark_mesh.faces):
        bm = cloud.bark_mesh
        triangle_mesh(stage, f"/{name}/Geometry/{group}/Bark", bm.positions, bm.faces, bm.uvs,
                      bm.face_material, plant_mats, double_sided=False, coeffs=bm.coeffs)
    _cloud_attributes(cards.GetPrim(), cloud, baked)
    return atlas_files


def _check_inputs(plant: Plant, transfer: Transfer, cloud: BillboardCloud, baked: BakedTextures):
    if plant.n_faces == 0:
        raise InputError("plant has no faces: nothing to export", plant.source)
    if not np.all(np.isfinite(plant.positions)):
        raise InputError("plant positions contain NaN or infinity", plant.source)
    if not np.all(np.isfinite(plant.uvs)):
        raise InputError("plant texture coordinates contain NaN or infinity", plant.source)
    c = np.asarray(transfer.coeffs)
    if not np.all(np.isfinite(c)):
        raise InputError("transfer contains NaN or infinity", plant.source)
    if c.ndim != 4 or c.shape[0] != plant.n_vertices:
        raise SettingsError(f"transfer coeffs shape {c.shape} does not match "
                            f"{plant.n_vertices} plant vertices (V, S, K, C)")
    if len(baked.placements) != len(cloud.billboards):
        raise SettingsError(f"{len(baked.placements)} atlas placements for "
                            f"{len(cloud.billboards)} billboards")


def _material_description(material, m: Material, index: int) -> None:
    """The plant material's physical parameters as plantbake:* material inputs (round trip)."""
    def inp(n, t, v):
        material.CreateInput(schema.attr(n), t).Set(v)

    inp("name", Sdf.ValueTypeNames.String, m.name)
    inp("index", Sdf.ValueTypeNames.Int, int(index))
    inp("role", Sdf.ValueTypeNames.Token, m.role)
    inp("alphaMode", Sdf.ValueTypeNames.Token, m.alpha_mode)
    inp("alphaCutoff", Sdf.ValueTypeNames.Double, float(m.alpha_cutoff))
    inp("doubleSided", Sdf.ValueTypeNames.Bool, bool(m.double_sided))
    inp("baseColor", Sdf.ValueTypeNames.Float4, Gf.Vec4f(*[float(x) for x in np.asarray(m.base_color).reshape(4)]))
    inp("reflectance", Sdf.ValueTypeNames.Color3f, Gf.Vec3f(*[float(x) for x in np.asarray(m.reflectance).reshape(3)]))
    inp("transmittance", Sdf.ValueTypeNames.Color3f, Gf.Vec3f(*[float(x) for x in np.asarray(m.transmittance).reshape(3)]))
    inp("hasTexture", Sdf.ValueTypeNames.Bool, m.texture is not None)
    if m.texture_path:
        inp("sourceTexture", Sdf.ValueTypeNames.String, str(m.texture_path))


def _color_preview(atlas, rel: dict[str, str], texdir: Path, stem: str, outdir: Path) -> str:
    """Relative path of a level-0 colour image a generic viewer reads (PNG/EXR/JPG): the
    texture_io colour file when it already is one, else a PNG written here."""
    if "color_png" in rel:
        return rel["color_png"]
    for key, p in rel.items():
        if "color" in key.lower() and "back" not in key.lower() and \
                p.lower().endswith((".png", ".jpg", ".jpeg")):
            return p
    fname = f"{stem}_color_preview.png"
    write_png(atlas.color[0], texdir / fname)
    return "./" + Path(os.path.relpath(texdir / fname, outdir)).as_posix()


def _atlas_description(material, atlas, baked: BakedTextures, rel: dict[str, str],
                       preview: str) -> None:
    """SH texture files and their description as plantbake:* material inputs."""
    def inp(n, t, v):
        material.CreateInput(schema.attr(n), t).Set(v)

    keys = sorted(rel)
    for key in keys:
        inp(input_name(key), Sdf.ValueTypeNames.Asset, Sdf.AssetPath(rel[key]))
    inp("textureKeys", Sdf.ValueTypeNames.StringArray, Vt.StringArray(keys))
    inp("colorPreview", Sdf.ValueTypeNames.Asset, Sdf.AssetPath(preview))
    inp("bands", Sdf.ValueTypeNames.Int, int(baked.bands))
    inp("sides", Sdf.ValueTypeNames.Int, int(baked.sides))
    inp("channels", Sdf.ValueTypeNames.Int, int(baked.channels))
    inp("coefficients", Sdf.ValueTypeNames.Int, int(baked.bands) ** 2)
    inp("levels", Sdf.ValueTypeNames.Int, int(atlas.levels))
    inp("coverageThreshold", Sdf.ValueTypeNames.Float, float(atlas.coverage_threshold))
    inp("channelOrder", Sdf.ValueTypeNames.String, "k-major: image channel k*C + c (C = bands^2, "
        "SH index l*l+l+m); side 0 = front (+n), 1 = back")
    inp("encoding", Sdf.ValueTypeNames.String, texture_io.SH_ENCODING)
    lo, hi = _sh_range(atlas)
    inp("valueRange", Sdf.ValueTypeNames.Float2, Gf.Vec2f(lo, hi))


def _sh_range(atlas) -> tuple[float, float]:
    lo, hi = np.inf, -np.inf
    for side in atlas.sh:
        if side:
            lvl = np.asarray(side[0])
            if lvl.size:
                lo, hi = min(lo, float(np.nanmin(lvl))), max(hi, float(np.nanmax(lvl)))
    return (lo, hi) if np.isfinite(lo) else (0.0, 0.0)


def _billboard_mesh(stage, path: str, cloud: BillboardCloud, baked: BakedTextures, atlas_mats):
    """All billboards as quads in one Mesh; st from the atlas placement; one subset per atlas."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    n = len(cloud.billboards)
    corners = np.array([b.corners() for b in cloud.billboards], np.float64).reshape(n * 4, 3)
    normals = np.repeat(np.array([b.normal for b in cloud.billboards], np.float64).reshape(n, 3), 4, 0)
    st = np.zeros((n, 4, 2), np.float32)
    for i, pl in enumerate(baked.placements):
        w, h = baked.atlases[pl.atlas].size
        u0, u1 = pl.x / w, (pl.x + pl.w) / w
        v0, v1 = 1.0 - (pl.y + pl.h) / h, 1.0 - pl.y / h  # V up; texel y down from the top
        st[i] = [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
    mesh.CreatePointsAttr(vec3f(corners))
    mesh.CreateFaceVertexCountsAttr(ints(np.full(n, 4, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(ints(np.arange(4 * n, dtype=np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreateNormalsAttr(vec3f(normals))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if n:
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(
            np.stack([corners.min(0), corners.max(0)]).astype(np.float32)))
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(vec2f(st))
    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    atlas_of = np.array([pl.atlas for pl in baked.placements], np.int32)
    if len(atlas_mats) == 1:
        binding.Bind(atlas_mats[0])
    elif atlas_mats:
        for a, um in enumerate(atlas_mats):
            subset = binding.CreateMaterialBindSubset(
                f"atlas{a}", ints(np.nonzero(atlas_of == a)[0]), UsdGeom.Tokens.face)
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(um)
        binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
    return mesh


def _cloud_attributes(prim, cloud: BillboardCloud, baked: BakedTextures) -> None:
    """Exact billboard planes, carried faces, placements and stats (for usd_read)."""
    T = Sdf.ValueTypeNames
    bbs = cloud.billboards
    n = len(bbs)

    def stack(attr, width):
        return np.array([np.asarray(getattr(b, attr), np.float64).reshape(width) for b in bbs],
                        np.float64).reshape(n, width)

    for attr, width in (("normal", 3), ("origin", 3), ("axis_u", 3), ("axis_v", 3), ("size", 2)):
        set_custom(prim, schema.attr("billboard", input_name(attr)), T.DoubleArray, doubles(stack(attr, width)))
    set_custom(prim, schema.BILLBOARD_OFFSET, T.DoubleArray, doubles(np.array([b.offset for b in bbs], np.float64)))
    set_custom(prim, schema.BILLBOARD_MAX_ERROR, T.DoubleArray, doubles(np.array([b.max_error for b in bbs], np.float64)))
    set_custom(prim, schema.BILLBOARD_COVERAGE, T.DoubleArray, doubles(np.array([b.coverage for b in bbs], np.float64)))
    counts = np.array([len(b.faces) for b in bbs], np.int32)
    flat = np.concatenate([np.asarray(b.faces, np.int32).reshape(-1) for b in bbs]) if n else np.zeros(0, np.int32)
    set_custom(prim, schema.BILLBOARD_FACE_COUNTS, T.IntArray, ints(counts))
    set_custom(prim, schema.BILLBOARD_FACES, T.IntArray, ints(flat))
    set_custom(prim, schema.CLOUD_BARK_FACES, T.IntArray, ints(np.asarray(cloud.bark_faces, np.int32)))
    set_custom(prim, schema.CLOUD_EPSILON, T.Double, float(cloud.epsilon))
    set_custom(prim, schema.CLOUD_STATS, T.String, to_json(cloud.stats))
    pl = np.array([(p.atlas, p.x, p.y, p.w, p.h) for p in baked.placements], np.int32).reshape(-1, 5)
    set_custom(prim, schema.BAKE_PLACEMENTS, T.IntArray, ints(pl))
    set_custom(prim, schema.BAKE_TEXELS_PER_METER, T.Double, float(baked.texels_per_meter))
    set_custom(prim, schema.BAKE_BANDS, T.Int, int(baked.bands))
    set_custom(prim, schema.BAKE_SIDES, T.Int, int(baked.sides))
    set_custom(prim, schema.BAKE_CHANNELS, T.Int, int(baked.channels))
    set_custom(prim, schema.BAKE_GUTTER, T.Int, int(baked.gutter))
    set_custom(prim, schema.BAKE_STATS, T.String, to_json(baked.stats))


def _plant_attributes(prim, plant: Plant, transfer: Transfer) -> None:
    """Exact plant and transfer data the standard Mesh attributes lose (float64 positions,
    per-face flags, provenance)."""
    T = Sdf.ValueTypeNames
    set_custom(prim, schema.PLANT_NAME, T.String, plant.name)
    set_custom(prim, schema.PLANT_DOUBLE_SIDED, T.BoolArray,
            Vt.BoolArray(np.asarray(plant.double_sided, bool).reshape(-1).tolist()))
    set_custom(prim, schema.PLANT_LEAF_ID, T.IntArray, ints(plant.leaf_id))
    set_custom(prim, schema.PLANT_SOURCE, T.String, source_label(plant))
    set_custom(prim, schema.PLANT_SOURCE_SHA256, T.String, plant.source_sha256 or "")
    set_custom(prim, schema.PLANT_SOURCE_UP_AXIS, T.String, plant.source_up_axis)
    set_custom(prim, schema.PLANT_SOURCE_METERS_PER_UNIT, T.Double, float(plant.source_meters_per_unit))
    set_custom(prim, schema.PLANT_CLEANUP_REPORT, T.String, to_json(plant.cleanup_report))
    set_custom(prim, schema.PLANT_WARNINGS, T.StringArray, Vt.StringArray(list(map(str, plant.warnings))))
    set_custom(prim, schema.TRANSFER_BANDS, T.Int, int(transfer.bands))
    set_custom(prim, schema.TRANSFER_EFFECTS, T.StringArray, Vt.StringArray(list(transfer.effects)))
    set_custom(prim, schema.TRANSFER_SAMPLES, T.Int, int(transfer.samples))
    set_custom(prim, schema.TRANSFER_SEED, T.Int, int(transfer.seed))
    set_custom(prim, schema.TRANSFER_BACKEND, T.String, str(transfer.backend))
    set_custom(prim, schema.TRANSFER_STATS, T.String, to_json(transfer.stats))


