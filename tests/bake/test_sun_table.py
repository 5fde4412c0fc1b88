"""The billboards' own sun shadow (pipeline/bake/sun_table.py): the direction table's read rule,
and the baked visibility against a closed form. A 2 x 2 m opaque card at y = 0 under an opaque
0.8 m square 0.25 m above its centre: toward direction d the square's shadow on the card is the
square shifted by -0.25 (d.x, d.z) / d.y, so the card's lit fraction is 1 - overlap / 4, exactly."""
import numpy as np
import pytest

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.bake.sun_table import grid_directions, read_table, table_weights
from pipeline.model import (SUN_TABLE_AZIMUTHS, SUN_TABLE_DIRECTIONS, SUN_TABLE_LOWEST, SUN_TABLE_RINGS,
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


def test_the_table_is_opt_in_and_needs_self_shadowing_in_the_transfer():
    plant, tr, cloud = card_and_cloud()
    assert bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=16)).atlases[0].sun_visibility is None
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


def test_the_correlation_is_one_for_one_ray_zero_for_independent_ones_minus_one_for_opposite_ones():
    """pair_sums + correlation on visibilities of known dependence: samples open or closed toward
    every direction at once (rho 1), open toward each direction by a coin of its own (rho 0), and
    two directions where one is open exactly when the other is closed (rho -1)."""
    from pipeline.bake.sun_table import correlation, pair_sums

    rng = np.random.default_rng(3)
    dirs = grid_directions()
    n, nd = 20000, len(dirs)
    t = np.full((n, nd), 0.5)
    same = np.repeat(rng.random((n, 1)) < 0.5, nd, 1).astype(float)
    rho = correlation(pair_sums(same, t, dirs))
    assert np.allclose(rho, 1.0, atol=0.02), rho
    rho = correlation(pair_sums((rng.random((n, nd)) < 0.5).astype(float), t, dirs))
    assert np.abs(rho).max() < 0.05, rho
    two = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # 90 degrees apart: bin 6 of 12
    a = (rng.random(n) < 0.5).astype(float)
    sums = pair_sums(np.stack([a, 1.0 - a], 1), np.full((n, 2), 0.5), two)
    rho = correlation(sums)
    assert np.isclose(rho[6], -1.0, atol=0.02), rho
    # bins without pairs interpolate between rho(0) = 1 and the bins that have them
    assert np.isclose(rho[0], 1.0 - (1.0 - rho[6]) * 7.5 / 97.5, atol=1e-5)


def test_the_seen_visibility_is_the_table_at_rho_zero_and_its_bounds_at_rho_one():
    from pipeline.bake.sun_table import MIN_VIEW_VISIBILITY, seen_visibility

    ts, tv = np.array([0.2, 0.5, 0.9, 0.0]), np.array([0.6, 0.5, 0.3, 0.4])
    assert np.allclose(seen_visibility(ts, tv, 0.0), ts)
    # rho = 1: E[V_v V_s] = min(T_v, T_s), so the camera's share lit is min(1, T_s / T_v)
    assert np.allclose(seen_visibility(ts, tv, 1.0), np.minimum(1.0, ts / tv))
    # rho = -1: E[V_v V_s] = max(0, T_v + T_s - 1)
    assert np.allclose(seen_visibility(ts, tv, -1.0), np.maximum(0.0, tv + ts - 1.0) / tv)
    # never lit stays unlit, and it rises with rho
    assert np.all(seen_visibility(0.0, tv, np.linspace(-1, 1, 5)[:, None]) == 0.0)
    r = seen_visibility(0.3, 0.5, np.linspace(-1, 1, 21))
    assert np.all(np.diff(r) >= 0) and r[0] < 0.3 < r[-1]
    # the camera's table is floored: no division by a block that no ray left
    assert np.isclose(seen_visibility(0.05, 0.0, 1.0), 0.05 / MIN_VIEW_VISIBILITY)


def test_the_bake_draws_the_correlation_with_the_table(baked, tmp_path):
    """The shaded card's correlation: 1 near 0 degrees (two rays a few degrees apart pass the
    square's edge together), within [-1, 1] everywhere, and written with the table."""
    from pipeline.bake.texture_io import read_atlas, write_atlas
    from pipeline.model import SUN_CORRELATION_BINS

    rho = baked.atlases[0].sun_correlation
    assert rho is not None and rho.shape == (SUN_CORRELATION_BINS,)
    assert np.all(np.abs(rho) <= 1.0) and rho[0] > 0.5, rho
    got = read_atlas(write_atlas(baked.atlases[0], tmp_path, "atlas0"))
    assert np.allclose(got.sun_correlation, rho)
