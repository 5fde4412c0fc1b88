"""``plantbake bench coverage``: billboards against the original LoD of a written asset, per view
and size. Oracle: cards that are their own billboards cover what their meshes cover."""
from __future__ import annotations

import json

from click.testing import CliRunner

from asset_artifacts import make_plan
from bench.cli import bench_group as bench
from bench.coverage import measure
from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.errors import SettingsError
from pipeline.export.usd_asset import export_asset
from renderer.synthetic import card_cloud, card_plant, lobe_transfer


def _asset(tmp_path):
    cs = [[(i - 1) * 1.2, (j - 1) * 1.2, 0.0] for i in range(3) for j in range(3)]
    plant = card_plant(cs, [[0, 0, 1]] * 9, [[0, 1, 0]] * 9, (1.0, 1.0))
    tr = lobe_transfer(plant, 2)
    cloud = card_cloud(plant)
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=64))
    return export_asset(plant, tr, cloud, baked, make_plan(), None, tmp_path / "cards")


def test_cards_that_are_their_own_billboards_cover_what_their_meshes_cover(tmp_path):
    usda = _asset(tmp_path)
    res = measure([usda], [96], 2, [10.0])
    (a,) = res["assets"]
    assert a["size"] == 96 and len(a["per_view"]) == 2 and min(a["covered_px"]["original"]) > 100
    assert 0.95 <= a["ratio"] <= 1.05 and all(0.95 <= r <= 1.05 for r in a["per_view"]), a
    out = tmp_path / "c.json"
    r = CliRunner().invoke(bench, ["coverage", str(usda), "--sizes", "64", "--views", "1",
                                 "--elevations", "10", "--json-out", str(out)])
    assert r.exit_code == 0, r.output
    assert "| cards | 64² |" in r.output and json.loads(out.read_text())["assets"][0]["size"] == 64
    bad = CliRunner().invoke(bench, ["coverage", str(usda), "--sizes", "x"])
    assert isinstance(bad.exception, SettingsError)  # one line, exit 2 (pipeline.cli.main)
