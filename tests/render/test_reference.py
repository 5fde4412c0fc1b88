"""The path-traced reference (renderer/pathtrace, Mitsuba 3) against closed forms, and against
plantbake's own renderer where both are exact. Tiny images, few samples: every tolerance is a
multiple of the standard error measured from the pixels themselves."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from pipeline import daylight
from pipeline.cli.main import cli
from pipeline.errors import SettingsError
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.model import EffectPlan
from renderer.camera import orbit_camera
from renderer.render import RenderSettings, Renderer
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import SKY_BANDS, Lighting, project_latlong
from renderer.synthetic import bush, card_asset, card_plant, leaf_texture

pytest.importorskip("mitsuba")  # the [reference] extra is part of the test install (README)
from renderer.pathtrace.metrics import box_downsample, image_metrics, with_floor  # noqa: E402
from renderer.pathtrace.render import render_reference  # noqa: E402
from renderer.pathtrace.scene import build_scene  # noqa: E402
from renderer.pathtrace.variant import mi  # noqa: E402
from renderer.pathtrace.sky import sky_with_sun  # noqa: E402

SIZE = (24, 24)
ALBEDO_188 = ((188 / 255 + 0.055) / 1.055) ** 2.4  # linear value of sRGB 188


def card(normal=(0, 0, 1), colour=255, reflectance=0.5, transmittance=0.0, double_sided=True,
         shape="square", centres=((0, 0, 0),), size=2.0, role="leaf"):
    ups = [(0, 0, -1) if abs(normal[1]) > 0.9 else (0, 1, 0)] * len(centres)
    p = card_plant(list(centres), [normal] * len(centres), ups, (size, size),
                   texture=leaf_texture(32, (colour,) * 3, shape), double_sided=double_sided)
    m = p.materials[0]
    m.role = role
    m.reflectance = np.full(3, reflectance, np.float32)
    m.transmittance = np.full(3, transmittance, np.float32)
    p.double_sided = np.full(p.n_faces, double_sided)
    return p


def sky_of(fn, width=256) -> np.ndarray:
    d = daylight.latlong_directions(width)
    return fn(d).astype(np.float32)


def centre(img: np.ndarray, k: int = 4) -> tuple[np.ndarray, float]:
    """(mean RGB, standard error of the mean) of the centre k x k pixels."""
    h, w = img.shape[:2]
    px = img[h // 2 - k // 2: h // 2 + k // 2, w // 2 - k // 2: w // 2 + k // 2, :3].reshape(-1, 3)
    assert np.all(img[h // 2 - k // 2: h // 2 + k // 2, w // 2 - k // 2: w // 2 + k // 2, 3] > 0.999)
    return px.mean(0), float(px.std() / np.sqrt(px.size) + 1e-6)


def view(plant, az, el, dist=0.9):
    return orbit_camera(plant.bounds() + np.array([[-0.01] * 3, [0.01] * 3]), az, el, dist, 40, 1.0)


def check(value, expected, se, rel=0.01):
    tol = 5 * se + rel * abs(expected)
    assert abs(value - expected) <= tol, (value, expected, tol)


CONSTANT = sky_of(lambda d: np.ones(d.shape))


@pytest.mark.parametrize("double_sided", [True, False])
def test_lone_lambert_card_white_furnace(double_sided):
    """Constant sky L = 1: the visible colour c x L on the front; the back the same when
    two-sided, black but opaque when one-sided."""
    p = card(colour=188, double_sided=double_sided)
    front, _ = render_reference(p, CONSTANT, view(p, 0, 0), SIZE, 32, 1)
    back, _ = render_reference(p, CONSTANT, view(p, 180, 0), SIZE, 32, 1)
    v, se = centre(front)
    check(v.mean(), ALBEDO_188, se)
    v, se = centre(back)
    check(v.mean(), ALBEDO_188 if double_sided else 0.0, se)


@pytest.mark.parametrize("transmittance", [0.0, 0.3])
def test_two_sided_leaf_white_furnace(transmittance):
    """Both sides see c (1 + r) L with r = T / R (the camera tint times the bounce BSDF)."""
    p = card(colour=255, reflectance=0.5, transmittance=transmittance)
    r = transmittance / 0.5
    for az in (0, 180):
        img, _ = render_reference(p, CONSTANT, view(p, az, 0), SIZE, 32, 2)
        v, se = centre(img)
        check(v.mean(), 1.0 + r, se)


def test_card_under_opaque_half_space():
    """Sky L = 1 above the horizon, black below: a horizontal card reads c L on top and
    c r L underneath (all its light comes through)."""
    p = card(normal=(0, 1, 0), colour=188, reflectance=0.4, transmittance=0.2)
    sky = sky_of(lambda d: np.repeat((d[..., 1:2] > 0).astype(float), 3, -1), 1024)
    top, _ = render_reference(p, sky, view(p, 0, 60), SIZE, 64, 3)
    under, _ = render_reference(p, sky, view(p, 0, -60), SIZE, 64, 3)
    v, se = centre(top)
    check(v.mean(), ALBEDO_188, se, 0.02)
    v, se = centre(under)
    check(v.mean(), ALBEDO_188 * 0.5, se, 0.02)


def test_card_behind_a_second_card():
    """Two close parallel cards (gap 1/200 of their size) under L = 1: the light between them
    solves a = R' b + T' L, b = R' a + T' L, so a = b = T' L / (1 - R'); the outer face reads
    c (L + r a)."""
    R, T = 0.5, 0.3
    p = card(colour=255, reflectance=R, transmittance=T, centres=((0, 0, 0), (0, 0, -0.01)))
    img, _ = render_reference(p, CONSTANT, view(p, 0, 0), SIZE, 128, 4)
    v, se = centre(img)
    a = T / (1 - R)
    check(v.mean(), 1.0 + (T / R) * a, se, 0.02)
    lone = card(colour=255, reflectance=R, transmittance=T)
    img1, _ = render_reference(lone, CONSTANT, view(lone, 0, 0), SIZE, 32, 4)
    assert v.mean() < centre(img1)[0].mean() - 0.1  # the second card really shades the first


def linear_sky_lighting(a=1.0, b=(0.6, 0.3, -0.2)) -> tuple[Lighting, np.ndarray]:
    """L(d) = a + b . d (exact in 2 SH bands, no window): irradiance pi a + (2 pi / 3) b . n."""
    img = sky_of(lambda d: np.repeat((a + d @ np.asarray(b))[..., None], 3, -1), 512)
    return Lighting(project_latlong(img, SKY_BANDS), np.array([0, 1.0, 0]), np.zeros(3), img,
                    window="none"), np.asarray(b)


@pytest.fixture(scope="module")
def gl():
    r = Renderer()
    yield r
    r.release()


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_lat_long_orientation_and_agreement_with_original_lod(gl, axis):
    """Under an asymmetric (linear) sky a two-sided opaque card facing +axis and -axis reads
    c (a + 2/3 b . n): the reference in the README's lat-long convention matches the closed
    form, the lit side is the renderer's lit side, and the two agree within 2 %."""
    lt, b = linear_sky_lighting()
    sky = sky_with_sun(lt, 512)
    n = np.eye(3)[axis]
    tex = leaf_texture(32, (255, 255, 255), "square")
    plant, tr, cloud, baked = card_asset([[0, 0, 0]], [n], [(0, 0, -1) if axis == 1 else (0, 1, 0)],
                                         (2.0, 2.0), bands=3, texture=tex)
    plant.materials[0].transmittance = np.zeros(3, np.float32)
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    az = {0: 90, 1: 0, 2: 0}[axis]
    el = {0: 0, 1: 89, 2: 0}[axis]
    seen = {}
    for sign in (1, -1):
        cam = view(plant, az if sign > 0 else az + 180, el * sign)
        ref, _ = render_reference(plant, sky, cam, SIZE, 32, 5)
        v, se = centre(ref)
        expected = 1.0 + (2 / 3) * float(b @ (sign * n))
        check(v.mean(), expected, se)
        res = gl.render(sc, lt, cam, RenderSettings(SIZE[0], SIZE[1], lod="original", background=False))
        g, _ = centre(res.linear)
        assert abs(g.mean() / v.mean() - 1) < 0.02 + 5 * se / v.mean(), (g.mean(), v.mean())
        seen[sign] = (v.mean(), g.mean())
    lit = 1 if b[axis] > 0 else -1
    assert seen[lit][0] > seen[-lit][0] and seen[lit][1] > seen[-lit][1]


def test_alpha_cut_coverage_and_premultiplied_film():
    """An elliptical cut-out covers pi sqrt(0.55 * 0.95) / 4 of its card (hard cut, no
    blending); the film is premultiplied: colour / alpha is the covered colour at the edges."""
    p = card(colour=255, reflectance=0.5, shape="ellipse", size=2.0)
    cam = orbit_camera(p.bounds(), 0, 0, 1.0, 40, 1.0)
    img, _ = render_reference(p, CONSTANT, cam, (48, 48), 64, 6)
    # projected card area in pixels: the card (2 x 2 at the target) in a frustum of height
    # 2 d tan(fov / 2) at distance d
    d = np.linalg.norm(cam.eye - p.bounds().mean(0))
    card_px = (2.0 / (2 * d * np.tan(np.radians(20)))) ** 2 * 48 * 48
    frac = img[..., 3].sum() / card_px
    assert abs(frac - np.pi * np.sqrt(0.55 * 0.95) / 4) < 0.02, frac
    # edges of a tilted card cross pixels (the ellipse's texel staircase above is pixel-aligned)
    p = card(normal=(0.3, 0.2, 1.0), colour=255, reflectance=0.5, size=2.0)
    img, _ = render_reference(p, CONSTANT, cam, (48, 48), 64, 6)
    edge = (img[..., 3] > 0.2) & (img[..., 3] < 0.8)
    assert edge.sum() > 10
    straight = img[..., 0][edge] / img[..., 3][edge]
    assert abs(straight.mean() - 1.0) < 0.05, straight.mean()


def test_thin_curved_blades_cover_what_the_path_tracer_covers(gl):
    """The generated grass (curved, tapered alpha-cut blades a pixel or two wide): the original
    LoD covers what the reference covers: within 3 % over four views, 6 % in each (alpha summed
    over the image; measured 1.014-1.048). Reading the covered fraction at the isotropic level,
    the pixel's long axis, gave 1.197-1.239 here (alpha.glsl minor_lod, docs/renderer.md)."""
    from pipeline.bake.stage import BakeSettings, bake_textures
    from pipeline.cluster.stage import ClusterSettings, cluster_plant
    from pipeline.examples.generate import generate_plant
    from renderer.sky_sh import constant_lighting
    from renderer.synthetic import lobe_transfer

    plant = generate_plant("grass", 0, 1000)
    tr = lobe_transfer(plant, 2)
    cloud = cluster_plant(plant, ClusterSettings(epsilon=0.1))  # only the original LoD is drawn
    baked = bake_textures(plant, tr, cloud, BakeSettings(target_texels=1 << 14))
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    ratios = []
    for az, el in ((0, 10), (90, 30), (200, 10), (300, 30)):
        cam = view(plant, az, el, 1.0)
        ref, _ = render_reference(plant, CONSTANT, cam, (128, 128), 8, 1)
        res = gl.render(sc, constant_lighting(1.0), cam, RenderSettings(128, 128, lod="original", background=False))
        ratios.append(float(res.linear[..., 3].sum() / ref[..., 3].sum()))
    assert abs(np.mean(ratios) - 1.0) < 0.03 and max(abs(r - 1.0) for r in ratios) < 0.06, ratios


def test_thin_curved_blades_show_the_colour_the_path_tracer_shows(gl):
    """The same grass, its colour as drawn: the luminance summed over the image with the blade
    texture (dark root, light tip) over the same with the texture grey (alpha kept), in each
    renderer. Geometry and coverage cancel in each ratio; the light does not quite (the roots
    are shadowed where the texture is dark), so ours uses the plant's real transfer (PoCL,
    shadowing). What is left is the colour the pixels show: within 10 % of the path tracer's in
    each of four views, 7 % on average (measured 0.922-0.966 here, 0.94-0.96 at 256²); reading
    the colour at the isotropic level, the footprint's long axis, gave 0.795-0.815 (mesh.frag,
    docs/renderer.md). The rest is not found (ground-truth.md, "The colour of what is drawn")."""
    import copy

    from pipeline.bake.stage import BakeSettings, bake_textures
    from pipeline.cluster.stage import ClusterSettings, cluster_plant
    from pipeline.examples.generate import generate_plant
    from renderer.sky_sh import constant_lighting

    luma = np.array([0.2126, 0.7152, 0.0722])
    plant = generate_plant("grass", 0, 1000)
    grey = copy.deepcopy(plant)
    for m in grey.materials:
        if m.texture is not None:
            m.texture = m.texture.copy()
            m.texture[..., :3] = 128
    from pipeline.transfer.stage import TransferSettings, compute_transfer

    # one transfer for both: the same geometry and alpha
    tr = compute_transfer(plant, TransferSettings(samples=128, bands=2, shadowing=True, translucency=False,
                                                  interreflection=False))
    scenes = {}
    for name, p in (("tex", plant), ("grey", grey)):
        cloud = cluster_plant(p, ClusterSettings(epsilon=0.1))  # only the original LoD is drawn
        baked = bake_textures(p, tr, cloud, BakeSettings(target_texels=1 << 14))
        scenes[name] = single_asset_scene(prototype_from_artifacts(p, tr, cloud, baked))
    ratios = []
    for az, el in ((0, 10), (90, 30), (200, 10), (300, 30)):
        cam = view(plant, az, el, 1.0)
        ref = {n: render_reference(p, CONSTANT, cam, (128, 128), 8, 1)[0] for n, p in (("tex", plant), ("grey", grey))}
        ours = {n: gl.render(scenes[n], constant_lighting(1.0), cam,
                             RenderSettings(128, 128, lod="original", background=False)).linear for n in scenes}
        a_ref = (ref["tex"][..., :3] @ luma).sum() / (ref["grey"][..., :3] @ luma).sum()
        a_ours = (ours["tex"][..., :3] @ luma).sum() / (ours["grey"][..., :3] @ luma).sum()
        ratios.append(float(a_ours / a_ref))
    assert max(abs(r - 1.0) for r in ratios) < 0.10 and abs(np.mean(ratios) - 1.0) < 0.07, ratios


def test_noise_floor_shrinks_with_box_filter_and_resolves():
    """Two seeds of the same scene differ by noise only: coverage ratio 1 (the card is opaque,
    sampled the same), FLIP floor shrinking 2x and 4x box filtered; an image 30 % too bright is
    resolved against that floor, the second seed is not."""
    p = card(colour=188, transmittance=0.2, shape="ellipse")
    sky = sky_of(lambda d: np.repeat((1.0 + 0.8 * d[..., 1:2]), 3, -1), 512)
    cam = view(p, 20, 10, 1.2)
    a, _ = render_reference(p, sky, cam, (32, 32), 8, 7)
    b, _ = render_reference(p, sky, cam, (32, 32), 8, 8)
    floors = [image_metrics(box_downsample(a, f), box_downsample(b, f)) for f in (1, 2, 4)]
    assert floors[0]["flip"] > floors[1]["flip"] > floors[2]["flip"]
    assert abs(floors[0]["coverage_ratio"] - 1) < 0.05
    bright = a.copy()
    bright[..., :3] *= 1.3
    m = with_floor(image_metrics(b, bright), floors[0])
    assert m["luminance_ratio_resolved"] and abs(m["luminance_ratio"] - 1.3) < 0.1
    assert not with_floor(image_metrics(a, b), floors[0])["luminance_ratio_resolved"]


def test_bad_settings_are_one_line_errors():
    p = card()
    with pytest.raises(SettingsError):
        render_reference(p, CONSTANT, view(p, 0, 0), (4, 4), 8)
    with pytest.raises(SettingsError):
        render_reference(p, CONSTANT, view(p, 0, 0), SIZE, 0)


def test_texture_and_image_orientation_match_the_renderer(gl):
    """A card whose texture is cut on its left quarter and top quarter: the reference and the
    renderer's original LoD cover the same pixels (u, v and the image axes agree)."""
    tex = leaf_texture(32, (255, 255, 255), "square")
    tex[:, :8, 3] = 0
    tex[:8, :, 3] = 0
    a = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (2.0, 2.0), bands=3, texture=tex)
    sc = single_asset_scene(prototype_from_artifacts(*a))
    lt, _ = linear_sky_lighting()
    cam = orbit_camera(a[0].bounds(), 25, 15, 1.0, 40, 1.0)
    ref, _ = render_reference(a[0], sky_with_sun(lt, 512), cam, (40, 40), 16, 9)
    gl_img = gl.render(sc, lt, cam, RenderSettings(40, 40, lod="original", background=False)).linear
    m = image_metrics(ref, gl_img)
    assert m["iou"] > 0.9 and abs(m["coverage_ratio"] - 1) < 0.05, m


def test_reference_command(tmp_path):
    """plantbake reference on a one-card OBJ writes a premultiplied EXR; a missing plant is one
    error line and exit 2."""
    obj = tmp_path / "card.obj"
    obj.write_text("v -1 0 0\nv 1 0 0\nv 1 2 0\nv -1 2 0\nf 1 2 3 4\n")
    out = tmp_path / "ref.exr"
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "reference", str(obj), "-o", str(out),
                        "--size", "16x16", "--spp", "4", "--time", "09:30", "--json", "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert out.is_file() and 0 < info["coverage"] < 1 and info["stats"]["spp"] == 4
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "reference", str(tmp_path / "nope.obj"),
                        "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_integrator_matches_mitsubas_path_integrator_where_they_must_agree():
    """With the visible colour equal to the bounce reflectance (camera tint 1), no cut-outs and
    no transmission, the reference integrator is plain path tracing: it must agree with
    Mitsuba's own ``path`` integrator on two cards lit by a sky with a small bright sun
    (next-event estimation, MIS and interreflection all exercised)."""
    p = card(colour=188, reflectance=ALBEDO_188, centres=((0, 0, 0), (0.6, 0, -0.6)), size=1.5)
    p.positions[4:] = (p.positions[4:] - [0.6, 0, -0.6]) @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]) + [0.6, 0, -0.6]
    sky = daylight.splat_sun(sky_of(lambda d: np.repeat(0.5 + 0.5 * np.maximum(d[..., 1:2], 0), 3, -1), 1024),
                             np.array([0.5, 0.6, 0.62]) / np.linalg.norm([0.5, 0.6, 0.62]), [20.0] * 3, 2.0)
    cam = view(p, 20, 15, 1.1)
    scene, integ = build_scene(p, sky, cam, 32, 32)
    mine = np.asarray(mi.render(scene, integrator=integ, spp=256, seed=3))
    ref = np.asarray(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 13}), spp=256, seed=4))
    cov = mine[..., 3] > 0.999
    assert cov.sum() > 100
    a, b = mine[..., :3][cov], ref[..., :3][cov]
    d = (a - b).ravel()  # per-pixel difference: the scene's own variation cancels, noise stays
    se = float(d.std() / np.sqrt(d.size))
    assert abs(d.mean()) < 4 * se + 0.005 * b.mean(), (a.mean(), b.mean(), se)


@pytest.mark.slow
def test_compare_pathtraced_cli_json(tmp_path):
    """compare --reference pathtraced --json: per view and scale both LoDs with their floor,
    cached references reused on a second run (no rendering time), the picture three wide."""
    usda = export_asset(*bush(16, seed=10), EffectPlan(), ExportSettings(name="b"), tmp_path / "b")
    args = ["compare", str(usda), "--reference", "pathtraced", "--views", "2", "--times", "10:00",
            "--elevations", "10,40", "--size", "32x32", "--spp", "4", "--cache", str(tmp_path / "c"),
            "-o", str(tmp_path / "p.png"), "--json", "-q"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["reference"] == "pathtraced" and len(d["views"]) == 4
    v = d["views"][0]
    assert set(v["scales"]) == {"1", "2", "4"} and v["reference_seconds"] > 0
    for lod in ("original", "billboards"):
        m = v["scales"]["1"][lod]
        assert 0 <= m["flip"] <= 1 and m["flip_floor"] > 0 and isinstance(m["flip_resolved"], bool)
        assert 0 < m["coverage_ratio"] < 3 and 0 < m["iou"] <= 1
    assert d["overall"]["views"] == 4 and "flip" in d["overall"]["1"]["billboards"]
    r2 = CliRunner().invoke(cli, args)
    assert r2.exit_code == 0 and all(x["reference_seconds"] == 0 for x in json.loads(r2.output)["views"])
    assert Image.open(tmp_path / "p.png").size == (3 * 32, 4 * 32)
