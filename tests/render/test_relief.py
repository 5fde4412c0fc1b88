"""Relief billboards (pipeline/bake/relief.py, renderer/shaders/relief.glsl), real GL.

Oracle: the original level of detail, the same cards drawn as meshes where they are. A card that
lies off its billboard's plane is drawn flat ``d sin(theta)`` away from it, seen at ``theta``
from the plane's normal; with the relief the billboard draws it where the mesh is.
"""
import numpy as np
import pytest

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.bake.sun_table import CROWDED_CARD_AREA, crowded
from pipeline.errors import SettingsError
from pipeline.model import Billboard, BillboardCloud
from renderer.camera import orbit_camera
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import card_plant, lobe_transfer

SIZE = 256


def _off_plane_asset(height: float, tilt_deg: float = 0.0):
    """One leaf card (1 m) ``height`` m in front of a 2 m billboard in the plane z = 0, the
    card turned ``tilt_deg`` about +Y (so its height varies across it)."""
    t = np.radians(tilt_deg)
    plant = card_plant([[0.2, 0.1, height]], [[np.sin(t), 0.0, np.cos(t)]], [[0, 1, 0]], (1.0, 1.0))
    tr = lobe_transfer(plant, 3)
    bb = Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-1.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]), np.array([2.0, 2.0]), np.array([0, 1], np.int32),
                   abs(height) + 0.5, 0.2)
    cloud = BillboardCloud([bb], np.zeros(0, np.int32), None, abs(height) + 0.5, {"billboards": 1})
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=128, relief="always"))
    return plant, baked, single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))


def _centroid_and_area(img):
    a = img[..., 3].astype(np.float64)
    ys, xs = np.mgrid[:a.shape[0], :a.shape[1]]
    s = a.sum()
    return np.array([(xs * a).sum() / s, (ys * a).sum() / s]), s


def test_the_bake_keeps_each_side_s_height_above_the_plane():
    _, baked, _ = _off_plane_asset(0.4)
    rel = baked.atlases[0].relief
    assert rel is not None and rel[0].shape[2] == 2
    cov = baked.atlases[0].color[0][..., 3] >= 0.5
    assert cov.sum() > 100
    # one flat card: what the front and the back see is at its height, 0.4 m
    assert np.allclose(rel[0][cov], 0.4, atol=1e-4)
    # coarser levels: the push-pull fill keeps that height, not the empty plane's 0
    assert abs(float(rel[3][..., 0].max()) - 0.4) < 1e-3


@pytest.mark.parametrize("az, tilt", [(40.0, 0.0), (220.0, 0.0), (35.0, 25.0)])
def test_a_card_off_its_plane_is_drawn_where_it_is(renderer, az, tilt):
    """Seen 40 degrees off the normal (and from behind), the relief billboard's card lands
    within half a pixel of the mesh's; flat it is shifted by d sin(theta) (several pixels), and
    its covered area stays the mesh's within 3 % (a hit within one march step counts: its
    edges widen by up to a step along the ray, relief.glsl)."""
    height = 0.4
    _, _, sc = _off_plane_asset(height, tilt)
    cam = orbit_camera(sc.bounds(), az, 0.0, 1.0, 40, 1.0)
    out = {}
    for name, lod, relief in (("mesh", "original", True), ("relief", "billboards", True),
                              ("flat", "billboards", False)):
        st = RenderSettings(SIZE, SIZE, lod=lod, background=False, relief=relief, shadows=False)
        out[name] = _centroid_and_area(renderer.render(sc, constant_lighting(1.0), cam, st).linear)
    (cm, am), (cr, ar), (cf, af) = out["mesh"], out["relief"], out["flat"]
    assert np.linalg.norm(cf - cm) > 4.0, "the test's flat shift is too small to tell anything"
    assert np.linalg.norm(cr - cm) < 0.5, (cr, cm, cf)
    assert abs(ar / am - 1.0) < 0.03, (ar, am, af)


def test_stacked_cards_keep_the_top_for_the_front_and_the_bottom_for_the_back():
    # two cards over each other, 0.3 m above and 0.2 m below the plane: where both are, the
    # front sees the upper one and the back the lower one; where only the upper one is, both
    plant = card_plant([[0.0, 0.0, 0.3], [0.4, 0.0, -0.2]], [[0, 0, 1]] * 2, [[0, 1, 0]] * 2, (1.0, 1.0),
                       texture=np.full((8, 8, 4), 255, np.uint8))
    tr = lobe_transfer(plant, 3)
    bb = Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-1.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]), np.array([2.0, 2.0]), np.array([0, 1, 2, 3], np.int32), 0.3, 0.5)
    cloud = BillboardCloud([bb], np.zeros(0, np.int32), None, 0.3, {"billboards": 1})
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=64, relief="always"))
    pl, rel = baked.placements[0], baked.atlases[0].relief[0]

    def at(x):  # the texel under plane point (x, 0)
        return rel[int(pl.y + pl.h * 0.5), int(pl.x + pl.w * (x + 1.0) / 2.0)]

    assert np.allclose(at(0.3), [0.3, -0.2], atol=1e-4)   # both cards
    assert np.allclose(at(-0.3), [0.3, 0.3], atol=1e-4)   # the upper one only
    assert np.allclose(at(0.8), [-0.2, -0.2], atol=1e-4)  # the lower one only


def test_auto_keeps_the_relief_only_for_a_slab_many_texels_thick():
    # one flat card spans no height at all; cards spread over 0.5 m at 64 texels a metre span 32
    # texels (pipeline.bake.relief.MIN_SLAB_TEXELS)
    _, flat, _ = _off_plane_asset(0.4)
    plant = card_plant([[0.0, 0.0, 0.25], [0.3, 0.3, -0.25]], [[0, 0, 1]] * 2, [[0, 1, 0]] * 2, (0.8, 0.8))
    bb = Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-1.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]), np.array([2.0, 2.0]), np.array([0, 1, 2, 3], np.int32), 0.25, 0.5)
    cloud = BillboardCloud([bb], np.zeros(0, np.int32), None, 0.25, {"billboards": 1})
    thick = bake_textures(plant, lobe_transfer(plant, 3), cloud, BakeSettings(texels_per_meter=64))
    thin = bake_textures(plant, lobe_transfer(plant, 3), cloud, BakeSettings(texels_per_meter=8))
    assert thick.stats["relief_slab_texels"] == pytest.approx(32.0, rel=0.05) and thick.stats["relief"]
    assert thick.atlases[0].relief is not None
    assert thin.stats["relief_slab_texels"] < 8.0 and thin.atlases[0].relief is None and not thin.stats["relief"]
    assert flat.stats["relief"]  # "always" keeps it whatever the slab


def test_auto_bakes_the_sun_table_where_the_billboards_are_flat():
    """BakeSettings.sun_table "auto": the plant's own sun shadow is traced for flat billboards
    (the slab too thin for the relief) and for crowded clouds, and dropped where the relief is
    kept over a sparse one; "always" and "never" (and the flag's True / False) force it either way."""
    plant = card_plant([[0.0, 0.0, 0.25], [0.3, 0.3, -0.25]], [[0, 0, 1]] * 2, [[0, 1, 0]] * 2, (0.8, 0.8))
    bb = Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-1.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]), np.array([2.0, 2.0]), np.array([0, 1, 2, 3], np.int32), 0.25, 0.5)
    cloud = BillboardCloud([bb], np.zeros(0, np.int32), None, 0.25, {"billboards": 1})
    tr = lobe_transfer(plant, 3, visibility=0.9)  # a self-shadowing transfer: the table can be traced

    def bake(tpm, **kw):
        return bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=tpm, **kw))

    thick, thin = bake(64), bake(8)
    assert thick.stats["relief"] and not thick.stats["sun_table"] and thick.atlases[0].sun_visibility is None
    assert not thin.stats["relief"] and thin.stats["sun_table"] and thin.atlases[0].sun_visibility is not None
    assert thin.atlases[0].sun_gain is not None and thick.atlases[0].sun_gain is None
    assert bake(64, sun_table="always").stats["sun_table"] and bake(64, sun_table=True).stats["sun_table"]
    assert not bake(8, sun_table="never").stats["sun_table"] and not bake(8, sun_table=False).stats["sun_table"]
    forced = bake(8, relief="always")  # a relief forced on over a sparse cloud: auto leaves the table out
    assert forced.stats["relief"] and not forced.stats["sun_table"]
    with pytest.raises(SettingsError):
        bake(8, sun_table="sometimes")
    # a crowded cloud (cards of CROWDED_CARD_AREA squared diameters and more) keeps the table
    # with its relief; the same plant's 2 m card is sparse
    d = plant.bounding_sphere_diameter()
    side = float(np.sqrt(CROWDED_CARD_AREA * 1.05) * d)
    big = Billboard(bb.normal, bb.offset, np.array([-side / 2, -side / 2, 0.0]), bb.axis_u, bb.axis_v,
                    np.array([side, side]), bb.faces, bb.max_error, bb.coverage)
    crowd = BillboardCloud([big], np.zeros(0, np.int32), None, 0.25, {"billboards": 1})
    assert crowded(crowd, d) and not crowded(cloud, d)
    both = bake_textures(plant, tr, crowd, BakeSettings(texels_per_meter=24))
    assert both.stats["relief"] and both.stats["sun_table"] and both.atlases[0].sun_visibility is not None
    assert not bake_textures(plant, tr, crowd, BakeSettings(texels_per_meter=24, sun_table="never")).stats["sun_table"]


def test_a_leaf_off_its_plane_takes_the_sun_shadow_of_what_lies_on_its_sun_ray(renderer):
    """A leaf 0.4 m above its billboard's plane under an occluder on its sun ray (a second card
    on a billboard of its own): the mesh draws it in shadow, and so must the relief billboard,
    whose shadow-map lookup is where that ray meets the plane (billboard.frag), not under the
    pixel (there the leaf came out lit). The leaf's pixels are the mesh's without the occluder."""
    from renderer.synthetic import sun_lighting

    sun = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    leaf, occ = np.array([0.0, 0.0, 0.4]), np.array([0.0, 0.0, 0.4]) + 1.6 * sun
    white = np.full((8, 8, 4), 255, np.uint8)

    def scene(with_occluder):
        cs = [leaf, occ] if with_occluder else [leaf]
        plant = card_plant(cs, [[0, 0, 1]] * len(cs), [[0, 1, 0]] * len(cs), (0.8, 0.8), texture=white)
        bbs = [Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-1.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                         np.array([0.0, 1.0, 0.0]), np.array([2.0, 2.0]), np.array([0, 1], np.int32), 0.4, 0.2)]
        if with_occluder:
            z = float(occ[2])
            bbs.append(Billboard(np.array([0.0, 0.0, 1.0]), z, occ + [-0.5, -0.5, 0.0], np.array([1.0, 0.0, 0.0]),
                                 np.array([0.0, 1.0, 0.0]), np.array([1.0, 1.0]), np.array([2, 3], np.int32), 0.0, 0.6))
        cloud = BillboardCloud(bbs, np.zeros(0, np.int32), None, 0.4, {"billboards": len(bbs)})
        tr = lobe_transfer(plant, 3)
        baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=64, relief="always"))
        return single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))

    alone, shaded = scene(False), scene(True)
    # from the side away from the sun, so that the occluder is not in front of the leaf
    cam = orbit_camera(shaded.bounds(), 300.0, 20.0, 1.2, 40, 1.0)
    lt = sun_lighting(sun, sun=100.0, sky=0.5)

    def render(sc, lod):
        return renderer.render(sc, lt, cam, RenderSettings(SIZE, SIZE, lod=lod, background=False)).linear

    mask = render(alone, "original")[..., 3] > 0.99
    assert mask.sum() > 500
    lum = {k: float(render(sc, lod)[..., :3][mask].mean())
           for k, (sc, lod) in {"lit": (alone, "original"), "mesh": (shaded, "original"),
                                "relief": (shaded, "billboards")}.items()}
    assert lum["mesh"] < 0.3 * lum["lit"], lum  # the occluder shadows the leaf
    assert abs(lum["relief"] / lum["mesh"] - 1.0) < 0.25, lum


@pytest.mark.parametrize("az, el", [(300.0, 20.0), (0.0, 30.0)])
def test_a_leaf_off_its_plane_casts_its_shadow_from_where_it_is(renderer, az, el):
    """The converse: a leaf 0.6 m above its billboard's plane shadows a receiver (a card on a
    billboard of its own) on its sun ray. The shadow pass marches the sun's ray through the
    relief as the main pass marches the view's (shaders/shadow.frag), so the leaf casts from
    where it is: the receiver is as dark as the mesh's. Drawn flat, the leaf casts from the plane,
    0.6 m along the sun's ray from the receiver's, and misses it (it comes out lit)."""
    from renderer.synthetic import sun_lighting

    sun = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    leaf = np.array([0.0, 0.0, 0.6])
    rec = leaf - 1.2 * sun
    white = np.full((8, 8, 4), 255, np.uint8)

    def scene(parts):
        plant = card_plant(parts, [[0, 0, 1]] * len(parts), [[0, 1, 0]] * len(parts), (0.6, 0.6), texture=white)
        bbs = []
        for k, c in enumerate(parts):
            faces = np.array([2 * k, 2 * k + 1], np.int32)
            if c is leaf:
                bbs.append(Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-1.0, -1.0, 0.0]),
                                     np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([2.0, 2.0]),
                                     faces, 0.6, 0.2))
            else:
                bbs.append(Billboard(np.array([0.0, 0.0, 1.0]), float(c[2]), c + [-0.5, -0.5, 0.0],
                                     np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 1.0]),
                                     faces, 0.0, 0.6))
        cloud = BillboardCloud(bbs, np.zeros(0, np.int32), None, 0.6, {"billboards": len(bbs)})
        tr = lobe_transfer(plant, 3)
        baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=64, relief="always"))
        return single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))

    alone, both, leaf_alone = scene([rec]), scene([leaf, rec]), scene([leaf])
    cam = orbit_camera(both.bounds(), az, el, 1.2, 40, 1.0)
    lt = sun_lighting(sun, sun=100.0, sky=0.5)

    def render(sc, lod, relief=True, relief_shadows=True):
        st = RenderSettings(SIZE, SIZE, lod=lod, background=False, relief=relief, relief_shadows=relief_shadows)
        return renderer.render(sc, lt, cam, st).linear

    # the receiver's pixels that the leaf does not hide from the camera
    mask = (render(alone, "original")[..., 3] > 0.99) & (render(leaf_alone, "original")[..., 3] < 0.01)
    assert mask.sum() > 400
    lum = {k: float(render(sc, lod, *flags)[..., :3][mask].mean())
           for k, (sc, lod, *flags) in {"lit": (alone, "original"), "mesh": (both, "original"),
                                        "relief": (both, "billboards"),
                                        "flat": (both, "billboards", False),
                                        "flat_shadows": (both, "billboards", True, False)}.items()}
    assert lum["mesh"] < 0.1 * lum["lit"], lum  # the leaf shadows the receiver
    assert lum["flat"] > 0.9 * lum["lit"], lum  # cast from the plane, it misses
    assert lum["flat_shadows"] > 0.9 * lum["lit"], lum  # --flat-shadows: the same
    assert abs(lum["relief"] / lum["mesh"] - 1.0) < 0.1, lum


@pytest.mark.parametrize("sun_deg", [20.0, 45.0, 65.0])
def test_an_oblique_sun_sees_each_leaf_as_wide_as_the_mesh_s(renderer, monkeypatch, sun_deg):
    """Leaves at heights from -0.3 to 0.35 m over one relief billboard, the sun ``sun_deg`` off
    its plane's normal, a shadow-map texel under a third of an atlas texel (magnified, as a
    close-up's map is). The shadow pass counts a hit within one march step of a leaf's surface: a
    level-0 texel a step widened every leaf by about a texel along the sun's ray (1.08-1.11 of the
    mesh's casters here; on the shared pine the branches under its needles got 0.85 of the path
    tracer's sun). Eight steps a texel (RenderSettings.relief_shadow_steps), found coarse to fine
    (relief.glsl relief_refined), keep the cards' own casters. Oracle: the original LoD's
    casters, the same cards as meshes."""
    import renderer.render as render_module
    from renderer.passes import shadow as shadow_module
    from renderer.synthetic import sun_lighting

    centres = [[-0.55, -0.5, 0.35], [0.05, -0.45, -0.3], [-0.5, 0.25, -0.1], [0.15, 0.3, 0.25]]
    plant = card_plant(centres, [[0, 0, 1]] * 4, [[0, 1, 0]] * 4, (0.35, 0.35),
                       texture=np.full((8, 8, 4), 255, np.uint8))
    # a plane wide enough that the sun's ray through every card crosses it inside the quad
    bb = Billboard(np.array([0.0, 0.0, 1.0]), 0.0, np.array([-2.0, -2.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]), np.array([4.0, 4.0]), np.arange(8, dtype=np.int32), 0.4, 0.2)
    cloud = BillboardCloud([bb], np.zeros(0, np.int32), None, 0.4, {"billboards": 1})
    tr = lobe_transfer(plant, 3)
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=48, relief="always"))
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    maps = []

    def keep(*a, **k):
        m = shadow_module.shadow_pass(*a, **k)
        maps.append(np.frombuffer(m.texture.read(), np.float32).reshape(-1, 2))
        return m

    monkeypatch.setattr(render_module, "shadow_pass", keep)
    t = np.radians(sun_deg)
    lt = sun_lighting(np.array([np.sin(t) * 0.8, np.sin(t) * 0.6, np.cos(t)]), sun=10.0, sky=0.2)
    cam = orbit_camera(sc.bounds(), 0, 60, 1.5, 40, 1.0)
    got = {}
    for lod, steps in (("original", 1), ("billboards", 1), ("fine", 8)):
        st = RenderSettings(64, 64, lod="original" if lod == "original" else "billboards", background=False,
                            shadow_size=1024, relief_shadow_steps=steps)
        renderer.render(sc, lt, cam, st)
        got[lod] = int((maps.pop()[:, 1] >= 0).sum())
    assert got["original"] > 5000, got
    assert abs(got["fine"] / got["original"] - 1.0) < 0.04, got
    # the default, a level-0 texel a step: the casters' rim, which stands in for the leaves the
    # relief's two surfaces do not hold (docs/accuracy/ground-truth.md, "The shadow pass's steps")
    assert got["billboards"] / got["original"] > 1.05, got


def test_relief_shadow_steps_are_checked():
    assert RenderSettings(relief_shadow_steps=8).validate().relief_shadow_steps == 8
    for bad in (0, 17, 2.5):
        with pytest.raises(SettingsError, match="relief_shadow_steps"):
            RenderSettings(relief_shadow_steps=bad).validate()
