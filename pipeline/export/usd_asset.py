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

The ``lod`` variants (``billboards`` default, ``original``) deactivate the other group, so a
viewer draws one level of detail. Everything needed to rebuild the pipeline artifacts exactly
(``pipeline.export.usd_read``) is stored as ``plantbake:`` attributes beside the standard geometry.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import __version__
from pipeline.errors import InputError, SettingsError
from pipeline.model import (
    BakedTextures,
    BarkMesh,
    BillboardCloud,
    EffectPlan,
    Material,
    Plant,
    Transfer,
)

ASSET_VERSION = 1
MANIFEST_VERSION = 1
LOD_VARIANTS = ("billboards", "original")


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
    from pxr import Tf

    raw = name or plant.name or "plant"
    ident = Tf.MakeValidIdentifier(str(raw))
    return ident or "plant"


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _json(obj: Any) -> str:
    return json.dumps(obj, default=_json_default, sort_keys=True)


def _json_default(o: Any):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    return str(o)


# --------------------------------------------------------------------------------------------
# small USD helpers


def _vec3f(a: np.ndarray):
    from pxr import Vt

    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, np.float32).reshape(-1, 3))


def _vec2f(a: np.ndarray):
    from pxr import Vt

    return Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(a, np.float32).reshape(-1, 2))


def _ints(a: np.ndarray):
    from pxr import Vt

    return Vt.IntArray.FromNumpy(np.ascontiguousarray(a, np.int32).reshape(-1))


def _floats(a: np.ndarray):
    from pxr import Vt

    return Vt.FloatArray.FromNumpy(np.ascontiguousarray(a, np.float32).reshape(-1))


def _doubles(a: np.ndarray):
    from pxr import Vt

    return Vt.DoubleArray.FromNumpy(np.ascontiguousarray(a, np.float64).reshape(-1))


def _custom(prim, name: str, type_name, value) -> None:
    attr = prim.CreateAttribute(name, type_name, custom=True)
    attr.Set(value)


def _write_png(rgba: np.ndarray, path: Path) -> None:
    """(H, W, 4|3) uint8 or float in [0,1] -> PNG, straight alpha, row 0 at the top."""
    from PIL import Image

    a = np.asarray(rgba)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(np.nan_to_num(a) * 255.0), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    mode = "RGBA" if a.shape[2] == 4 else "RGB"
    Image.fromarray(np.ascontiguousarray(a[:, :, :4]), mode).save(path, optimize=False)


def _preview_surface(stage, mat_path: str, *, color_file: str | None, base_color: np.ndarray,
                     opacity_from_texture: bool, cutoff: float | None, wrap: str = "repeat"):
    """A complete UsdPreviewSurface material; returns the UsdShade.Material."""
    from pxr import Gf, Sdf, UsdShade

    material = UsdShade.Material.Define(stage, mat_path)
    surface = UsdShade.Shader.Define(stage, f"{mat_path}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    bc = np.asarray(base_color, np.float64).reshape(-1)
    if color_file is not None:
        reader = UsdShade.Shader.Define(stage, f"{mat_path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        reader_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(stage, f"{mat_path}/ColorTexture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(color_file))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader_out)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
        # base_color factor is linear; scale multiplies the decoded (linear) texture
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*[float(x) for x in bc[:4]]))
        rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
        if opacity_from_texture:
            a = tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
            surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(a)
    else:
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(
            Gf.Vec3f(*[float(x) for x in bc[:3]]))
        if bc.size > 3 and bc[3] < 1.0:
            surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(bc[3]))
    if cutoff is not None:
        surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(float(cutoff))
    out = surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(out)
    return material


def _mesh(stage, path: str, positions, faces, uvs, face_material, materials_usd, *,
          double_sided: bool, coeffs: np.ndarray | None):
    """A triangle Mesh with faceVarying st, per-material GeomSubsets and transfer primvars."""
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    positions = np.asarray(positions)
    faces = np.asarray(faces, np.int32).reshape(-1, 3)
    mesh.CreatePointsAttr(_vec3f(positions))
    mesh.CreateFaceVertexCountsAttr(_ints(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(_ints(faces))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    if len(positions):
        lo, hi = positions.min(0), positions.max(0)
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    pv = UsdGeom.PrimvarsAPI(mesh)
    st = pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(_vec2f(np.asarray(uvs, np.float32).reshape(-1, 2)))
    _transfer_primvars(mesh.GetPrim(), coeffs)
    face_material = np.asarray(face_material, np.int32).reshape(-1)
    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    used = np.unique(face_material) if len(face_material) else np.zeros(0, np.int32)
    if len(used) == 1:
        binding.Bind(materials_usd[int(used[0])])
    else:
        for m in used:
            idx = np.nonzero(face_material == m)[0]
            subset = binding.CreateMaterialBindSubset(
                f"mat{int(m)}", _ints(idx), UsdGeom.Tokens.face)
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(materials_usd[int(m)])
        if len(used):
            binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
    _custom(mesh.GetPrim(), "plantbake:faceMaterial", Sdf.ValueTypeNames.IntArray, _ints(face_material))
    # points are float32; the exact float64 positions travel beside them for the round trip
    _custom(mesh.GetPrim(), "plantbake:positions", Sdf.ValueTypeNames.DoubleArray, _doubles(positions))
    return mesh


def _transfer_primvars(prim, coeffs: np.ndarray | None) -> None:
    """coeffs (V, S, K, C) -> primvars:plantbake:transferFront / Back, vertex, elementSize K*C."""
    from pxr import Sdf, UsdGeom

    if coeffs is None:
        return
    coeffs = np.asarray(coeffs, np.float32)
    v, s, k, c = coeffs.shape
    pv = UsdGeom.PrimvarsAPI(prim)
    for side, label in zip(range(s), ("transferFront", "transferBack")):
        p = pv.CreatePrimvar(f"plantbake:{label}", Sdf.ValueTypeNames.FloatArray,
                             UsdGeom.Tokens.vertex, k * c)
        p.Set(_floats(coeffs[:, side]))
    _custom(prim, "plantbake:transfer:shape", Sdf.ValueTypeNames.IntArray, _ints(np.array([v, s, k, c])))
    _custom(prim, "plantbake:transfer:channelOrder", Sdf.ValueTypeNames.String,
            "per vertex: channel k-major, index k*C + c; C = bands^2, SH index l*l+l+m")


# --------------------------------------------------------------------------------------------
# the asset


def export_asset(plant: Plant, transfer: Transfer, cloud: BillboardCloud, baked: BakedTextures,
                 plan: EffectPlan, settings: ExportSettings | None, outdir: str | Path) -> Path:
    """Write the asset into the folder ``outdir`` (created; must be empty or absent) and return
    the root layer path ``outdir/<name>.usda``."""
    from pxr import Sdf, Usd, UsdGeom

    from pipeline.bake import texture_io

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
    _stage_metadata(stage, name)
    root = UsdGeom.Xform.Define(stage, f"/{name}")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Scope.Define(stage, f"/{name}/Materials")
    UsdGeom.Scope.Define(stage, f"/{name}/Geometry")

    # plant materials (original mesh and bark), with their source textures as PNG
    plant_mats = []
    used_names: set[str] = set()
    for i, m in enumerate(plant.materials):
        ident = _unique_ident(m.name or f"material{i}", used_names, prefix="M_")
        color_file = None
        if m.texture is not None:
            fname = f"textures/{ident}.png"
            _write_png(m.texture, outdir / fname)
            color_file = f"./{fname}"
        cutoff = float(m.alpha_cutoff) if m.alpha_mode == "MASK" else (
            0.0 if m.alpha_mode == "BLEND" else None)
        um = _preview_surface(stage, f"/{name}/Materials/{ident}", color_file=color_file,
                              base_color=m.base_color, opacity_from_texture=m.alpha_tested,
                              cutoff=cutoff)
        _material_description(um, m, i)
        plant_mats.append(um)

    # atlases: texture_io files (explicit mips) + a colour preview PNG for generic viewers
    atlas_mats = []
    atlas_files: list[dict[str, str]] = []
    for a, atlas in enumerate(baked.atlases):
        stem = f"atlas{a}"
        paths = texture_io.write_atlas(atlas, texdir, stem)
        rel = {str(k): "./" + Path(os.path.relpath(Path(p), outdir)).as_posix()
               for k, p in paths.items()}
        preview = _color_preview(atlas, rel, texdir, stem, outdir)
        um = _preview_surface(stage, f"/{name}/Materials/Atlas{a}", color_file=preview,
                              base_color=np.ones(4), opacity_from_texture=True,
                              cutoff=float(atlas.coverage_threshold), wrap="clamp")
        _atlas_description(um, atlas, baked, rel, preview)
        atlas_mats.append(um)
        atlas_files.append(rel)

    # LOD billboards: the quads (+ the bark mesh)
    UsdGeom.Scope.Define(stage, f"/{name}/Geometry/Billboards")
    cards = _billboard_mesh(stage, f"/{name}/Geometry/Billboards/Cards", cloud, baked, atlas_mats)
    if cloud.bark_mesh is not None and len(cloud.bark_mesh.faces):
        bm = cloud.bark_mesh
        _mesh(stage, f"/{name}/Geometry/Billboards/Bark", bm.positions, bm.faces, bm.uvs,
              bm.face_material, plant_mats, double_sided=False, coeffs=bm.coeffs)
    _cloud_attributes(cards.GetPrim(), cloud, baked)

    # LOD original: the cleaned mesh with per-vertex transfer
    UsdGeom.Scope.Define(stage, f"/{name}/Geometry/Original")
    orig = _mesh(stage, f"/{name}/Geometry/Original/Mesh", plant.positions, plant.faces,
                 plant.uvs, plant.face_material, plant_mats,
                 double_sided=bool(np.any(plant.double_sided)), coeffs=transfer.coeffs)
    _plant_attributes(orig.GetPrim(), plant, transfer)
    stage.GetRootLayer().Save()

    # ---- root layer: metadata, variants, payload
    info = {
        "name": name,
        "version": str(ASSET_VERSION),
        "identifier": Sdf.AssetPath(f"./{name}.usda"),
        "plantbake": {
            "version": __version__,
            "inputSha256": plant.source_sha256 or "",
            "input": str(plant.source) if plant.source else "",
            "settings": _json(settings.manifest_extra.get("settings", settings.to_dict())),
            "plan": _json(plan.to_dict()),
        },
    }
    rstage = Usd.Stage.CreateNew(str(root_path))
    _stage_metadata(rstage, name)
    rprim = UsdGeom.Xform.Define(rstage, f"/{name}").GetPrim()
    rstage.SetDefaultPrim(rprim)
    Usd.ModelAPI(rprim).SetKind("component")
    Usd.ModelAPI(rprim).SetAssetInfo(info)
    rprim.GetPayloads().AddPayload(f"./{payload_name}", f"/{name}")
    vset = rprim.GetVariantSets().AddVariantSet("lod")
    for variant in LOD_VARIANTS:
        vset.AddVariant(variant)
    for variant, hide in (("billboards", "Original"), ("original", "Billboards")):
        vset.SetVariantSelection(variant)
        with vset.GetVariantEditContext():
            # an 'over' deactivating the other level of detail (its prims are not composed)
            rstage.OverridePrim(f"/{name}/Geometry/{hide}").SetActive(False)
    vset.SetVariantSelection("billboards")
    rstage.GetRootLayer().Save()

    _write_manifest(outdir, name, plant, transfer, cloud, baked, plan, settings, atlas_files)
    return root_path


def _stage_metadata(stage, name: str) -> None:
    from pxr import UsdGeom

    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetMetadata("comment", f"plantbake {__version__} asset '{name}'")


def _unique_ident(raw: str, used: set[str], prefix: str) -> str:
    from pxr import Tf

    ident = prefix + Tf.MakeValidIdentifier(raw)
    base, n = ident, 1
    while ident in used:
        ident = f"{base}_{n}"
        n += 1
    used.add(ident)
    return ident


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
    from pxr import Gf, Sdf

    def inp(n, t, v):
        material.CreateInput(f"plantbake:{n}", t).Set(v)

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
    _write_png(atlas.color[0], texdir / fname)
    return "./" + Path(os.path.relpath(texdir / fname, outdir)).as_posix()


def _atlas_description(material, atlas, baked: BakedTextures, rel: dict[str, str],
                       preview: str) -> None:
    """SH texture files and their description as plantbake:* material inputs."""
    from pxr import Gf, Sdf, Vt

    def inp(n, t, v):
        material.CreateInput(f"plantbake:{n}", t).Set(v)

    keys = sorted(rel)
    for key in keys:
        inp(_input_name(key), Sdf.ValueTypeNames.Asset, Sdf.AssetPath(rel[key]))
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
    enc = getattr(_texture_io(), "SH_ENCODING", "linear float SH transfer coefficients, "
                  "explicit mip levels, dilated under empty texels")
    inp("encoding", Sdf.ValueTypeNames.String, str(enc))
    lo, hi = _sh_range(atlas)
    inp("valueRange", Sdf.ValueTypeNames.Float2, Gf.Vec2f(lo, hi))


def _texture_io():
    from pipeline.bake import texture_io

    return texture_io


def _input_name(key: str) -> str:
    """texture_io key ('sh_front', 'color') -> material input name (camelCase, 'shFront')."""
    from pxr import Tf

    parts = [p for p in str(key).replace("-", "_").split("_") if p]
    camel = parts[0] + "".join(p[:1].upper() + p[1:] for p in parts[1:]) if parts else "file"
    return Tf.MakeValidIdentifier(camel)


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
    from pxr import Sdf, UsdGeom, UsdShade, Vt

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
    mesh.CreatePointsAttr(_vec3f(corners))
    mesh.CreateFaceVertexCountsAttr(_ints(np.full(n, 4, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(_ints(np.arange(4 * n, dtype=np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    mesh.CreateNormalsAttr(_vec3f(normals))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if n:
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(
            np.stack([corners.min(0), corners.max(0)]).astype(np.float32)))
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(_vec2f(st))
    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    atlas_of = np.array([pl.atlas for pl in baked.placements], np.int32)
    if len(atlas_mats) == 1:
        binding.Bind(atlas_mats[0])
    elif atlas_mats:
        for a, um in enumerate(atlas_mats):
            subset = binding.CreateMaterialBindSubset(
                f"atlas{a}", _ints(np.nonzero(atlas_of == a)[0]), UsdGeom.Tokens.face)
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(um)
        binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
    return mesh


def _cloud_attributes(prim, cloud: BillboardCloud, baked: BakedTextures) -> None:
    """Exact billboard planes, carried faces, placements and stats (for usd_read)."""
    from pxr import Sdf

    T = Sdf.ValueTypeNames
    bbs = cloud.billboards
    n = len(bbs)

    def stack(attr, width):
        return np.array([np.asarray(getattr(b, attr), np.float64).reshape(width) for b in bbs],
                        np.float64).reshape(n, width)

    for attr, width in (("normal", 3), ("origin", 3), ("axis_u", 3), ("axis_v", 3), ("size", 2)):
        _custom(prim, f"plantbake:billboard:{_input_name(attr)}", T.DoubleArray, _doubles(stack(attr, width)))
    _custom(prim, "plantbake:billboard:offset", T.DoubleArray, _doubles(np.array([b.offset for b in bbs], np.float64)))
    _custom(prim, "plantbake:billboard:maxError", T.DoubleArray, _doubles(np.array([b.max_error for b in bbs], np.float64)))
    _custom(prim, "plantbake:billboard:coverage", T.DoubleArray, _doubles(np.array([b.coverage for b in bbs], np.float64)))
    counts = np.array([len(b.faces) for b in bbs], np.int32)
    flat = np.concatenate([np.asarray(b.faces, np.int32).reshape(-1) for b in bbs]) if n else np.zeros(0, np.int32)
    _custom(prim, "plantbake:billboard:faceCounts", T.IntArray, _ints(counts))
    _custom(prim, "plantbake:billboard:faces", T.IntArray, _ints(flat))
    _custom(prim, "plantbake:cloud:barkFaces", T.IntArray, _ints(np.asarray(cloud.bark_faces, np.int32)))
    _custom(prim, "plantbake:cloud:epsilon", T.Double, float(cloud.epsilon))
    _custom(prim, "plantbake:cloud:stats", T.String, _json(cloud.stats))
    pl = np.array([(p.atlas, p.x, p.y, p.w, p.h) for p in baked.placements], np.int32).reshape(-1, 5)
    _custom(prim, "plantbake:bake:placements", T.IntArray, _ints(pl))
    _custom(prim, "plantbake:bake:texelsPerMeter", T.Double, float(baked.texels_per_meter))
    _custom(prim, "plantbake:bake:bands", T.Int, int(baked.bands))
    _custom(prim, "plantbake:bake:sides", T.Int, int(baked.sides))
    _custom(prim, "plantbake:bake:channels", T.Int, int(baked.channels))
    _custom(prim, "plantbake:bake:gutter", T.Int, int(baked.gutter))
    _custom(prim, "plantbake:bake:stats", T.String, _json(baked.stats))


def _plant_attributes(prim, plant: Plant, transfer: Transfer) -> None:
    """Exact plant and transfer data the standard Mesh attributes lose (float64 positions,
    per-face flags, provenance)."""
    from pxr import Sdf, Vt

    T = Sdf.ValueTypeNames
    _custom(prim, "plantbake:plant:name", T.String, plant.name)
    _custom(prim, "plantbake:plant:doubleSided", T.BoolArray,
            Vt.BoolArray(np.asarray(plant.double_sided, bool).reshape(-1).tolist()))
    _custom(prim, "plantbake:plant:leafId", T.IntArray, _ints(plant.leaf_id))
    _custom(prim, "plantbake:plant:source", T.String, str(plant.source) if plant.source else "")
    _custom(prim, "plantbake:plant:sourceSha256", T.String, plant.source_sha256 or "")
    _custom(prim, "plantbake:plant:sourceUpAxis", T.String, plant.source_up_axis)
    _custom(prim, "plantbake:plant:sourceMetersPerUnit", T.Double, float(plant.source_meters_per_unit))
    _custom(prim, "plantbake:plant:cleanupReport", T.String, _json(plant.cleanup_report))
    _custom(prim, "plantbake:plant:warnings", T.StringArray, Vt.StringArray(list(map(str, plant.warnings))))
    _custom(prim, "plantbake:transfer:bands", T.Int, int(transfer.bands))
    _custom(prim, "plantbake:transfer:effects", T.StringArray, Vt.StringArray(list(transfer.effects)))
    _custom(prim, "plantbake:transfer:samples", T.Int, int(transfer.samples))
    _custom(prim, "plantbake:transfer:seed", T.Int, int(transfer.seed))
    _custom(prim, "plantbake:transfer:backend", T.String, str(transfer.backend))
    _custom(prim, "plantbake:transfer:stats", T.String, _json(transfer.stats))


def _write_manifest(outdir: Path, name: str, plant: Plant, transfer: Transfer,
                    cloud: BillboardCloud, baked: BakedTextures, plan: EffectPlan,
                    settings: ExportSettings, atlas_files: list[dict[str, str]]) -> Path:
    files = sorted(p.relative_to(outdir).as_posix() for p in outdir.rglob("*")
                   if p.is_file() and p.name != "manifest.json")
    tex_bytes = sum((outdir / f).stat().st_size for f in files if f.startswith("textures/"))
    bark_tris = int(len(cloud.bark_mesh.faces)) if cloud.bark_mesh is not None else 0
    errors = [float(b.max_error) for b in cloud.billboards]
    manifest: dict[str, Any] = {
        "manifest_version": MANIFEST_VERSION,
        "name": name,
        "asset_version": ASSET_VERSION,
        "plantbake_version": __version__,
        "root_layer": f"{name}.usda",
        "input": {"path": str(plant.source) if plant.source else None,
                  "sha256": plant.source_sha256},
        "settings": settings.to_dict(),
        "plan": plan.to_dict(),
        "stages": {},
        "statistics": {
            "triangles_in": int(plant.n_faces),
            "vertices_in": int(plant.n_vertices),
            "billboards": len(cloud.billboards),
            "bark_triangles": bark_tris,
            "triangles_out": 2 * len(cloud.billboards) + bark_tris,
            "max_error_m": max(errors) if errors else 0.0,
            "epsilon": float(cloud.epsilon),  # as the cluster stage defines it (fraction of the diameter)
            "atlases": len(baked.atlases),
            "atlas_sizes": [list(a.size) for a in baked.atlases],
            "texture_bytes": int(tex_bytes),
            "bands": int(baked.bands), "sides": int(baked.sides), "channels": int(baked.channels),
            "transfer_samples": int(transfer.samples),
        },
        "atlas_files": atlas_files,
        "files": files + ["manifest.json"],
        "warnings": list(map(str, plant.warnings)),
    }
    extra = dict(settings.manifest_extra)
    for key, value in extra.items():
        if key == "warnings":
            manifest["warnings"] = manifest["warnings"] + [w for w in value if w not in manifest["warnings"]]
        elif key == "statistics":
            manifest["statistics"].update(value)
        else:
            manifest[key] = value
    path = outdir / "manifest.json"
    tmp = outdir / ".manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2, default=_json_default, sort_keys=False))
    os.replace(tmp, path)
    return path


def update_manifest(asset_dir: str | Path, **fields: Any) -> dict:
    """Merge fields into an asset's manifest.json (the job adds the export stage's cost)."""
    path = Path(asset_dir) / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest.update(fields)
    tmp = path.with_name(".manifest.json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, default=_json_default))
    os.replace(tmp, path)
    return manifest


# --------------------------------------------------------------------------------------------
# validation


def validate_asset(path: str | Path) -> list[str]:
    """Problems of a USD file: every UsdValidation error (in each ``lod`` variant when the file
    has that variant set), unresolved dependencies, missing defaultPrim. [] means clean."""
    from pxr import Sdf, Usd, UsdUtils, UsdValidation

    path = Path(path)
    problems: list[str] = []
    if not path.is_file():
        return [f"{path}: file not found"]
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr raises Tf.ErrorException
        return [f"{path}: cannot open ({str(exc).strip().splitlines()[-1]})"]
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    default = stage.GetDefaultPrim()
    if not default:
        problems.append(f"{path}: no defaultPrim")
    variants = [None]
    if default and default.GetVariantSets().HasVariantSet("lod"):
        variants = default.GetVariantSets().GetVariantSet("lod").GetVariantNames()
    for variant in variants:
        if variant is not None:
            session = Sdf.Layer.CreateAnonymous(".usda")
            stage = Usd.Stage.Open(Sdf.Layer.FindOrOpen(str(path)), session)
            with Usd.EditContext(stage, session):
                stage.GetDefaultPrim().GetVariantSets().GetVariantSet("lod").SetVariantSelection(variant)
        for err in ctx.Validate(stage):
            if err.GetType() == UsdValidation.ValidationErrorType.Error:
                where = f" [lod={variant}]" if variant else ""
                problems.append(f"{err.GetIdentifier()}{where}: {err.GetMessage()}")
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(path)))
    for u in unresolved:
        problems.append(f"{path}: unresolved dependency {u}")
    for a in assets:
        if not Path(a).is_file():
            problems.append(f"{path}: missing file {a}")
    return problems
