"""Image-based lighting, UsdLux lights and the render CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from pipeline import daylight
from pipeline.errors import InputError
from renderer.camera import orbit_camera
from renderer.lights import LightingOptions, resolve_lighting
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_exr import measured_sky, write_sky_exr
from renderer.sky_sh import daylight_lighting, environment_lighting, read_environment, write_exr
from renderer.synthetic import bush, card_asset, leaf_texture

LUMA = np.array([0.2126, 0.7152, 0.0722])


@pytest.fixture(scope="module")
def asset_usda(tmp_path_factory):
    from pipeline.export.usd_asset import ExportSettings, export_asset
    from pipeline.model import EffectPlan

    pl, tr, cl, bk = bush(30, seed=7)
    return export_asset(pl, tr, cl, bk, EffectPlan(), ExportSettings(name="bush"),
                        tmp_path_factory.mktemp("asset") / "bush")


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_white_furnace_from_an_exr(renderer, tmp_path, lod):
    L = 3.25
    path = write_exr(tmp_path / "const.exr", np.full((64, 128, 3), L, np.float32))
    lt = environment_lighting(path, sun=True)
    assert not lt.has_sun  # nothing compact and bright to split off
    tex = leaf_texture(16, (255, 255, 255), "square")
    sc = single_asset_scene(prototype_from_artifacts(*card_asset([[0, 0, 0]], [[0.3, 0.2, 1]], [[0, 1, 0]],
                                                                  (1.0, 1.0), texture=tex)))
    res = renderer.render(sc, lt, orbit_camera(sc.bounds(), 15, 10, 1.6, 40, 1.0),
                          RenderSettings(64, 64, lod=lod, background=False))
    px = res.linear[..., :3][res.linear[..., 3] > 0.999]
    assert len(px) > 100 and np.allclose(px, L, rtol=0.01)


def test_measured_sky_lights_like_the_analytic_sky(renderer, tmp_path):
    p = daylight.sky_parameters(time="09:30")
    path = write_sky_exr(tmp_path / "sky.exr", time="09:30", width=512, clouds=0.0)
    img = read_environment(path)
    assert img.shape == (256, 512, 3) and img.max() > 1e4  # the sun is in the pixels
    env = environment_lighting(path, sun=True)
    assert np.degrees(np.arccos(env.sun_direction @ p.sun_direction)) < 0.5
    assert np.allclose(env.sun_irradiance, p.sun_irradiance, rtol=0.03)
    day = daylight_lighting(time="09:30")
    sc = single_asset_scene(prototype_from_artifacts(*bush(30, seed=8)))
    cam = orbit_camera(sc.bounds(), 100, 20, aspect=1.0)
    st = RenderSettings(96, 96, background=False)
    a, b = renderer.render(sc, env, cam, st), renderer.render(sc, day, cam, st)
    m = a.linear[..., 3] > 0.99
    la, lb = (a.linear[..., :3][m] @ LUMA).mean(), (b.linear[..., :3][m] @ LUMA).mean()
    assert abs(la - lb) < 0.03 * lb, (la, lb)
    # clouds make it look measured but keep it a sky: finite, positive, different
    cloudy = measured_sky(p, 128, clouds=0.4, seed=1)
    assert np.all(np.isfinite(cloudy)) and cloudy.min() >= 0
    assert not np.allclose(cloudy, daylight.sky_latlong(p, 128, include_sun=True))


def test_flags_override_scene_lights(tmp_path):
    sky = write_sky_exr(tmp_path / "sky.exr", time="16:00", width=128, clouds=0.0)
    lights = {"sun": {"direction": [0, 1, 0], "intensity": 50.0, "color": [1, 1, 1], "exposure": 0.0,
                      "daylight": {"time": "10:00"}},
              "dome": {"texture": str(sky), "intensity": 1.0, "exposure": 0.0, "daylight": {}}}
    lt = resolve_lighting(lights)                      # the scene: dome texture + DistantLight
    assert lt.description["source"] == "environment" and np.allclose(lt.sun_irradiance, 50)
    lt2 = resolve_lighting(lights, LightingOptions(time="12:00"))  # a daylight flag wins
    assert lt2.description["source"] == "daylight" and lt2.description["time"] == "12:00"
    lt3 = resolve_lighting({}, LightingOptions(environment=str(sky)))  # sun split off the HDR
    assert lt3.description["sun_source"] == "split"
    lt4 = resolve_lighting(lights, LightingOptions(sun="none"))
    assert not lt4.has_sun
    with pytest.raises(InputError):
        resolve_lighting({}, LightingOptions(environment=str(tmp_path / "missing.exr")))


def test_render_cli_linear_exr_and_environment(asset_usda, tmp_path):
    from pipeline.cli.main import cli

    sky = write_sky_exr(tmp_path / "sky.exr", time="11:00", width=128)
    out, lin = tmp_path / "a.png", tmp_path / "a.exr"
    r = CliRunner().invoke(cli, ["render", str(asset_usda), "-o", str(out), "--size", "80x60",
                                 "--environment", str(sky), "--environment-rotation", "30",
                                 "--linear", str(lin), "--json", "-q"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    assert info["lighting"]["source"] == "environment"
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(lin))
    px = buf.get_pixels(oiio.FLOAT)
    assert px.shape == (60, 80, 4) and np.all(np.isfinite(px))
    assert 0 < px[..., 3].mean() < 1
    from PIL import Image

    assert Image.open(out).size == (80, 60)


def test_render_cli_bad_input_exits_2(tmp_path, asset_usda):
    from pipeline.cli.main import main

    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(((garbage")
    for args in (["render", str(bad), "-o", str(tmp_path / "x.png")],
                 ["render", str(asset_usda), "-o", str(tmp_path / "x.png"), "--time", "27:00"],
                 ["render", str(asset_usda), "-o", str(tmp_path / "x.png"), "--size", "5x5"],
                 ["render", str(asset_usda), "-o", str(tmp_path / "x.png"), "--camera", "orbit:x"]):
        with pytest.raises(SystemExit) as e:
            main(args)
        assert e.value.code == 2
    assert not (tmp_path / "x.png").exists()


def test_timelapse_cli(asset_usda, tmp_path):
    from pipeline.cli.main import cli

    out = tmp_path / "tl" / "f.png"
    r = CliRunner().invoke(cli, ["render", str(asset_usda), "-o", str(out), "--size", "48x40",
                                 "--times", "06:00..20:00", "--frames", "3", "--json", "-q"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.output)
    assert info["times"] == ["06:00", "13:00", "20:00"]
    assert all((tmp_path / "tl" / f"f_{i:04d}.png").is_file() for i in range(3))
    assert (tmp_path / "tl" / "f.gif").is_file()


def test_usdlux_round_trip(asset_usda, tmp_path, renderer):
    """A forest whose DomeLight holds an HDR texture re-renders identically to the same forest
    (without the texture) lit by --environment; and the daylight attributes equal the flags."""
    forest = pytest.importorskip("pipeline.export.forest")
    from renderer.scene import load_scene

    sky = write_sky_exr(tmp_path / "sky.exr", time="10:00", width=128)
    kw = dict(count=4, area=(6.0, 6.0), seed=3, time="10:00")
    f_env = forest.make_forest([asset_usda], tmp_path / "env.usda", forest.ForestSettings(environment=str(sky), **kw))
    f_day = forest.make_forest([asset_usda], tmp_path / "day.usda", forest.ForestSettings(**kw))
    s_env, s_day = load_scene(f_env), load_scene(f_day)
    assert s_env.n_instances == 4 and s_env.ground is not None
    assert s_env.lights["dome"]["texture"] and not s_day.lights["dome"]["texture"]
    cam = orbit_camera(s_env.plant_bounds(), 30, 25, aspect=1.0, scene_bounds=s_env.bounds())
    st = RenderSettings(96, 96)
    a = renderer.render(s_env, resolve_lighting(s_env.lights), cam, st)
    b = renderer.render(s_day, resolve_lighting(s_day.lights, LightingOptions(environment=str(sky))), cam, st)
    assert np.allclose(a.linear, b.linear, rtol=1e-5, atol=1e-6)
    c = renderer.render(s_day, resolve_lighting(s_day.lights), cam, st)  # plantbake:* attributes
    d = renderer.render(s_day, resolve_lighting({}, LightingOptions(time="10:00")), cam, st)
    # the DistantLight stores direction and irradiance in float32: a shadow-map texel may flip
    diff = np.abs(c.linear - d.linear)
    assert diff.mean() < 1e-5 * c.linear.mean()
    assert np.mean(diff > 1e-3 * np.abs(c.linear) + 1e-5) < 1e-3
