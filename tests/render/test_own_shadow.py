"""Sun mode ``transfer``: the sun shadow map leaves a plant's own leaves out where its transfer
holds self-shadowing (passes/shadow.py caster ids), so direct sun inside a crown is not
attenuated twice; another plant's leaves, and the plant's own where its transfer lacks
shadowing, still cast. Sun mode ``direct`` (the default): the sun term has no visibility of its
own, so every plant's leaves cast, its own included."""
import numpy as np
import pytest

from pipeline.bake.stage import BakeSettings, bake_textures
from renderer.camera import Camera, look_at, perspective
from renderer.render import RenderSettings
from renderer.scene import Scene, prototype_from_artifacts
from renderer.sky_sh import constant_lighting
from renderer.synthetic import card_cloud, card_plant, leaf_texture, lobe_transfer

LUMA = np.array([0.2126, 0.7152, 0.0722])
TEX = leaf_texture(32, (200, 200, 200), "square")


def _proto(centres, effects, sun_table=False, table_value=None):
    """Horizontal 1 m cards (facing +Y) at ``centres``, baked, with ``effects`` in its transfer;
    ``table_value``: the baked sun table replaced by this constant."""
    plant = card_plant(centres, [[0, 1, 0]] * len(centres), [[0, 0, -1]] * len(centres), (1.0, 1.0), texture=TEX)
    tr = lobe_transfer(plant, 3)
    tr.effects = list(effects)
    cloud = card_cloud(plant)
    st = BakeSettings(texels_per_meter=32, sun_table=sun_table or table_value is not None)
    baked = bake_textures(plant, tr, cloud, st)
    if table_value is not None:
        for a in baked.atlases:
            a.sun_visibility = [[np.full_like(lv, table_value) for lv in ch] for ch in a.sun_visibility]
    return prototype_from_artifacts(plant, tr, cloud, baked)


def _sun(direction, sun=100.0, sky=0.2):
    lt = constant_lighting(sky)
    d = np.asarray(direction, float)
    lt.sun_direction = d / np.linalg.norm(d)
    lt.sun_irradiance = np.full(3, sun)
    return lt


@pytest.fixture(scope="module")
def view():
    # looking down at the low card at y = 0 from just under the high card at y = 1
    cam = Camera(look_at([0, 0.5, 0.0001], [0, -1, 0]), perspective(60, 1, 0.05, 10), np.array([0, 0.5, 0]),
                 0.05, 10, 60, 1)
    return _sun([0.05, 1, 0.02]), cam


def _lum(res):
    lin = res.linear
    return float((lin[..., :3][lin[..., 3] > 0.99] @ LUMA).mean())


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_own_leaves_do_not_shadow_twice_but_a_neighbour_does(renderer, view, lod):
    lt, cam = view
    st = RenderSettings(96, 96, lod=lod, background=False, sun_mode="transfer")
    one = _proto([[0, 0, 0], [0, 1, 0]], ["shadowing"])             # receiver + its own occluder
    low, high = _proto([[0, 0, 0]], ["shadowing"]), _proto([[0, 1, 0]], ["shadowing"])
    own = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam, st)
    other = renderer.render(Scene([low, high], [np.eye(4)[None]] * 2), lt, cam, st)
    alone = renderer.render(Scene([low], [np.eye(4)[None]]), lt, cam, st)
    assert own.stats["shadow_pass"] and other.stats["shadow_pass"]
    assert abs(_lum(own) - _lum(alone)) < 0.02 * _lum(alone), (_lum(own), _lum(alone))
    assert _lum(other) < 0.3 * _lum(alone), (_lum(other), _lum(alone))


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_direct_sun_own_leaves_shadow_like_a_neighbours(renderer, view, lod):
    lt, cam = view
    st = RenderSettings(96, 96, lod=lod, background=False, sun_mode="direct")
    one = _proto([[0, 0, 0], [0, 1, 0]], ["shadowing"])
    low, high = _proto([[0, 0, 0]], ["shadowing"]), _proto([[0, 1, 0]], ["shadowing"])
    own = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam, st)
    other = renderer.render(Scene([low, high], [np.eye(4)[None]] * 2), lt, cam, st)
    alone = renderer.render(Scene([low], [np.eye(4)[None]]), lt, cam, st)
    assert _lum(own) < 0.3 * _lum(alone), (_lum(own), _lum(alone))
    assert abs(_lum(own) - _lum(other)) < 0.05 * _lum(alone), (_lum(own), _lum(other))


def test_two_instances_of_one_plant_shadow_each_other(renderer, view):
    # the same prototype twice, one instance 1 m above the other: the upper one is another plant
    lt, cam = view
    st = RenderSettings(96, 96, lod="billboards", background=False)
    low = _proto([[0, 0, 0]], ["shadowing"])
    up = np.eye(4)
    up[1, 3] = 1.0
    two = renderer.render(Scene([low], [np.stack([np.eye(4), up])]), lt, cam, st)
    alone = renderer.render(Scene([low], [np.eye(4)[None]]), lt, cam, st)
    assert _lum(two) < 0.3 * _lum(alone), (_lum(two), _lum(alone))


def test_own_leaves_cast_where_the_transfer_has_no_shadowing(renderer, view):
    lt, cam = view
    st = RenderSettings(96, 96, lod="original", background=False)
    one = _proto([[0, 0, 0], [0, 1, 0]], [])                         # transfer without shadowing
    alone = renderer.render(Scene([_proto([[0, 0, 0]], [])], [np.eye(4)[None]]), lt, cam, st)
    res = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam, st)
    assert _lum(res) < 0.3 * _lum(alone), (_lum(res), _lum(alone))


def test_billboards_with_a_sun_table_take_their_own_shadow_from_it(renderer, view):
    """With Atlas.sun_visibility the billboards leave their own plant out of the shadow map and
    read its shadow from the table (pipeline/bake/sun_table.py), traced against the original
    plant: under a sun at the zenith (a table direction) the low card lies in the high card's
    shadow as under a neighbour's, and a neighbour still casts through the shadow map."""
    _, cam = view
    lt = _sun([0, 1, 0])
    st = RenderSettings(96, 96, lod="billboards", background=False, sun_mode="direct")
    one = _proto([[0, 0, 0], [0, 1, 0]], ["shadowing"], sun_table=True)
    low, high = _proto([[0, 0, 0]], ["shadowing"], sun_table=True), _proto([[0, 1, 0]], ["shadowing"])
    own = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam, st)
    other = renderer.render(Scene([low, high], [np.eye(4)[None]] * 2), lt, cam, st)
    alone = renderer.render(Scene([low], [np.eye(4)[None]]), lt, cam, st)
    assert _lum(own) < 0.1 * _lum(alone), (_lum(own), _lum(alone))
    assert _lum(other) < 0.1 * _lum(alone), (_lum(other), _lum(alone))
    assert abs(_lum(own) - _lum(other)) < 0.05 * _lum(alone), (_lum(own), _lum(other))


def test_billboards_with_a_sun_table_leave_their_own_plant_out_of_the_shadow_map(renderer, view):
    """The same two-card plant with its table set to 1 (nothing of its own shadows it): lit as
    the low card alone, so the shadow map's own texels count as lit; a neighbour still casts."""
    _, cam = view
    lt = _sun([0, 1, 0])
    st = RenderSettings(96, 96, lod="billboards", background=False, sun_mode="direct")
    one = _proto([[0, 0, 0], [0, 1, 0]], ["shadowing"], table_value=1.0)
    low, high = _proto([[0, 0, 0]], ["shadowing"], table_value=1.0), _proto([[0, 1, 0]], ["shadowing"])
    own = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam, st)
    other = renderer.render(Scene([low, high], [np.eye(4)[None]] * 2), lt, cam, st)
    alone = renderer.render(Scene([low], [np.eye(4)[None]]), lt, cam, st)
    assert own.stats["shadow_pass"]
    assert abs(_lum(own) - _lum(alone)) < 0.02 * _lum(alone), (_lum(own), _lum(alone))
    assert _lum(other) < 0.1 * _lum(alone), (_lum(other), _lum(alone))
