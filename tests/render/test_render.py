"""Renderer passes on hand-made artifacts (headless EGL / llvmpipe)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.model import BOUNCE_COEFFS, Atlas, AtlasPlacement, BakedTextures
from renderer.camera import Camera, look_at, orbit_camera, perspective
from renderer.render import RenderSettings, packed_light, instance_rotations
from renderer.scene import Scene, prototype_from_artifacts, single_asset_scene
from pipeline.sh import rotate_sh, sh_basis
from renderer.sky_sh import Lighting, constant_lighting, daylight_lighting
from renderer.synthetic import bush, card_asset, leaf_texture, sun_lighting

LUMA = np.array([0.2126, 0.7152, 0.0722])


def card_proto(bands=3, shape="square", color=(255, 255, 255), translucency=0.0, **kw):
    tex = leaf_texture(32, color, shape)
    a = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0), bands=bands,
                   translucency=translucency, texture=tex, **kw)
    return prototype_from_artifacts(*a), a


def settings(lod="billboards", w=96, h=96, **kw):
    return RenderSettings(w, h, lod=lod, background=False, **kw)


@pytest.mark.parametrize("lod", ["billboards", "original"])
@pytest.mark.parametrize("shape,frac", [("square", 1.0), ("ellipse", np.pi * np.sqrt(0.55 * 0.95) / 4)])
def test_coverage_matches_projected_area(renderer, lod, shape, frac):
    proto, _ = card_proto(shape=shape)
    sc = single_asset_scene(proto)
    cam = orbit_camera(sc.bounds(), 0, 0, 1.05, 40, 1.0)
    res = renderer.render(sc, daylight_lighting(time="12:00"), cam, settings(lod, 128, 128))
    d = np.linalg.norm(cam.eye - proto.centre)
    side = 1.0 / (2 * d * np.tan(np.radians(20)))  # card height / image height
    expected = side * side * frac
    cov = float(res.linear[..., 3].mean())
    assert abs(cov - expected) < 0.04 * expected, (cov, expected)
    assert np.all(np.isfinite(res.linear))


def _plant_luma(res):
    m = res.linear[..., 3] > 0.99
    assert m.sum() > 20
    return float((res.linear[..., :3][m] @ LUMA).mean())


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_noon_brighter_than_seven(renderer, lod):
    pl = bush(30, seed=2)
    sc = single_asset_scene(prototype_from_artifacts(*pl))
    cam = orbit_camera(sc.bounds(), 150, 25, aspect=1.0)
    noon = renderer.render(sc, daylight_lighting(time="12:00"), cam, settings(lod))
    seven = renderer.render(sc, daylight_lighting(time="07:00"), cam, settings(lod))
    # June at 48N: the sun is already at 27 deg at 07:00 (83 vs 103 klux), so the margin is modest
    assert _plant_luma(noon) > 1.08 * _plant_luma(seven)
    assert np.all(np.isfinite(noon.linear)) and np.all(np.isfinite(seven.linear))


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_plant_in_shadow_is_darker(renderer, lod):
    # receiver: horizontal card at y=0; occluder: a second instance 1 m above it
    tex = leaf_texture(32, (200, 200, 200), "square")
    a = card_asset([[0, 0, 0]], [[0, 1, 0]], [[0, 0, -1]], (1.0, 1.0), texture=tex)
    proto = prototype_from_artifacts(*a)
    up = np.eye(4)
    up[1, 3] = 1.0
    lit = sun_lighting([0.05, 1, 0.02])
    cam_view = look_at([0, 3, 0.6], [0, 0, 0])
    cam = Camera(cam_view, perspective(30, 1, 0.1, 10), np.array([0, 3, 0.6]), 0.1, 10, 30, 1)
    # camera looks down on both; mask the receiver by rendering it alone first
    alone = renderer.render(Scene([proto], [np.eye(4)[None]]), lit, cam, settings(lod))
    both = renderer.render(Scene([proto, proto], [np.eye(4)[None], up[None]]), lit,
                           Camera(look_at([0, 0.5, 0.0001], [0, -1, 0]), perspective(60, 1, 0.05, 10),
                                  np.array([0, 0.5, 0]), 0.05, 10, 60, 1), settings(lod))
    # from between the cards, looking down: only the receiver is seen
    m_both = both.linear[..., 3] > 0.99
    m_alone = alone.linear[..., 3] > 0.99
    lum_shadow = float((both.linear[..., :3][m_both] @ LUMA).mean())
    lum_lit = float((alone.linear[..., :3][m_alone] @ LUMA).mean())
    assert both.stats["shadow_pass"]
    assert lum_shadow < 0.2 * lum_lit, (lum_shadow, lum_lit)
    # the paper's rule darkens the sky term too
    paper = renderer.render(Scene([proto, proto], [np.eye(4)[None], up[None]]), lit,
                            Camera(look_at([0, 0.5, 0.0001], [0, -1, 0]), perspective(60, 1, 0.05, 10),
                                   np.array([0, 0.5, 0]), 0.05, 10, 60, 1), settings(lod, sun_mode="paper"))
    lum_paper = float((paper.linear[..., :3][paper.linear[..., 3] > 0.99] @ LUMA).mean())
    assert lum_paper < lum_shadow


def _random_card(rng, bands, channels):
    """A card whose 4 vertices share random transfer coefficients (so every texel holds them)."""
    tex = leaf_texture(32, (180, 120, 90), "square")
    a = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0), bands=bands, texture=tex,
                   channels=channels)
    plant, tr, cloud, _ = a
    c = bands * bands
    t = rng.normal(scale=0.15, size=(2, channels, c)).astype(np.float32)
    t[:, :, 0] = np.abs(t[:, :, 0]) + 0.3
    tr.coeffs[:] = t[None]
    # a random bounce part (bands 0-1), positive in every direction: DC above |L1|
    bn = rng.normal(scale=0.02, size=(2, channels, BOUNCE_COEFFS)).astype(np.float32)
    bn[:, :, 0] = 0.2
    tr.bounce = np.broadcast_to(bn[None], (plant.n_vertices, 2, channels, BOUNCE_COEFFS)).copy()
    from renderer.synthetic import bake_cards

    return plant, tr, cloud, bake_cards(plant, tr, cloud, 16), t


@pytest.mark.parametrize("sun_mode", ["transfer", "direct"])
@pytest.mark.parametrize("lod", ["billboards", "original"])
@pytest.mark.parametrize("bands,channels", [(3, 3), (2, 1), (4, 3)])
def test_shader_relighting_equals_cpu(renderer, lod, bands, channels, sun_mode):
    """transfer: the sun through T(w_sun); direct: E (max(0, n.s)/pi x shadow + bounce(w_sun)),
    the bounce part evaluated with bands 0-1 of pipeline/sh.py in the instance's frame."""
    rng = np.random.default_rng(bands * 10 + channels)
    plant, tr, cloud, baked, t = _random_card(rng, bands, channels)
    proto = prototype_from_artifacts(plant, tr, cloud, baked)
    sky = rng.normal(scale=0.4, size=(3, 36))
    sky[:, 0] = 3.0
    sun_dir = np.array([0.3, 0.8, 0.5])
    sun_dir /= np.linalg.norm(sun_dir)
    lt = Lighting(sky, sun_dir, np.array([2.0, 1.5, 1.0]), np.zeros((8, 16, 3), np.float32), "none")
    # a rotated, scaled instance seen from its front
    ang = np.radians(35)
    rot = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    m = np.eye(4)
    m[:3, :3] = rot * 1.5
    n_world = rot @ [0, 0, 1.0]
    eye = n_world * 3.0
    cam = Camera(look_at(eye, [0, 0, 0]), perspective(20, 1, 0.5, 10), eye, 0.5, 10, 20, 1)
    res = renderer.render(Scene([proto], [m[None]]), lt, cam, settings(lod, 64, 64, shadows=False, sun_mode=sun_mode))
    px = res.linear[24:40, 24:40]
    assert np.all(px[..., 3] > 0.999)
    # CPU: world sky against the transfer rotated into the world, sun through T(w_sun)
    base = (np.array([180, 120, 90]) / 255.0) ** 2.2  # approx sRGB decode, refined below
    base = np.where(np.array([180, 120, 90]) / 255.0 <= 0.04045, np.array([180, 120, 90]) / 255.0 / 12.92,
                    ((np.array([180, 120, 90]) / 255.0 + 0.055) / 1.055) ** 2.4)
    tw = rotate_sh(t[0].astype(np.float64), rot)  # (K, C) front side in the world frame
    tk = np.broadcast_to(tw, (3, bands * bands))
    sky_term = np.maximum((sky[:, : bands * bands] * tk).sum(1), 0)
    sun_term = np.maximum(lt.sun_irradiance * (tk @ sh_basis(sun_dir[None], bands)[0]), 0)
    if sun_mode == "direct":
        local_sun = rot.T @ sun_dir  # the bounce part lives in the asset's frame
        bounce = np.broadcast_to(tr.bounce[0, 0] @ sh_basis(local_sun[None], 2)[0], (3,))
        sun_term = lt.sun_irradiance * (max(float(n_world @ sun_dir), 0.0) / np.pi + bounce)
    expected = base * (sky_term + sun_term)
    got = px[..., :3].reshape(-1, 3).mean(0)
    assert np.allclose(got, expected, rtol=0.01, atol=1e-4), (got, expected)
    assert np.all(np.isfinite(res.linear))


def test_night_sun_below_horizon(renderer):
    pl = bush(20, seed=3)
    sc = single_asset_scene(prototype_from_artifacts(*pl))
    cam = orbit_camera(sc.bounds(), 30, 20, aspect=1.0)
    night = daylight_lighting(time="23:30")
    assert not night.has_sun
    res = renderer.render(sc, night, cam, RenderSettings(64, 64))
    assert not res.stats["shadow_pass"]
    assert np.all(np.isfinite(res.linear))
    noon = renderer.render(sc, daylight_lighting(time="12:00"), cam, RenderSettings(64, 64))
    assert res.linear[..., :3].mean() < 1e-3 * noon.linear[..., :3].mean()
    assert res.image[..., :3].mean() < 10


@pytest.mark.parametrize("lod", ["billboards", "original"])
@pytest.mark.parametrize("bands", [2, 3])
def test_white_furnace(renderer, lod, bands):
    """Constant environment L, fully reflecting diffuse card: radiance L x albedo (1 %)."""
    for albedo_srgb in (255, 128):
        proto, _ = card_proto(bands=bands, color=(albedo_srgb,) * 3)
        sc = single_asset_scene(proto)
        L = 1.7
        albedo = ((albedo_srgb / 255 + 0.055) / 1.055) ** 2.4
        for az in (0, 180):  # front and back side
            cam = orbit_camera(sc.bounds(), az, 10, 1.6, 40, 1.0)
            res = renderer.render(sc, constant_lighting(L), cam, settings(lod, 64, 64))
            px = res.linear[..., :3][res.linear[..., 3] > 0.999]
            assert len(px) > 100
            assert np.allclose(px, L * albedo, rtol=0.01), (px.mean(0), L * albedo)


def test_enclosed_point_reads_zero(renderer):
    """A card inside a closed box: zero sky transfer (nothing reaches it), sun blocked by the
    box's shadow: the card reads 0 while the same card outside the box is lit."""
    inner_tex = leaf_texture(16, (255, 255, 255), "square")
    inner = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (0.4, 0.4), texture=inner_tex,
                       visibility=0.0)
    walls = card_asset([[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]],
                       [[0, -1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0], [0, 0, -1], [0, 0, 1]],
                       [[0, 0, 1], [0, 0, 1], [0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]],
                       (2.05, 2.05), texture=leaf_texture(16, (255, 255, 255), "square"))
    p_in, p_box = prototype_from_artifacts(*inner), prototype_from_artifacts(*walls)
    lt = sun_lighting([0.2, 1, 0.3], sun=100, sky=1.0)
    eye = np.array([0, 0, 0.8])
    cam = Camera(look_at(eye, [0, 0, 0]), perspective(40, 1, 0.05, 5), eye, 0.05, 5, 40, 1)
    for lod in ("billboards", "original"):
        res = renderer.render(Scene([p_in, p_box], [np.eye(4)[None], np.eye(4)[None]]), lt, cam,
                              settings(lod, 64, 64))
        centre = res.linear[28:36, 28:36, :3]
        assert np.all(np.abs(centre) < 1e-6), centre.max()


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_rotating_plant_and_environment_together(renderer, lod):
    pl = bush(30, seed=4, translucency=0.5)
    proto = prototype_from_artifacts(*pl)
    base = daylight_lighting(time="09:30")
    cam = orbit_camera(proto.bounds, 20, 15, aspect=1.0)
    st = settings(lod, 128, 128, shadow_size=2048)
    ref = renderer.render(Scene([proto], [np.eye(4)[None]]), base, cam, st)
    a, b = np.radians(37), np.radians(20)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    r = rx @ ry
    m = np.eye(4)
    m[:3, :3] = r
    rot_light = Lighting(rotate_sh(base.sky_sh, r), r @ base.sun_direction, base.sun_irradiance,
                         base.background, base.window)
    cam2 = Camera(cam.view @ np.linalg.inv(m), cam.proj, m[:3, :3] @ cam.eye, cam.near, cam.far,
                  cam.fov_deg, cam.aspect)
    out = renderer.render(Scene([proto], [m[None]]), rot_light, cam2, st)
    cov = ref.linear[..., 3] > 0.999
    assert abs(out.linear[..., 3].mean() - ref.linear[..., 3].mean()) < 0.01 * ref.linear[..., 3].mean()
    lr = ref.linear[..., :3][cov] @ LUMA
    lo = out.linear[..., :3][cov] @ LUMA
    assert abs(lo.mean() - lr.mean()) < 0.01 * lr.mean(), (lo.mean(), lr.mean())
    # pixel-wise: the bulk of pixels agree (shadow-map texels are resampled under rotation)
    assert np.median(np.abs(lo - lr) / np.maximum(lr, 1e-6)) < 0.01


def test_packed_light_rotation_matches_cpu():
    lt = daylight_lighting(time="15:00")
    ang = 1.1
    r = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    m = np.eye(4)
    m[:3, :3] = r * 2.0
    pk = packed_light(lt, 3, 3, instance_rotations(m[None]))
    # sky red channel of the instance = SH of the world sky seen in the local frame
    sky_local = rotate_sh(lt.sky_for(3), r.T)
    assert np.allclose(pk[0].reshape(6, -1)[0, :9], sky_local[0], atol=1e-6)
    sun_local = r.T @ lt.sun_direction
    assert np.allclose(pk[0].reshape(6, -1)[3, :9] / lt.sun_irradiance[0], sh_basis(sun_local[None], 3)[0], atol=1e-6)


def test_uploaded_mip_level_is_what_is_sampled(renderer):
    """A billboard far away samples the atlas' own coarse levels (red), never GPU-made mips of
    level 0 (green): the textures' mip chain is uploaded level by level."""
    tex = leaf_texture(32, (0, 255, 0), "square")
    plant, tr, cloud, baked = card_asset([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0),
                                         texture=tex)
    atlas = baked.atlases[0]
    for i in range(1, atlas.levels):
        atlas.color[i][..., :3] = [1.0, 0.0, 0.0]
        atlas.color[i][..., 3] = 1.0
    proto = prototype_from_artifacts(plant, tr, cloud, baked)
    lt = constant_lighting(1.0)
    sc = single_asset_scene(proto)
    near = renderer.render(sc, lt, orbit_camera(sc.bounds(), 0, 0, 1.2, 40, 1.0), settings(w=128, h=128))
    far = renderer.render(sc, lt, orbit_camera(sc.bounds(), 0, 0, 12.0, 40, 1.0), settings(w=128, h=128))
    pn = near.linear[..., :3][near.linear[..., 3] > 0.999].mean(0)
    pf = far.linear[..., :3][far.linear[..., 3] > 0.5].mean(0)
    assert pn[1] > 5 * pn[0]
    assert pf[0] > 5 * pf[1]
    # and the SH array's own levels: level 0 lit, coarse levels zero -> the far card is dark
    for side in atlas.sh:
        for i in range(1, len(side)):
            side[i][:] = 0.0
    for i in range(1, atlas.levels):
        atlas.color[i][..., :3] = 1.0
    proto2 = prototype_from_artifacts(plant, tr, cloud, baked)
    sc2 = single_asset_scene(proto2)
    far2 = renderer.render(sc2, lt, orbit_camera(sc2.bounds(), 0, 0, 12.0, 40, 1.0), settings(w=128, h=128))
    assert far2.linear[..., :3][far2.linear[..., 3] > 0.5].max() < 0.05


def test_mip_texture_levels_readback(renderer):
    """textureLod at level i returns exactly the uploaded level i of a 2D array texture."""
    from renderer.context import MipTexture

    ctx = renderer.ctx
    ctx.__enter__()  # make it current (other tests may have made their own contexts)
    levels = [np.full((3, 16 >> i, 16 >> i, 4), 0.1 * (i + 1), np.float32) for i in range(5)]
    for i, lv in enumerate(levels):
        lv[2] = 0.5 + 0.05 * i  # layer 2 differs
    tex = MipTexture(levels, array=True)
    prog = ctx.program(vertex_shader="""#version 430
        out vec2 uv; void main(){ vec2 p = vec2(float((gl_VertexID<<1)&2), float(gl_VertexID&2));
        uv = p; gl_Position = vec4(p*2.0-1.0, 0, 1);} """,
        fragment_shader="""#version 430
        in vec2 uv; uniform sampler2DArray t; uniform float lod; uniform float layer; out vec4 o;
        void main(){ o = textureLod(t, vec3(uv, layer), lod); }""")
    fbo = ctx.framebuffer([ctx.texture((4, 4), 4, dtype="f4")])
    vao = ctx.vertex_array(prog, [])
    tex.use(0)
    prog["t"].value = 0
    for i in range(5):
        for layer in (0, 2):
            fbo.use()
            prog["lod"].value = float(i)
            prog["layer"].value = float(layer)
            vao.render(vertices=3)
            got = np.frombuffer(fbo.color_attachments[0].read(), np.float32).reshape(4, 4, 4)
            assert np.allclose(got, levels[i][layer, 0, 0], atol=1e-3), (i, layer, got[0, 0])
    tex.release()
    ctx.__exit__(None, None, None)


def test_frustum_culling_and_instancing(renderer):
    pl = bush(12, seed=5)
    proto = prototype_from_artifacts(*pl)
    xs = np.arange(-20, 21, 2.0)
    mats = np.tile(np.eye(4), (len(xs) ** 2, 1, 1))
    g = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    mats[:, 0, 3], mats[:, 2, 3] = g[:, 0], g[:, 1]
    sc = Scene([proto], [mats])
    cam = orbit_camera(np.array([[-1, 0, -1], [1, 1, 1.0]]), 0, 10, 2.0, 40, 1.0)
    res = renderer.render(sc, daylight_lighting(), cam, RenderSettings(96, 96))
    assert 0 < res.stats["instances"] < len(mats)
    assert res.stats["draw_calls"] == 1
    assert res.stats["triangles"] == res.stats["instances"] * proto.triangles("billboards")
    assert np.all(np.isfinite(res.linear))
