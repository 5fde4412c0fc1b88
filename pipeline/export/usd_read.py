"""Read a plantbake USD asset back into pipeline artifacts (the renderer draws from exactly this).

The inverse of ``pipeline.export.usd_asset``: the billboard quads and their planes, the atlases with their
explicit mip chains (``pipeline.texture_io.read_atlas``), the bark mesh with its per-vertex
transfer, and the cleaned original mesh with materials, textures and per-vertex transfer.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.export import schema
from pipeline.errors import InputError
from pipeline.load.usd import check_layer_tree
from pipeline.paths import confine
from pipeline.model import (
    AtlasPlacement,
    BakedTextures,
    BarkMesh,
    Billboard,
    BillboardCloud,
    EffectPlan,
    Material,
    Plant,
    Transfer,
)
from pipeline.bake import texture_io
from pipeline.export.usd_geom import input_name as _input_name


@dataclass
class AssetData:
    """One asset as pipeline artifacts. ``path`` is the root layer; ``manifest`` the parsed
    manifest.json beside it ({} when absent)."""

    name: str
    plant: Plant
    transfer: Transfer
    cloud: BillboardCloud
    baked: BakedTextures
    plan: EffectPlan
    manifest: dict[str, Any]
    path: Path
    lod_chain: list[tuple[str, BillboardCloud, BakedTextures]] = field(default_factory=list)


def read_asset(usda_path: str | Path) -> AssetData:
    """Open ``<name>.usda`` (payload loaded, every lod composed) and rebuild the artifacts.
    Every file it names is confined to the asset folder (``pipeline.paths.confine``); a
    tampered or corrupt asset is an ``InputError`` naming it, never a traceback."""
    path = Path(usda_path)
    try:
        return _read_asset(path)
    except InputError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as exc:
        raise InputError(f"corrupt plantbake asset ({type(exc).__name__}: {str(exc)[:160]})", path) from None


def _read_asset(path: Path) -> AssetData:
    from pxr import Sdf, Usd

    if not path.is_file():
        raise InputError("asset not found", path)
    check_layer_tree(path)  # every layer it composes inside its folder, no cycle, no FIFO
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
    except Exception as exc:  # Tf.ErrorException
        raise InputError(f"not a readable USD file ({_last_line(exc)})", path) from None
    if layer is None:
        raise InputError("not a readable USD file", path)
    # a session layer turns every lod on, so both groups compose without touching the file
    stage = Usd.Stage.Open(layer, Sdf.Layer.CreateAnonymous(".usda"), Usd.Stage.LoadAll)
    root = stage.GetDefaultPrim()
    if not root:
        raise InputError("asset has no defaultPrim", path)
    name = root.GetName()
    vsets = root.GetVariantSets()
    levels = [v for v in (vsets.GetVariantSet("lod").GetVariantNames() if vsets.HasVariantSet("lod") else [])
              if v not in ("billboards", "original")]  # the coarser clouds of a lod chain
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for group in ["Billboards", "Original"] + [v.capitalize() for v in levels]:
            p = stage.GetPrimAtPath(f"/{name}/Geometry/{group}")
            if p:
                p.SetActive(True)
            else:
                stage.OverridePrim(f"/{name}/Geometry/{group}").SetActive(True)
    info = root.GetAssetInfo() or {}
    pb = info.get("plantbake", {})
    if not pb:
        raise InputError("not a plantbake asset (assetInfo has no 'plantbake' entry)", path)
    geo = f"/{name}/Geometry"
    orig = stage.GetPrimAtPath(f"{geo}/Original/Mesh")
    cards = stage.GetPrimAtPath(f"{geo}/Billboards/Cards")
    if not orig or not cards:
        raise InputError("asset lacks its Original/Mesh or Billboards/Cards prim", path)

    materials = _read_materials(stage, name, path)
    plant = _read_plant(orig, materials)
    transfer = _read_transfer(orig)
    baked = _read_baked(stage, name, cards, path)
    cloud = _read_cloud(cards, stage.GetPrimAtPath(f"{geo}/Billboards/Bark"))
    chain = []
    for level in levels:
        lcards = stage.GetPrimAtPath(f"{geo}/{level.capitalize()}/Cards")
        if not lcards:
            raise InputError(f"asset lacks the Cards of its lod variant '{level}'", path)
        chain.append((level, _read_cloud(lcards, stage.GetPrimAtPath(f"{geo}/{level.capitalize()}/Bark")),
                      _read_baked(stage, name, lcards, path, prefix=level.capitalize())))
    plan = _plan_from_json(pb.get("plan", "{}"))
    manifest = _read_manifest(path.parent / "manifest.json")
    return AssetData(name=name, plant=plant, transfer=transfer, cloud=cloud, baked=baked,
                     plan=plan, manifest=manifest, path=path, lod_chain=chain)


def _read_manifest(manifest_path: Path) -> dict:
    """The asset's manifest.json ({} when absent); corrupt or not an object: ``InputError``."""
    if not manifest_path.exists():
        return {}
    try:
        manifest = json.loads(manifest_path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"corrupt manifest.json ({exc})", manifest_path) from None
    except OSError as exc:
        raise InputError(f"cannot read manifest.json ({exc.strerror})", manifest_path) from None
    if not isinstance(manifest, dict):
        raise InputError("corrupt manifest.json (not a JSON object)", manifest_path)
    return manifest


def _asset_file(folder: Path, rel: str, path: Path, what: str) -> Path:
    """A file the asset ``path`` names (``rel``, relative to its folder), confined to the asset
    folder: an absolute path or one leaving the folder is refused, never opened."""
    return confine(rel, folder, folder, path, what=what, where="the asset folder")


def _last_line(exc: Exception) -> str:
    lines = str(exc).strip().splitlines()
    return lines[-1] if lines else type(exc).__name__


def _get(prim, name: str, default=None):
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasValue():
        return default
    return attr.Get()


def _np(prim, name: str, dtype, shape=None) -> np.ndarray:
    v = _get(prim, name)
    a = np.zeros(0, dtype) if v is None else np.asarray(v, dtype)
    return a.reshape(shape) if shape is not None else a


def _plan_from_json(text: str) -> EffectPlan:
    d = json.loads(text) if isinstance(text, str) else dict(text)
    known = {f.name for f in fields(EffectPlan)}
    return EffectPlan(**{k: v for k, v in d.items() if k in known})


def _read_materials(stage, name: str, path: Path) -> list[Material]:
    """Plant materials in their original order (plantbake:index), textures read from PNG."""
    from pxr import UsdShade

    found = []
    mats = stage.GetPrimAtPath(f"/{name}/Materials")
    for prim in mats.GetChildren() if mats else []:
        m = UsdShade.Material(prim)
        idx = m.GetInput(schema.INDEX)
        if not idx:
            continue
        val = {i.GetBaseName(): i.Get() for i in m.GetInputs() if i.GetBaseName().startswith(schema.NAMESPACE + ":")}
        val = {k.split(":", 1)[1]: v for k, v in val.items()}
        texture = None
        if val.get("hasTexture"):
            tex = UsdShade.Shader(stage.GetPrimAtPath(prim.GetPath().AppendChild("ColorTexture")))
            texture = _read_png(_asset_file(path.parent, tex.GetInput("file").Get().path, path,
                                            "material texture"), path)
        found.append((int(val["index"]), Material(
            name=str(val.get("name", prim.GetName())),
            base_color=np.asarray(val.get("baseColor", (1, 1, 1, 1)), np.float32),
            texture=texture, texture_path=val.get("sourceTexture"),
            alpha_mode=str(val.get("alphaMode", "OPAQUE")),
            alpha_cutoff=float(val.get("alphaCutoff", 0.5)),
            double_sided=bool(val.get("doubleSided", False)), role=str(val.get("role", "bark")),
            reflectance=np.asarray(val.get("reflectance", (0.2, 0.15, 0.1)), np.float32),
            transmittance=np.asarray(val.get("transmittance", (0, 0, 0)), np.float32))))
    found.sort(key=lambda t: t[0])
    return [m for _, m in found]


def _read_png(p: Path, asset: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(p) as im:
            return np.asarray(im.convert("RGBA"), np.uint8).copy()
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise InputError(f"cannot read the asset's texture {p.name!r}: {exc}", asset) from None


def _mesh_arrays(prim):
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(prim)
    points = np.asarray(mesh.GetPointsAttr().Get(), np.float64).reshape(-1, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), np.int32)
    if counts.size and np.any(counts != 3):
        raise InputError(f"{prim.GetPath()}: expected triangles", prim.GetStage().GetRootLayer().realPath)
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int32).reshape(-1, 3)
    st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").Get()
    uvs = np.asarray(st, np.float32).reshape(-1, 3, 2) if st is not None else np.zeros((len(faces), 3, 2), np.float32)
    face_material = _np(prim, schema.FACE_MATERIAL, np.int32)
    exact = _np(prim, schema.POSITIONS, np.float64)
    if exact.size == points.size:
        points = exact.reshape(-1, 3)
    return points, faces, uvs, face_material


def _read_coeffs(prim, shape_attr: str = schema.TRANSFER_SHAPE,
                 labels: tuple[str, str] = ("transferFront", "transferBack")) -> np.ndarray | None:
    """(V, S, K, C) per-vertex primvars written by usd_geom.transfer_primvars (None when absent);
    the bounce part with ``schema.TRANSFER_BOUNCE_SHAPE`` and the bounce labels."""
    from pxr import UsdGeom

    shape = _np(prim, shape_attr, np.int64)
    if shape.size != 4:
        return None
    v, s, k, c = (int(x) for x in shape)
    pv = UsdGeom.PrimvarsAPI(prim)
    sides = []
    for label in labels[:s]:
        sides.append(np.asarray(pv.GetPrimvar(schema.attr(label)).Get(), np.float32).reshape(v, k, c))
    return np.stack(sides, axis=1)


def _read_bounce(prim) -> np.ndarray | None:
    return _read_coeffs(prim, schema.TRANSFER_BOUNCE_SHAPE, ("bounceFront", "bounceBack"))


def _read_plant(prim, materials: list[Material]) -> Plant:
    points, faces, uvs, face_material = _mesh_arrays(prim)
    source = _get(prim, schema.PLANT_SOURCE, "")
    return Plant(
        name=_get(prim, schema.PLANT_NAME, prim.GetName()), positions=points, faces=faces,
        uvs=uvs, face_material=face_material, materials=materials,
        double_sided=_np(prim, schema.PLANT_DOUBLE_SIDED, bool),
        leaf_id=_np(prim, schema.PLANT_LEAF_ID, np.int32),
        source=Path(source) if source else None,
        source_sha256=_get(prim, schema.PLANT_SOURCE_SHA256, "") or None,
        source_up_axis=_get(prim, schema.PLANT_SOURCE_UP_AXIS, "Y"),
        source_meters_per_unit=float(_get(prim, schema.PLANT_SOURCE_METERS_PER_UNIT, 1.0)),
        cleanup_report=json.loads(_get(prim, schema.PLANT_CLEANUP_REPORT, "{}")),
        warnings=list(_get(prim, schema.PLANT_WARNINGS, []) or []),
    )


def _read_transfer(prim) -> Transfer:
    coeffs = _read_coeffs(prim)
    if coeffs is None:
        raise InputError(f"{prim.GetPath()}: no per-vertex transfer", prim.GetStage().GetRootLayer().realPath)
    return Transfer(coeffs=coeffs, bands=int(_get(prim, schema.TRANSFER_BANDS)),
                    effects=list(_get(prim, schema.TRANSFER_EFFECTS, []) or []),
                    samples=int(_get(prim, schema.TRANSFER_SAMPLES, 0)),
                    seed=int(_get(prim, schema.TRANSFER_SEED, 0)),
                    backend=str(_get(prim, schema.TRANSFER_BACKEND, "")),
                    stats=json.loads(_get(prim, schema.TRANSFER_STATS, "{}")), bounce=_read_bounce(prim))


def _read_cloud(cards, bark_prim) -> BillboardCloud:
    g = lambda n, w=None: _np(cards, schema.attr("billboard", n), np.float64,  # noqa: E731
                              (-1, w) if w else None)
    normal, origin, axis_u, axis_v, size = g("normal", 3), g("origin", 3), g("axisU", 3), g("axisV", 3), g("size", 2)
    offset, max_error, coverage = g("offset"), g("maxError"), g("coverage")
    counts = _np(cards, schema.BILLBOARD_FACE_COUNTS, np.int64)
    flat = _np(cards, schema.BILLBOARD_FACES, np.int32)
    splits = np.split(flat, np.cumsum(counts)[:-1]) if counts.size else []
    bbs = [Billboard(normal=normal[i], offset=float(offset[i]), origin=origin[i], axis_u=axis_u[i],
                     axis_v=axis_v[i], size=size[i], faces=splits[i].astype(np.int32),
                     max_error=float(max_error[i]), coverage=float(coverage[i]))
           for i in range(len(counts))]
    bark_mesh = None
    if bark_prim and bark_prim.IsValid():
        pts, faces, uvs, fm = _mesh_arrays(bark_prim)
        bark_mesh = BarkMesh(positions=pts, faces=faces, uvs=uvs, face_material=fm,
                             coeffs=_read_coeffs(bark_prim))
    return BillboardCloud(billboards=bbs, bark_faces=_np(cards, schema.CLOUD_BARK_FACES, np.int32),
                          bark_mesh=bark_mesh, epsilon=float(_get(cards, schema.CLOUD_EPSILON, 0.0)),
                          stats=json.loads(_get(cards, schema.CLOUD_STATS, "{}")))


def _read_baked(stage, name: str, cards, path: Path, prefix: str = "") -> BakedTextures:
    from pxr import UsdShade

    atlases = []
    i = 0
    while True:
        prim = stage.GetPrimAtPath(f"/{name}/Materials/{prefix}Atlas{i}")
        if not prim:
            break
        m = UsdShade.Material(prim)
        keys = list(m.GetInput(schema.TEXTURE_KEYS).Get() or [])
        paths = {}
        for key in keys:
            rel = m.GetInput(schema.attr(_input_name(key))).Get().path
            paths[key] = _asset_file(path.parent, rel, path, "atlas texture")
        atlases.append(texture_io.read_atlas(paths))
        i += 1
    pl = _np(cards, schema.BAKE_PLACEMENTS, np.int64, (-1, 5))
    return BakedTextures(
        atlases=atlases, placements=[AtlasPlacement(*(int(x) for x in row)) for row in pl],
        texels_per_meter=float(_get(cards, schema.BAKE_TEXELS_PER_METER, 0.0)),
        bands=int(_get(cards, schema.BAKE_BANDS, 0)), sides=int(_get(cards, schema.BAKE_SIDES, 0)),
        channels=int(_get(cards, schema.BAKE_CHANNELS, 0)),
        gutter=int(_get(cards, schema.BAKE_GUTTER, 0)),
        stats=json.loads(_get(cards, schema.BAKE_STATS, "{}")))
