"""``RenderSettings.supersample`` (``render`` / ``compare --supersample``, ``bench ground-truth``):
the frame drawn f x f times larger, box-filtered in linear light and tone-mapped on the CPU
(renderer/tonemap.py). Oracles: the GPU's own tone mapping, the plant's area at 1x, and the
sample count a pixel's coverage is quantised to (4x MSAA: quarters; 2 x 2 more: sixteenths)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hostile import run_cli
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.model import EffectPlan
from renderer.camera import orbit_camera
from pipeline.errors import SettingsError
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import bush
from renderer.tonemap import tonemap_rgba


def _bush_scene():
    return single_asset_scene(prototype_from_artifacts(*bush(12, seed=3)))


@pytest.mark.parametrize("curve", ["aces", "clamp"])
def test_cpu_tone_mapping_is_the_shaders(renderer, curve):
    sc = _bush_scene()
    cam = orbit_camera(sc.bounds(), 30, 20, 1.2, 40, 1.0)
    for bg in (True, False):
        st = RenderSettings(96, 96, lod="original", tonemap=curve, background=bg)
        res = renderer.render(sc, constant_lighting(1.5), cam, st)
        cpu = tonemap_rgba(res.linear, st.exposure, curve)
        assert np.abs(cpu.astype(int) - res.image.astype(int)).max() <= 1


def test_supersampled_edges_have_finer_coverage_and_the_same_area(renderer):
    sc = _bush_scene()
    cam = orbit_camera(sc.bounds(), 0, 10, 1.2, 40, 1.0)
    alphas = {}
    for f in (1, 2):
        for lod in ("original", "billboards"):
            res = renderer.render(sc, constant_lighting(1.0), cam,
                                  RenderSettings(128, 128, lod=lod, background=False, supersample=f))
            assert res.image.shape == (128, 128, 4) and res.linear.shape == (128, 128, 4)
            alphas[f, lod] = res.linear[..., 3]
            assert res.stats["supersample"] == f
    for lod in ("original", "billboards"):
        one, two = alphas[1, lod], alphas[2, lod]
        # the same cards: their area within the edge pixels' quantisation (measured 0.2 %)
        assert abs(two.sum() / one.sum() - 1.0) < 0.01, (lod, one.sum(), two.sum())
        # 4x MSAA quantises an edge pixel's coverage to quarters; 2 x 2 supersampled to sixteenths
        edge1 = np.unique(np.round(one[(one > 0) & (one < 1)] * 16))
        edge2 = np.unique(np.round(two[(two > 0) & (two < 1)] * 16))
        assert set(edge1) <= {4.0, 8.0, 12.0}, (lod, edge1)
        assert len(edge2) >= 10, (lod, edge2)


def test_supersampling_keeps_the_level_of_detail(renderer):
    # the LoD's projected-size threshold is scaled with the frame: a plant keeps its level
    sc = _bush_scene()
    for dist in (1.2, 6.0):
        cam = orbit_camera(sc.bounds(), 0, 10, dist, 40, 1.0)
        levels = [renderer.render(sc, constant_lighting(1.0), cam,
                                  RenderSettings(160, 160, lod="auto", supersample=f, read_linear=False)
                                  ).stats["levels"] for f in (1, 2)]
        assert levels[0] == levels[1], (dist, levels)


def test_supersample_is_validated():
    with pytest.raises(SettingsError, match="supersample"):
        RenderSettings(64, 64, supersample=5).validate()
    with pytest.raises(SettingsError, match="16384"):
        RenderSettings(9000, 64, supersample=2).validate()


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ss")
    return export_asset(*bush(16, seed=10), EffectPlan(), ExportSettings(name="b"), root / "b")


def test_render_supersample_flag(asset, tmp_path):
    r = run_cli(["render", asset, "-o", tmp_path / "s.png", "--size", "96x64", "--json", "-q",
                 "--supersample", "2"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["stats"]["supersample"] == 2
    r = run_cli(["render", asset, "-o", tmp_path / "x.png", "--supersample", "5"], tmp_path)
    assert r.returncode == 2 and "--supersample" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.png").exists()
