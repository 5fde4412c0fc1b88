"""The sun table's gain per angle (pipeline/bake/sun_gain.py). Where the billboards are the
plant's own cards (the flattened cloud is the plant), they show what the plant shows, and the
gain is 1 up to the table's ray noise and its blocks; the read rule matches the shader's."""
import numpy as np

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.bake.sun_gain import bin_centres, finish, first_hits, flattened, gain_at
from pipeline.model import SUN_GAIN_BINS
from pipeline.transfer.stage import TransferSettings, make_backend, prepare_scene
from renderer.synthetic import card_cloud, card_plant
from tests.bake.test_sun_table import card_and_cloud


def test_cards_on_their_own_billboards_flatten_onto_themselves_and_are_hit_where_they_face():
    plant = card_plant([[0, 0, 0], [0, 0, -1.0]], [[0, 0, 1], [0, 0, 1]], [[0, 1, 0], [0, 1, 0]], (1.0, 1.0))
    flat, owner = flattened(plant, card_cloud(plant))
    assert np.allclose(flat.positions[flat.faces], plant.positions[plant.faces], atol=1e-12)
    assert (owner == np.repeat([0, 1], 2)).all()
    scene = prepare_scene(plant, TransferSettings())
    p, f = first_hits(plant, scene, make_backend(scene, TransferSettings()), np.array([0.0, 0.0, 1.0]), 64)
    # from +Z the front card hides the one behind it: every hit is on it, inside its square
    assert len(f) > 200 and np.all(f < 2) and np.allclose(p[:, 2], 0.0, atol=1e-5)
    assert np.all(np.abs(p[:, :2]) <= 0.5 + 1e-6)


def test_the_gain_reads_between_bin_centres_and_fills_empty_bins():
    g = np.arange(SUN_GAIN_BINS, dtype=float) + 1.0
    c = bin_centres()
    assert np.allclose(gain_at(g, c), g)
    assert np.isclose(gain_at(g, 0.5 * (c[2] + c[3])), 0.5 * (g[2] + g[3]))
    assert gain_at(g, 0.0) == g[0] and gain_at(g, 180.0) == g[-1]
    orig, table = np.zeros(SUN_GAIN_BINS), np.zeros(SUN_GAIN_BINS)
    assert np.all(finish(orig, table) == 1.0)
    orig[[1, 5]], table[[1, 5]] = [2.0, 3.0], [1.0, 1.0]
    got = finish(orig, table)
    assert np.isclose(got[1], 2.0) and np.isclose(got[5], 3.0) and np.isclose(got[3], 2.5)
    assert got[0] == 2.0 and got[-1] == 3.0


def test_billboards_that_are_the_plant_get_a_gain_of_one():
    """The card under the square (tests/bake/test_sun_table.py): its one billboard is the card's
    own plane, so from every camera the billboards show the plant's own hits, and the plant's
    lit fraction there over the table's is 1 in every bin, to the table's ray noise and blocks.
    A table read with its rows or sides swapped would miss the square's shadow and fail."""
    plant, tr, cloud = card_and_cloud()
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True))
    gain = baked.atlases[0].sun_gain
    assert gain is not None and gain.shape == (SUN_GAIN_BINS,)
    assert np.all(np.abs(gain - 1.0) < 0.06), np.round(gain, 3)


def test_the_gain_is_written_with_the_table_and_read_back(tmp_path):
    from pipeline.bake.texture_io import read_atlas, write_atlas

    plant, tr, cloud = card_and_cloud()
    atlas = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=16, sun_table=True)).atlases[0]
    got = read_atlas(write_atlas(atlas, tmp_path, "atlas0"))
    assert got.sun_gain is not None and np.allclose(got.sun_gain, atlas.sun_gain)
    # without a table there is no gain
    assert bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=16, sun_table="never")).atlases[0].sun_gain is None


def test_a_plants_bakes_sharing_a_reuse_dict_trace_its_own_side_once():
    """The level-of-detail chain's bakes of one plant keep the plant's own seen lit fractions
    (sun_gain.seen_lit: they do not depend on the cloud) in the shared reuse dict: built by the
    first bake, used as is by the next, the same gain."""
    plant, tr, cloud = card_and_cloud()
    reuse: dict = {}
    first = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True), reuse=reuse)
    own = reuse["sun_gain_seen_lit"]
    second = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True), reuse=reuse)
    assert reuse["sun_gain_seen_lit"] is own
    assert np.array_equal(first.atlases[0].sun_gain, second.atlases[0].sun_gain)
    alone = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32, sun_table=True))
    assert np.array_equal(first.atlases[0].sun_gain, alone.atlases[0].sun_gain)
