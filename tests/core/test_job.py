"""The whole bake: settings as plain JSON, all stages, manifest, atomic publish, clean failure."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InputError, PlantbakeError, SettingsError
from pipeline.job import STAGES, JobSettings, bake_asset

# small and quick: few samples, a small atlas, short mip chains
FAST = {"quality": "draft", "force": {"samples": 32},
        "bake": {"target_texels": 65536, "mip_levels": 3}}


def test_settings_round_trip_plain_json():
    s = JobSettings.from_dict({"quality": "high", "scene": "x.toml", "force": {"bands": 4},
                               "cluster": {"epsilon": 0.05}, "bake": {"mip_levels": 4},
                               "name": "tree"})
    d = s.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert JobSettings.from_dict(d) == s
    assert JobSettings.from_dict(None) == JobSettings()


@pytest.mark.parametrize("bad", [
    {"quality": "ultra"}, {"unknown": 1}, {"force": {"bands": 99}}, {"force": {"colour": True}},
    {"force": {"samples": 0}}, {"cluster": {"epsilon": float("nan")}}, {"cluster": {"epsilon": 5.0}},
    {"cluster": {"no_such_setting": 1}}, {"bake": {"max_atlas_size": 1000}},
    {"transfer": {"samples": -3}}, {"name": ""}, {"cluster": "fast"}, [1, 2],
])
def test_absurd_settings_are_settings_errors(bad):
    with pytest.raises(SettingsError):
        JobSettings.from_dict(bad)


def test_settings_file(tmp_path):
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"quality": "draft"}))
    assert JobSettings.from_file(f).quality == "draft"
    f.write_text("{not json")
    with pytest.raises(InputError, match="s.json"):
        JobSettings.from_file(f)
    f.write_text(json.dumps({"quality": "nope"}))
    with pytest.raises(SettingsError) as e:
        JobSettings.from_file(f)
    assert "s.json" in e.value.line()


@pytest.fixture(scope="module")
def example_obj(tmp_path_factory):
    pytest.importorskip("pipeline.cleanup.meshlab")
    from pipeline.examples.generate import write_example

    return write_example("broadleaf", tmp_path_factory.mktemp("in") / "tree.obj", seed=1, size=2000)


@pytest.fixture(scope="module")
def baked(example_obj, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    events = []
    result = bake_asset(example_obj, out, FAST, progress=lambda *e: events.append(e))
    return result, out, events


def test_bake_publishes_a_valid_asset(baked, example_obj):
    from pipeline.export import file_sha256, validate_asset

    result, out, events = baked
    assert result.asset_dir == out / "tree" and result.usda_path.is_file()
    assert sorted(p.name for p in out.iterdir()) == ["tree"]  # no temp folder left
    assert validate_asset(result.usda_path) == []
    m = json.loads((result.asset_dir / "manifest.json").read_text())
    assert m["input"]["sha256"] == file_sha256(example_obj)
    assert set(m["stages"]) == set(STAGES)
    for cost in m["stages"].values():
        assert cost["seconds"] >= 0 and cost["peak_rss_mb"] > 10 and cost["cpu_seconds"] >= 0
    # the transfer's rays are CPU work (the OpenCL CPU device's threads count): not idle time
    assert m["stages"]["transfer"]["cpu_seconds"] > 0.2 * m["stages"]["transfer"]["seconds"]
    # the bake's own timers: inside its stage's seconds, and a sun table timed where one was baked
    parts = m["stages"]["bake"]["parts"]
    assert {"raster", "mips", "relief_slab"} <= set(parts) and all(v >= 0 for v in parts.values())
    assert sum(parts.values()) <= m["stages"]["bake"]["seconds"] + 1e-3
    assert ("sun_table" in parts) is m["statistics"]["sun_table"]
    if m["stages"]["lod"]["parts"] is not None:
        assert sum(m["stages"]["lod"]["parts"].values()) <= m["stages"]["lod"]["seconds"] + 1e-3
    assert m["stages"]["transfer"].get("parts") is None
    assert m["settings"]["quality"] == "draft" and m["plan"]["samples"] == 32
    assert "samples" in m["plan"]["forced"] and m["plan"]["reasons"]
    assert m["statistics"]["triangles_in"] > 0 and m["statistics"]["billboards"] > 0
    assert m["validation"] == []
    started = [s for s, ev, _ in events if ev == "start"]
    assert started == list(STAGES)


def test_bake_round_trips(baked):
    from pipeline.export.usd_read import read_asset

    result, _, _ = baked
    data = read_asset(result.usda_path)
    assert data.plant.n_faces == result.manifest["statistics"]["triangles_in"]
    assert len(data.cloud.billboards) == result.manifest["statistics"]["billboards"]
    assert data.transfer.coeffs.shape[0] == data.plant.n_vertices
    assert data.baked.atlases and data.baked.atlases[0].levels >= 3
    faces = np.concatenate([b.faces for b in data.cloud.billboards] + [data.cloud.bark_faces])
    assert np.array_equal(np.sort(faces), np.arange(data.plant.n_faces))  # no face lost


def test_rebake_replaces_the_old_asset(baked, example_obj):
    result, out, _ = baked
    marker = result.asset_dir / "stale.txt"
    marker.write_text("old")
    again = bake_asset(example_obj, out, {**FAST, "cluster": {"epsilon": 0.05}})
    assert again.asset_dir == result.asset_dir and not marker.exists()
    assert sorted(p.name for p in out.iterdir()) == ["tree"]
    assert json.loads((again.asset_dir / "manifest.json").read_text())["settings"]["cluster"] == {"epsilon": 0.05}


@pytest.mark.parametrize("content", [b"", b"this is not an obj\x00\xff", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"])
def test_bad_input_leaves_nothing(tmp_path, content):
    pytest.importorskip("pipeline.cleanup.meshlab")
    bad = tmp_path / "broken.obj"
    bad.write_bytes(content)
    out = tmp_path / "out"
    with pytest.raises(PlantbakeError) as e:
        bake_asset(bad, out, FAST)
    assert "broken.obj" in e.value.line() and "\n" not in e.value.line()
    assert not out.exists()


def test_failure_in_a_late_stage_removes_the_temp_folder(example_obj, tmp_path, monkeypatch):
    import pipeline.export.usd_asset as export

    def boom(*a, **k):
        raise InputError("simulated failure while exporting", example_obj)

    monkeypatch.setattr(export, "export_asset", boom)
    out = tmp_path / "out"
    out.mkdir()  # an existing output folder stays, without the temporary asset folder
    with pytest.raises(InputError, match="simulated"):
        bake_asset(example_obj, out, FAST)
    assert list(out.iterdir()) == []


def test_missing_input(tmp_path):
    with pytest.raises(InputError, match="not found"):
        bake_asset(tmp_path / "none.obj", tmp_path / "out")
    assert not (tmp_path / "out").exists()


SHARED = ["aspen_small.obj", "bush_1.obj", "flower_bushes.glb", "oak_medium.obj",
          "pine_medium.obj", "sapling_weeping_willow.glb"]


@pytest.mark.slow
@pytest.mark.shared_plants
@pytest.mark.parametrize("plant", SHARED)
def test_shared_plant_bakes_to_a_valid_asset(shared_plants, plant, tmp_path):
    """Every real plant: a clean asset (all validators, each lod, every texture resolved) that
    reads back into artifacts. Draft quality and a small atlas keep it short; the figures at
    the default quality come from `plantbake bench bake`."""
    from pipeline.export.validate import validate_asset
    from pipeline.export.usd_read import read_asset

    result = bake_asset(shared_plants / plant, tmp_path, FAST)
    assert validate_asset(result.usda_path) == []
    data = read_asset(result.usda_path)
    assert data.plant.n_faces == result.manifest["statistics"]["triangles_in"] > 0
    assert len(data.baked.atlases) == result.manifest["statistics"]["atlases"]
    faces = np.concatenate([b.faces for b in data.cloud.billboards] + [data.cloud.bark_faces])
    assert np.array_equal(np.sort(faces), np.arange(data.plant.n_faces))


def test_stale_temp_folder_of_a_killed_bake_is_swept(example_obj, tmp_path):
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".tmp-tree-{dead.pid}-abcd1234"
    (stale / "textures").mkdir(parents=True)
    bake_asset(example_obj, tmp_path, FAST)
    assert not stale.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["tree"]


def test_the_preset_chooses_the_cloud_unless_the_job_steers_it():
    """The quality preset gives the cluster stage its error bound, angle bound and bark mode;
    a job's own cluster settings win key by key (an error bound or a count keeps the preset's
    epsilon out)."""
    from pipeline.job import preset_cluster
    from pipeline.plan.effects import QUALITY_PRESETS

    assert preset_cluster(JobSettings()) == {"epsilon": 0.015, "max_angle": 30.0, "bark": "mesh"}
    assert preset_cluster(JobSettings(quality="draft")) == {"epsilon": 0.04, "max_angle": 45.0, "bark": "auto"}
    assert preset_cluster(JobSettings(quality="high"))["max_angle"] == QUALITY_PRESETS["high"].max_angle
    steered = preset_cluster(JobSettings(cluster={"billboards": 40, "bark": "billboard"}))
    assert steered == {"max_angle": 30.0}
    assert preset_cluster(JobSettings(cluster={"max_angle": 45.0}))["bark"] == "mesh"


def test_a_default_bake_clusters_as_its_preset_says(example_obj, tmp_path):
    """End to end: the default preset's cloud is in the asset (30 degrees, the bark a mesh), the
    draft's keeps thin twigs on its cards; the manifest says which."""
    fast = {"force": {"samples": 16}, "bake": {"target_texels": 65536, "mip_levels": 3},
            "lod_chain": False}
    runs = {q: bake_asset(example_obj, tmp_path / q, {**fast, "quality": q}).manifest["statistics"]
            for q in ("default", "draft")}
    assert (runs["default"]["max_angle"], runs["default"]["bark"]) == (30.0, "mesh")
    assert (runs["draft"]["max_angle"], runs["draft"]["bark"]) == (45.0, "auto")
    # every bark face of the default's plant is in its mesh: more bark triangles than the draft's
    assert runs["default"]["bark_triangles"] > runs["draft"]["bark_triangles"]


def test_the_preset_floors_the_texel_density_unless_the_job_sets_one(example_obj, tmp_path):
    """The default preset's floor of texels across the plant's diameter reaches the bake stage
    (and the asset: its texel density is at least floor / diameter) unless the job's bake settings
    give a density of their own (``--texels``: target_texels), and draft has none; the preset's
    lighting and sun table resolutions (sh_scale, sun_table_scale) likewise, unless the job gives
    them."""
    from pipeline.export.usd_read import read_asset
    from pipeline.job import preset_bake
    from pipeline.plan.effects import QUALITY_PRESETS

    floor = QUALITY_PRESETS["default"].min_texels_per_diameter
    scale = QUALITY_PRESETS["default"].sh_scale
    table = QUALITY_PRESETS["default"].sun_table_scale
    assert floor is not None and QUALITY_PRESETS["draft"].min_texels_per_diameter is None
    assert table is not None and QUALITY_PRESETS["draft"].sun_table_scale is None
    assert preset_bake(JobSettings()) == {"min_texels_per_diameter": floor, "sh_scale": scale,
                                          "sun_table_scale": table}
    assert preset_bake(JobSettings(quality="draft")) == {"sh_scale": QUALITY_PRESETS["draft"].sh_scale}
    for key, value in (("target_texels", 4096), ("texels_per_meter", 50.0), ("min_texels_per_diameter", 10.0)):
        assert preset_bake(JobSettings(bake={key: value})) == {"sh_scale": scale, "sun_table_scale": table}
    assert preset_bake(JobSettings(bake={"sh_scale": 1})) == {"min_texels_per_diameter": floor,
                                                              "sun_table_scale": table}
    assert preset_bake(JobSettings(bake={"sun_table_scale": 16})) == {"min_texels_per_diameter": floor,
                                                                      "sh_scale": scale}
    # end to end: the asset keeps the floor; a job's own budget (--texels) replaces it
    runs = {}
    for label, bake in (("floored", {"mip_levels": 3}), ("texels", {"mip_levels": 3, "target_texels": 4096})):
        res = bake_asset(example_obj, tmp_path / label, {"force": {"samples": 16}, "bake": bake,
                                                         "lod_chain": False, "quality": "default"})
        a = read_asset(res.usda_path)
        runs[label] = a.baked.texels_per_meter * a.plant.bounding_sphere_diameter()
        # the preset's lighting resolution: the SH chain starts log2(sh_scale) levels below the colour's
        for atlas in a.baked.atlases:
            assert all(len(atlas.color) - len(side) == {1: 0, 2: 1, 4: 2}[scale] for side in atlas.sh)
    assert runs["floored"] >= floor * (1 - 1e-9)
    assert runs["texels"] < 0.5 * floor
