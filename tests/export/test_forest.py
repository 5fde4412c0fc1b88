"""Forest scenes: layout the renderer reads, spacing, lights from the daylight model, validation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux
from scipy.spatial import cKDTree

from pipeline.daylight import sun_direction
from pipeline.errors import InputError, SettingsError
from pipeline.export.validate import validate_asset
from pipeline.export.forest import ForestSettings, make_forest, poisson_disk, scatter


@pytest.fixture()
def assets(tmp_path):
    """Two tiny component assets (stand-ins for baked plants: the forest only references them)."""
    paths = []
    for name in ("oak", "pine"):
        p = tmp_path / name / f"{name}.usda"
        p.parent.mkdir()
        stage = Usd.Stage.CreateNew(str(p))
        UsdGeom.SetStageUpAxis(stage, "Y")
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        x = UsdGeom.Xform.Define(stage, f"/{name}")
        stage.SetDefaultPrim(x.GetPrim())
        Usd.ModelAPI(x).SetKind("component")
        Usd.ModelAPI(x).SetAssetInfo({"plantbake": {"version": "stand-in"}})  # forest refuses others
        UsdGeom.Cube.Define(stage, f"/{name}/Box").CreateSizeAttr(0.5)
        stage.Save()
        paths.append(p)
    return paths


def test_poisson_disk_spacing_and_bounds():
    rng = np.random.default_rng(0)
    pts = poisson_disk(40.0, 20.0, 1.5, rng)
    d, _ = cKDTree(pts).query(pts, 2)
    assert d[:, 1].min() >= 1.5 - 1e-9
    assert np.all(np.abs(pts) <= [20.0, 10.0])
    # a maximal sampling: no empty disk of radius 2r anywhere inside (coverage check on a grid)
    g = np.stack(np.meshgrid(np.linspace(-19, 19, 40), np.linspace(-9, 9, 20)), -1).reshape(-1, 2)
    assert cKDTree(pts).query(g)[0].max() < 2 * 1.5


def test_scatter_count_seed_and_spacing():
    a, r = scatter(300, (30.0, 30.0), seed=4)
    b, _ = scatter(300, (30.0, 30.0), seed=4)
    c, _ = scatter(300, (30.0, 30.0), seed=5)
    assert a.shape == (300, 2) and np.array_equal(a, b) and not np.array_equal(a, c)
    d, _ = cKDTree(a).query(a, 2)
    assert d[:, 1].min() >= r - 1e-9 and r > 0.5 * math.sqrt(900 / 300)
    with pytest.raises(SettingsError, match="fit"):
        scatter(1000, (10.0, 10.0), min_spacing=2.0)


def test_forest_layout(assets, tmp_path):
    out = make_forest(assets, tmp_path / "scene" / "forest.usda",
                      ForestSettings(count=60, area=(30.0, 20.0), seed=3, time="09:30",
                                     date="2026-03-20", latitude=30.0, weather="hazy"))
    assert validate_asset(out) == []
    stage = Usd.Stage.Open(str(out))
    root = stage.GetDefaultPrim()
    assert root.GetPath() == "/Forest" and Usd.ModelAPI(root).GetKind() == "assembly"
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert stage.GetPrimAtPath("/Forest/Ground").IsA(UsdGeom.Mesh)
    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/Forest/Plants"))
    targets = inst.GetPrototypesRel().GetTargets()
    assert [t.name for t in targets] == ["oak", "pine"]
    for t in targets:  # each prototype composes its asset
        assert stage.GetPrimAtPath(t.AppendChild("Box")).IsValid()
    idx = np.asarray(inst.GetProtoIndicesAttr().Get())
    pos = np.asarray(inst.GetPositionsAttr().Get())
    rot = inst.GetOrientationsAttr().Get()
    scl = np.asarray(inst.GetScalesAttr().Get())
    assert len(idx) == len(pos) == len(rot) == len(scl) == 60
    assert set(idx.tolist()) == {0, 1}
    assert np.all(np.abs(pos[:, 0]) <= 15) and np.all(np.abs(pos[:, 2]) <= 10) and np.all(pos[:, 1] == 0)
    d, _ = cKDTree(pos[:, [0, 2]]).query(pos[:, [0, 2]], 2)
    assert d[:, 1].min() >= root.GetAttribute("plantbake:minSpacing").Get() - 1e-5
    # rotations are about +Y only: up stays up
    for q in rot[:10]:
        up = Gf.Rotation(Gf.Quatd(q)).TransformDir(Gf.Vec3d(0, 1, 0))
        assert abs(up[1] - 1) < 1e-3
    assert np.all((scl >= 0.85 - 1e-6) & (scl <= 1.15 + 1e-6)) and np.ptp(scl[:, 0]) > 0.05
    assert np.allclose(scl[:, 0], scl[:, 1])


def test_sun_and_sky_lights(assets, tmp_path):
    s = ForestSettings(count=5, area=(10.0, 10.0), time="16:00", date="2026-06-21", latitude=48.0)
    stage = Usd.Stage.Open(str(make_forest(assets, tmp_path / "f.usda", s)))
    sun = UsdLux.DistantLight(stage.GetPrimAtPath("/Forest/Lights/Sun"))
    assert sun.GetAngleAttr().Get() == pytest.approx(0.53)
    assert sun.GetIntensityAttr().Get() > 0
    # the light's -Z axis points along the sunlight (from the sun toward the ground)
    m = UsdGeom.Xformable(sun).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    minus_z = np.array(m.TransformDir(Gf.Vec3d(0, 0, -1)))
    want = -sun_direction(date="2026-06-21", time="16:00", latitude=48.0)
    assert np.allclose(minus_z / np.linalg.norm(minus_z), want, atol=1e-5)
    assert minus_z[0] > 0  # afternoon: the sun stands in the west (-X), its light travels east
    prim = sun.GetPrim()
    assert prim.GetAttribute("plantbake:time").Get() == "16:00"
    assert prim.GetAttribute("plantbake:date").Get() == "2026-06-21"
    assert prim.GetAttribute("plantbake:latitude").Get() == 48.0
    assert prim.GetAttribute("plantbake:weather").Get() == "clear"
    sky = stage.GetPrimAtPath("/Forest/Lights/Sky")
    assert sky.IsA(UsdLux.DomeLight)
    assert sky.GetAttribute("plantbake:sky:model").Get() == "preetham"
    assert not UsdLux.DomeLight(sky).GetTextureFileAttr().HasAuthoredValue()


def test_overcast_has_no_sun_and_environment_map(assets, tmp_path):
    env = tmp_path / "sky.exr"
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(oiio.ImageSpec(8, 4, 3, "half"))
    oiio.ImageBufAlgo.fill(buf, (0.5, 0.6, 0.9))
    assert buf.write(str(env))
    out = make_forest(assets, tmp_path / "g" / "f.usda",
                      ForestSettings(count=3, area=(5.0, 5.0), weather="overcast", environment=str(env)))
    assert validate_asset(out) == []
    stage = Usd.Stage.Open(str(out))
    assert UsdLux.DistantLight(stage.GetPrimAtPath("/Forest/Lights/Sun")).GetIntensityAttr().Get() == 0
    dome = UsdLux.DomeLight(stage.GetPrimAtPath("/Forest/Lights/Sky"))
    f = dome.GetTextureFileAttr().Get()
    assert f.path == "../sky.exr" and f.resolvedPath and dome.GetTextureFormatAttr().Get() == "latlong"
    with pytest.raises(InputError, match="environment"):
        make_forest(assets, tmp_path / "h.usda", ForestSettings(count=1, environment=str(tmp_path / "no.exr")))


def test_zero_instances_is_valid(tmp_path, assets):
    for a in ([], assets):
        out = make_forest(a, tmp_path / f"empty{len(a)}.usda", ForestSettings(count=0))
        assert validate_asset(out) == []
        stage = Usd.Stage.Open(str(out))
        inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/Forest/Plants"))
        assert len(inst.GetPositionsAttr().Get()) == 0


@pytest.mark.parametrize("kw", [dict(count=-1), dict(area=(0, 5)), dict(area=(float("nan"), 5)),
                                dict(time="25:00"), dict(date="2026-13-01"), dict(latitude=91),
                                dict(weather="rainy"), dict(scale_jitter=1.5)])
def test_absurd_settings(kw):
    with pytest.raises(SettingsError):
        ForestSettings(**kw)


def test_bad_assets(tmp_path):
    with pytest.raises(SettingsError):
        make_forest([], tmp_path / "f.usda", ForestSettings(count=3))
    with pytest.raises(InputError, match="not found"):
        make_forest([tmp_path / "missing.usda"], tmp_path / "f.usda", ForestSettings(count=3))
    assert not (tmp_path / "f.usda").exists()
