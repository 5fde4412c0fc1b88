"""``plantbake bench shadow-split``: the split runs on a baked bush and its figures hang together;
``RenderSettings.shadow_level`` at a level's own level changes nothing, at the other it does."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from bench.cli import bench_group as bench
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.model import EffectPlan
from renderer.camera import orbit_camera
from renderer.render import RenderSettings, Renderer
from renderer.scene import load_scene
from renderer.synthetic import bush, sun_lighting


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("split")
    return export_asset(*bush(24, seed=5), EffectPlan(), ExportSettings(name="b"), root / "b")


def test_shadow_level_is_the_casters_level(asset):
    sc = load_scene(asset)
    r = Renderer()
    try:
        cam = orbit_camera(sc.bounds(), 30, 10, 1.0, 40, 1.0)
        lt = sun_lighting((0.5, 0.6, 0.62), 10.0, 0.0)
        img = lambda lod, lv: r.render(sc, lt, cam, RenderSettings(96, 96, lod=lod, background=False,
                                                                   shadow_level=lv)).linear
        assert np.array_equal(img("original", None), img("original", 0))
        assert np.array_equal(img("billboards", None), img("billboards", 1))
        assert not np.array_equal(img("billboards", None), img("billboards", 0))
    finally:
        r.release()
    with pytest.raises(Exception, match="shadow level"):
        RenderSettings(shadow_level=-1).validate()


def test_bench_shadow_split_runs(asset, tmp_path):
    out = tmp_path / "s.json"
    res = CliRunner().invoke(bench, ["shadow-split", str(asset), "--size", "64", "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    row = json.loads(out.read_text())["rows"][0]
    q, v = row["billboards_over_original"], row["sun_visibility"]
    assert all(0.5 < q[k] < 2.0 for k in ("sky", "sun_unshadowed", "sun"))
    assert all(0.0 < x <= 1.05 for x in v.values())  # the shadow map only takes light away
    assert row["shadow_map_part"] == pytest.approx(v["billboards"] / v["original"])
    assert "shadow part" in res.output
