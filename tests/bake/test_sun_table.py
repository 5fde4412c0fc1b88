"""The billboards' own sun shadow (pipeline/bake/sun_table.py): the direction table's read rule,
and the baked visibility against a closed form. A 2 x 2 m opaque card at y = 0 under an opaque
0.8 m square 0.25 m above its centre: toward direction d the square's shadow on the card is the
square shifted by -0.25 (d.x, d.z) / d.y, so the card's lit fraction is 1 - overlap / 4, exactly."""
import numpy as np
import pytest

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.bake.sun_table import grid_directions, read_table, table_weights
from pipeline.model import (SUN_TABLE_AZIMUTHS, SUN_TABLE_DIRECTIONS, SUN_TABLE_LOWEST, SUN_TABLE_QUANTUM, SUN_TABLE_RINGS,
                            Billboard, BillboardCloud, Material, Plant)
from renderer.synthetic import leaf_texture, lobe_transfer

HALF_CARD, HALF_SQUARE, HEIGHT = 1.0, 0.4, 0.25


def test_the_table_reads_its_own_directions_and_interpolates_between_them():
    d = grid_directions()
    assert d.shape == (SUN_TABLE_DIRECTIONS, 3) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    el = np.degrees(np.arcsin(d[:, 1]))
    assert np.isclose(el.min(), SUN_TABLE_LOWEST) and np.isclose(el.max(), 90.0)
    assert len(np.unique(np.round(el, 6))) == SUN_TABLE_RINGS + 1
    idx, w = table_weights(d)
    assert np.allclose(w.sum(1), 1.0)
    assert np.array_equal(idx[np.arange(len(d)), np.argmax(w, 1)], np.arange(len(d)))
    assert np.allclose(w.max(1), 1.0)
    # between directions: a convex mix of the 4 around it, continuous across the azimuth's wrap
    # and into the zenith
    rng = np.random.default_rng(1)
    table = rng.random(SUN_TABLE_DIRECTIONS)
    for az in (0.0, 359.999, 0.001):
        for e in (5.0, 20.0, 80.0, 89.999):
            v = [np.cos(np.radians(e)) * np.cos(np.radians(az)), np.sin(np.radians(e)),
                 np.cos(np.radians(e)) * np.sin(np.radians(az))]
            x = float(read_table(table, v))
            assert table.min() <= x <= table.max()
    wrap = [read_table(table, [np.cos(np.radians(a)), 0.5, np.sin(np.radians(a))]) for a in (-1e-4, 1e-4)]
    assert abs(wrap[0] - wrap[1]) < 1e-3
    assert abs(read_table(table, [1e-6, 1.0, 0.0]) - table[-1]) < 1e-4
    # below the lowest ring it reads the lowest ring
    assert np.isclose(read_table(table, [1.0, 0.0, 0.0]), table[0])
    assert SUN_TABLE_DIRECTIONS == SUN_TABLE_RINGS * SUN_TABLE_AZIMUTHS + 1


def shaded_card() -> Plant:
    p = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1],
                  [-.4, .25, -.4], [.4, .25, -.4], [.4, .25, .4], [-.4, .25, .4]], float)
    # the card's two triangles wound to face +Y (u along +X, v along -Z), the square both ways
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [4, 6, 5], [4, 7, 6]], np.int32)
    f[:2] = f[:2, ::-1]
    uv = np.zeros((6, 3, 2), np.float32)
    uv[0] = [[0, 1], [1, 1], [1, 0]]
    uv[1] = [[0, 1], [0, 0], [1, 0]]
    leaf = Material("leaf", texture=leaf_texture(16, (200, 200, 200), "square"), alpha_mode="MASK",
                    role="leaf", double_sided=True)
    plant = Plant("card", p, f, uv, np.array([0, 0, 1, 1, 1, 1], np.int32), [leaf, Material("bark")])
    plant.leaf_id = np.array([0, 0, -1, -1, -1, -1], np.int32)
    return plant


def lit_fraction(d: np.ndarray) -> float:
    sx, sz = -HEIGHT * d[0] / d[1], -HEIGHT * d[2] / d[1]
    ox = max(0.0, min(HALF_CARD, sx + HALF_SQUARE) - max(-HALF_CARD, sx - HALF_SQUARE))
    oz = max(0.0, min(HALF_CARD, sz + HALF_SQUARE) - max(-HALF_CARD, sz - HALF_SQUARE))
    return 1.0 - ox * oz / (2 * HALF_CARD) ** 2


def card_and_cloud():
    """The shaded card with a self-shadowing transfer, and a cloud of one billboard carrying the
    card (the square kept as bark)."""
    plant = shaded_card()
    tr = lobe_transfer(plant, 3)
    tr.effects = ["shadowing"]
    n = np.array([0.0, 1.0, 0.0])
    bb = Billboard(n, 0.0, np.array([-1.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0]),
                   np.array([2.0, 2.0]), np.array([0, 1], np.int32), 0.0, 1.0)
    return plant, tr, BillboardCloud([bb], np.array([2, 3, 4, 5], np.int32), None, 0.0, {"billboards": 1})


@pytest.fixture(scope="module")
def baked():
    plant, tr, cloud = card_and_cloud()
    return bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True))


def test_the_baked_own_shadow_is_the_closed_form(baked):
    atlas = baked.atlases[0]
    assert atlas.sun_visibility is not None and len(atlas.sun_visibility) == len(atlas.sh)
    pl = baked.placements[0]
    for side, chain in enumerate(atlas.sun_visibility):
        lev = len(atlas.color) - len(chain)
        f = 2 ** lev
        x0, y0, x1, y1 = pl.x // f, pl.y // f, (pl.x + pl.w) // f, (pl.y + pl.h) // f
        got = chain[0][y0:y1, x0:x1].reshape(-1, SUN_TABLE_DIRECTIONS).mean(0)
        want = np.array([lit_fraction(d) for d in grid_directions()])
        # the zenith and the high ring lie in the square's full shadow (lit fraction 0.84), the
        # low ring's shadow falls partly off the card
        assert want.min() < 0.9 and want.max() == 1.0
        assert np.abs(got - want).max() < 0.03, (side, np.round(got, 3), np.round(want, 3))


def test_the_table_is_the_colours_level_3_with_8_rays_a_block(baked):
    """At the defaults (sh_scale 2: SH from the colour's level 1, bounce from 2) the table is one
    level coarser than the bounce chain, 8 x 8 colour texels a value, each from RAYS_PER_DIRECTION
    rays: a value is a multiple of 1 / 8 wherever a block is covered."""
    from pipeline.bake.sun_table import RAYS_PER_DIRECTION

    atlas = baked.atlases[0]
    assert len(atlas.color) - len(atlas.sun_visibility[0]) == 3 == len(atlas.color) - len(atlas.bounce[0]) + 1
    pl = baked.placements[0]
    inner = atlas.sun_visibility[0][0][pl.y // 8 + 1:(pl.y + pl.h) // 8 - 1, pl.x // 8 + 1:(pl.x + pl.w) // 8 - 1]
    assert inner.size and np.allclose(inner * RAYS_PER_DIRECTION, np.round(inner * RAYS_PER_DIRECTION), atol=2e-3)


def test_the_table_can_be_left_out_and_needs_self_shadowing_in_the_transfer():
    """A flat card: the default ("auto") traces its table, "never" leaves it out, and without
    self-shadowing in the transfer there is none even when asked for (the auto rule against the
    relief: tests/render/test_relief.py)."""
    plant, tr, cloud = card_and_cloud()
    assert bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=16)).atlases[0].sun_visibility is not None
    assert bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=16, sun_table="never")).atlases[0].sun_visibility is None
    tr.effects = []
    assert bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=16, sun_table=True)).atlases[0].sun_visibility is None


def test_bakes_sharing_a_reuse_dict_build_the_table_rays_once(baked):
    """The level-of-detail chain's bakes of one plant share the sun table's ray backend
    (bake_textures ``reuse``): built by the first, used as is by the next, the same table."""
    plant, tr, cloud = card_and_cloud()
    reuse: dict = {}
    first = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True), reuse=reuse)
    rays = reuse["sun_table_rays"]
    second = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True), reuse=reuse)
    assert reuse["sun_table_rays"] is rays
    for a, b, c in zip(first.atlases[0].sun_visibility[0], second.atlases[0].sun_visibility[0],
                       baked.atlases[0].sun_visibility[0]):
        assert np.array_equal(a, b) and np.array_equal(a, c)


def test_a_finer_table_draws_the_shadow_edge_the_coarse_one_blurs():
    """``sun_table_scale`` sets the table's texel in colour texels: at 4 it is the colour's level
    2, each value from rays_per_block(4) = 2 rays (multiples of 1/2), and toward the zenith the
    blocks wholly under the square (0.6-1.4 m of the 2 m card) read 0 and those wholly outside
    read 1. At 16 (64 colour texels across the card, 4 blocks) no block lies wholly under the
    square: the coarse table cannot hold the shadow's edge, only its mean. Both keep the card's
    mean lit fraction (the closed form)."""
    from pipeline.bake.sun_table import rays_per_block
    from pipeline.errors import SettingsError

    plant, tr, cloud = card_and_cloud()
    zen = SUN_TABLE_DIRECTIONS - 1
    want = lit_fraction(grid_directions()[zen])
    got = {}
    for scale in (4, 16):
        res = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True,
                                                           sun_table_scale=scale))
        atlas, pl = res.atlases[0], res.placements[0]
        chain = atlas.sun_visibility[0]
        assert len(atlas.color) - len(chain) == int(np.log2(scale))
        # every level rounded to 1 / SUN_TABLE_QUANTUM, as its files store it
        for lv in chain:
            assert np.array_equal(lv * SUN_TABLE_QUANTUM, np.round(lv * SUN_TABLE_QUANTUM))
        x0, y0, x1, y1 = pl.x // scale, pl.y // scale, (pl.x + pl.w) // scale, (pl.y + pl.h) // scale
        block = chain[0][y0:y1, x0:x1, zen]
        assert abs(block.mean() - want) < 0.05, (scale, block.mean(), want)
        got[scale] = block
    r = rays_per_block(4)
    assert r == 2 and np.allclose(got[4] * r, np.round(got[4] * r), atol=2e-3)
    assert got[4].min() == 0.0 and got[4].max() == 1.0
    assert got[16].min() > 0.0
    with pytest.raises(SettingsError, match="sun_table_scale"):
        BakeSettings(sun_table_scale=3).validate()
