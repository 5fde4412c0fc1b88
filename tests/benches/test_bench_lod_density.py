"""`plantbake bench lod-density ASSET`: each coarser level re-baked at the denser rule it
replaced and both rendered where --lod auto draws the level (a bush asset with a real chain)."""
from __future__ import annotations

import json

from click.testing import CliRunner

from bench.cli import bench_group as bench
from pipeline.bake.lod_chain import bake_lod_chain
from pipeline.bake.stage import BakeSettings
from pipeline.cluster.stage import ClusterSettings
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.model import EffectPlan
from renderer.synthetic import bush


def test_bench_lod_density_compares_each_level(tmp_path):
    pl, tr, cl, bk = bush(30, seed=3)
    chain = bake_lod_chain(pl, tr, cl, ClusterSettings(), BakeSettings())
    path = export_asset(pl, tr, cl, bk, EffectPlan(), ExportSettings(name="bush"), tmp_path / "bush",
                        lod_chain=chain)
    out = tmp_path / "d.json"
    res = CliRunner().invoke(bench, ["lod-density", str(path), "--azimuths", "1", "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    levels = json.loads(out.read_text())["levels"]
    assert [lv["name"] for lv in levels] == [n for n, _, _ in chain] == ["coarse", "far"]
    for lv in levels:
        assert lv["texels"]["new"] <= lv["texels"]["old"]  # never more than the earlier budget
        assert len(lv["sizes"]) == 3
        for s in lv["sizes"]:
            assert 0 <= s["flip_new"] <= 1 and s["coverage_new"] > 0.5
    assert "| size px |" in res.output
