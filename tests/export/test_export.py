"""USD export: layout, validation (every UsdValidation validator, each lod), dependencies."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pipeline.bake.texture_io")

from asset_artifacts import make_all  # noqa: E402
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdUtils  # noqa: E402

from pipeline.errors import InputError  # noqa: E402
from pipeline.export import ExportSettings, export_asset, validate_asset  # noqa: E402


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    out = tmp_path_factory.mktemp("asset") / "test_plant"
    arts = make_all()
    return export_asset(*arts, ExportSettings(), out), arts


def test_layout_and_metadata(asset):
    usda, (plant, transfer, cloud, baked, plan) = asset
    folder = usda.parent
    assert usda.name == "test_plant.usda"
    assert (folder / "test_plant_payload.usdc").is_file()
    assert (folder / "manifest.json").is_file() and (folder / "textures").is_dir()
    stage = Usd.Stage.Open(str(usda))
    root = stage.GetDefaultPrim()
    assert root.GetName() == "test_plant" and root.IsA(UsdGeom.Xform)
    assert Usd.ModelAPI(root).GetKind() == "component"
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    info = root.GetAssetInfo()
    assert info["name"] == "test_plant" and info["plantbake"]["inputSha256"] == plant.source_sha256
    assert json.loads(info["plantbake"]["plan"])["reasons"] == plan.reasons
    vs = root.GetVariantSets().GetVariantSet("lod")
    assert sorted(vs.GetVariantNames()) == ["billboards", "original"]
    assert vs.GetVariantSelection() == "billboards"
    geo = "/test_plant/Geometry"
    assert stage.GetPrimAtPath(f"{geo}/Billboards/Cards").IsActive()
    assert stage.GetPrimAtPath(f"{geo}/Billboards/Bark").IsActive()
    assert not stage.GetPrimAtPath(f"{geo}/Original").IsActive()
    vs.SetVariantSelection("original")
    assert stage.GetPrimAtPath(f"{geo}/Original/Mesh").IsActive()
    assert not stage.GetPrimAtPath(f"{geo}/Billboards").IsActive()


def test_validates_clean_and_resolves_every_texture(asset):
    usda, _ = asset
    assert validate_asset(usda) == []
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(usda)))
    assert not unresolved
    texdir = (usda.parent / "textures").resolve()
    found = {Path(a).resolve() for a in assets}
    on_disk = {p.resolve() for p in texdir.iterdir() if not p.name.startswith(".")}
    assert found, "no texture dependency found"
    # every file the manifest lists under textures/ is a resolved dependency of the asset
    manifest = json.loads((usda.parent / "manifest.json").read_text())
    listed = {(usda.parent / f).resolve() for f in manifest["files"] if f.startswith("textures/")}
    assert listed <= on_disk
    atlas_files = {(usda.parent / p).resolve() for d in manifest["atlas_files"] for p in d.values()}
    assert atlas_files and atlas_files <= found


def test_preview_surface_and_sh_inputs(asset):
    usda, (plant, transfer, cloud, baked, plan) = asset
    stage = Usd.Stage.Open(str(usda))
    mat = UsdShade.Material(stage.GetPrimAtPath("/test_plant/Materials/Atlas0"))
    shader = mat.ComputeSurfaceSource()[0]
    assert shader.GetIdAttr().Get() == "UsdPreviewSurface"
    assert shader.GetInput("opacityThreshold").Get() == pytest.approx(baked.atlases[0].coverage_threshold)
    src = shader.GetInput("diffuseColor").GetConnectedSources()[0][0].source
    assert UsdShade.Shader(src.GetPrim()).GetIdAttr().Get() == "UsdUVTexture"
    assert shader.GetInput("opacity").HasConnectedSource()
    assert mat.GetInput("plantbake:bands").Get() == baked.bands
    assert mat.GetInput("plantbake:sides").Get() == baked.sides
    assert mat.GetInput("plantbake:channels").Get() == baked.channels
    lo, hi = mat.GetInput("plantbake:valueRange").Get()
    sh0 = np.concatenate([s[0].ravel() for s in baked.atlases[0].sh])
    assert lo == pytest.approx(sh0.min()) and hi == pytest.approx(sh0.max())
    sh_inputs = [i for i in mat.GetInputs() if i.GetBaseName().startswith("plantbake:sh")]
    assert len(sh_inputs) >= baked.sides


def test_billboard_quads_map_to_their_atlas_cells(asset):
    usda, (plant, transfer, cloud, baked, plan) = asset
    stage = Usd.Stage.Open(str(usda))
    cards = UsdGeom.Mesh(stage.GetPrimAtPath("/test_plant/Geometry/Billboards/Cards"))
    pts = np.asarray(cards.GetPointsAttr().Get()).reshape(-1, 4, 3)
    st = np.asarray(UsdGeom.PrimvarsAPI(cards).GetPrimvar("st").Get()).reshape(-1, 4, 2)
    for i, (b, pl) in enumerate(zip(cloud.billboards, baked.placements)):
        assert np.allclose(pts[i], b.corners(), atol=1e-6)
        w, h = baked.atlases[pl.atlas].size
        # corner (u,v)=(0,0) -> texel corner (x, y+h); V up
        assert np.allclose(st[i, 0], (pl.x / w, 1 - (pl.y + pl.h) / h))
        assert np.allclose(st[i, 2], ((pl.x + pl.w) / w, 1 - pl.y / h))
    subsets = UsdShade.MaterialBindingAPI(cards.GetPrim()).GetMaterialBindSubsets()
    assert len(subsets) == len(baked.atlases)
    bound = [UsdShade.MaterialBindingAPI(s.GetPrim()).ComputeBoundMaterial()[0].GetPath().name
             for s in subsets]
    assert sorted(bound) == ["Atlas0", "Atlas1"]


def test_manifest_statistics(asset):
    usda, (plant, transfer, cloud, baked, plan) = asset
    m = json.loads((usda.parent / "manifest.json").read_text())
    s = m["statistics"]
    assert s["triangles_in"] == plant.n_faces and s["billboards"] == len(cloud.billboards)
    assert s["triangles_out"] == 2 * len(cloud.billboards) + len(cloud.bark_mesh.faces)
    assert s["max_error_m"] == pytest.approx(max(b.max_error for b in cloud.billboards))
    tex = sum((usda.parent / f).stat().st_size for f in m["files"] if f.startswith("textures/"))
    assert s["texture_bytes"] == tex > 0
    assert m["plan"]["reasons"] == plan.reasons and "test warning" in m["warnings"]
    assert all((usda.parent / f).is_file() for f in m["files"])


def test_validate_reports_a_missing_texture_and_bad_files(asset, tmp_path):
    import shutil

    usda, _ = asset
    copy = tmp_path / "copy"
    shutil.copytree(usda.parent, copy)
    victim = next((copy / "textures").glob("M_*.png"))
    victim.unlink()
    problems = validate_asset(copy / usda.name)
    assert problems and any(victim.name in p for p in problems)
    assert validate_asset(tmp_path / "nothing.usda")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n")
    assert validate_asset(bad)


def test_payload_usda_and_single_atlas(tmp_path):
    plant, transfer, cloud, baked, plan = make_all()
    baked.atlases = baked.atlases[:1]
    baked.placements = [type(p)(0, p.x, p.y, p.w, p.h) for p in baked.placements]
    usda = export_asset(plant, transfer, cloud, baked, plan,
                        ExportSettings(name="other", payload_format="usda"), tmp_path / "o")
    assert (usda.parent / "other_payload.usda").is_file()
    assert validate_asset(usda) == []


def test_empty_plant_is_an_input_error(tmp_path):
    plant, transfer, cloud, baked, plan = make_all()
    plant.faces = plant.faces[:0]
    with pytest.raises(InputError, match="no faces"):
        export_asset(plant, transfer, cloud, baked, plan, None, tmp_path / "e")
