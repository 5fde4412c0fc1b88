"""``plantbake bench part-light``: the luminance split by part (bark, leaf) and light (sky, sun).

The split's two rules are checked against what they claim: the renderer is linear in the light,
so the sky alone plus the sun alone is both (the split reads each against its own reference);
and drawing the bark black darkens the bark's pixels and leaves the leaves' alone. Then the
command runs end to end on an exported plant with a bark cylinder against the path tracer."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from bench.cli import bench_group as bench
from bench.part_light import _black_bark, split_lights
from pipeline.color import LUMA
from pipeline.errors import SettingsError
from pipeline.export.usd_asset import ExportSettings, export_asset
from renderer.camera import orbit_camera
from renderer.render import RenderSettings, Renderer
from renderer.scene import load_scene
from renderer.synthetic import sun_lighting

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from asset_artifacts import make_all  # noqa: E402


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("part_light")
    return export_asset(*make_all(), ExportSettings(name="p"), root / "p")


def test_the_split_lights_add_up_and_black_bark_marks_the_bark(asset):
    sc = load_scene(asset)
    r = Renderer()
    try:
        cam = orbit_camera(sc.plant_bounds(), 30, 15, 1.05, 40, 1.0, sc.bounds())
        lt = sun_lighting((0.5, 0.6, 0.62), 10.0, 0.8)
        st = RenderSettings(96, 96, lod="original", background=False)
        img = {k: r.render(sc, l, cam, st).linear for k, l in split_lights(lt).items()}
        both = img["both"][..., :3]
        assert float(both.max()) > 0
        assert np.allclose(img["sky"][..., :3] + img["sun"][..., :3], both, atol=2e-3 * float(both.max()))
        assert float(img["sun"][..., :3].sum()) > 0.05 * float(both.sum())  # each light gives some
        assert float(img["sky"][..., :3].sum()) > 0.05 * float(both.sum())
        lum = both @ LUMA
        dark = r.render(_black_bark(sc), lt, cam, st).linear[..., :3] @ LUMA
        full = (img["both"][..., 3] > 0.99) & (lum > 0)
        bark = full & (dark < 0.02 * lum)
        leaf = full & (np.abs(dark - lum) <= 1e-4 * lum)
        assert bark.sum() > 50 and leaf.sum() > 50, (bark.sum(), leaf.sum())
        assert not (bark & leaf).any()
    finally:
        r.release()


@pytest.mark.slow
def test_bench_part_light_runs_against_the_path_tracer(asset, tmp_path):
    out = tmp_path / "s.json"
    res = CliRunner().invoke(bench, ["part-light", str(asset), "--time", "10:00", "--views", "1",
                                     "--elevations", "15", "--size", "48x48", "--spp", "4",
                                     "--cache", str(tmp_path / "c"), "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    row = json.loads(out.read_text())["rows"][0]
    assert row["lighting"] == "daylight 10:00"
    for lod in ("original", "billboards"):
        assert row["pixels"][lod]["all"] >= row["pixels"][lod]["bark"] + row["pixels"][lod]["leaf"]
        assert row["pixels"][lod]["leaf"] > 0
        # (the test asset's transfer is not traced, so the ratios are not near 1: finite and > 0)
        for ln in ("sky", "sun", "both"):
            assert 0.0 < row[lod][ln]["all"] < np.inf, (lod, ln, row[lod][ln])
    assert row["pixels"]["original"]["bark"] > 0
    assert 0.0 < row["sun_share"]["all"] < 1.0
    assert "bark  leaf   all" in res.output


def test_part_light_needs_a_light(asset):
    res = CliRunner().invoke(bench, ["part-light", str(asset), "--time", ""])
    assert isinstance(res.exception, SettingsError) and "--sky" in str(res.exception)
