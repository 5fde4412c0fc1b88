"""Billboards against the original: FLIP and PSNR, the side-by-side picture, the compare CLI."""
from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from renderer.compare import compare_lods, flip, psnr
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import daylight_lighting
from renderer.synthetic import bush


def test_metrics():
    rng = np.random.default_rng(0)
    a = rng.random((32, 32, 3)).astype(np.float32)
    assert psnr(a, a) == float("inf")
    assert np.isclose(psnr(a, np.clip(a + 0.1, 0, 1)), psnr(a, np.clip(a + 0.1, 0, 1)))
    assert psnr(a, a * 0.9) > psnr(a, a * 0.5)
    e0, m0 = flip(a, a)
    e1, m1 = flip(a, a[::-1])
    assert m0 < 1e-6 and m1 > 0.1 and e1.shape == (32, 32)


def test_identical_lods_have_no_error_and_a_broken_one_has(renderer):
    pl, tr, cl, bk = bush(20, seed=9)
    sc = single_asset_scene(prototype_from_artifacts(pl, tr, cl, bk))
    lights = {"09:00": daylight_lighting(time="09:00"), "17:00": daylight_lighting(time="17:00")}
    st = RenderSettings(128, 128, shadow_size=1024)
    res = compare_lods(sc, lights, views=3, size=(128, 128), renderer=renderer, settings=st)
    assert len(res.views) == 6 and res.overall["views"] == 6
    # the hand-made billboards are the cards themselves: the LoDs agree up to the atlas resampling
    assert res.overall["flip_mean_plant"] < 0.08
    assert res.overall["psnr_db"] > 33
    assert res.picture.shape == (6 * 128, 3 * 128, 3)
    # a wrong transfer in the billboards (60 % of the light lost) must show
    bad = bk.atlases[0]
    bad.sh = [[lv * 0.4 for lv in side] for side in bad.sh]
    sc_bad = single_asset_scene(prototype_from_artifacts(pl, tr, cl, bk))
    res_bad = compare_lods(sc_bad, lights, views=3, size=(128, 128), renderer=renderer, settings=st)
    assert res_bad.overall["flip_mean_plant"] > 2 * res.overall["flip_mean_plant"] + 0.01
    assert res_bad.overall["psnr_plant_db"] < res.overall["psnr_plant_db"] - 3


def test_compare_cli_json(tmp_path):
    from pipeline.cli.main import cli
    from pipeline.export.usd_asset import ExportSettings, export_asset
    from pipeline.model import EffectPlan

    usda = export_asset(*bush(16, seed=10), EffectPlan(), ExportSettings(name="b"), tmp_path / "b")
    pic = tmp_path / "side.png"
    r = CliRunner().invoke(cli, ["compare", str(usda), "--views", "2", "--times", "08:00,12:00",
                                 "--size", "48x48", "-o", str(pic), "--json", "-q"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert len(d["views"]) == 4 and {"flip_mean", "psnr_db"} <= set(d["overall"])
    from PIL import Image

    assert Image.open(pic).size == (3 * 48, 4 * 48)
