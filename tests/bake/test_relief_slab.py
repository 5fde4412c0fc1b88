"""The relief's slab, measured before the bake (pipeline.bake.stage.relief_slab): the same figure
``relief.slab_texels`` reads from the finished atlases, so that "auto" decides the relief (and
with it the sun table) up front without changing what it decides."""
import numpy as np
import pytest

from pipeline.bake.relief import MIN_SLAB_TEXELS, flat_for_sure, slab_texels
from pipeline.bake.stage import BakeSettings, bake_textures, billboard_grids, relief_slab
from pipeline.cleanup import cleanup_plant
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.examples.generate import generate_plant
from asset_artifacts import make_transfer


@pytest.fixture(scope="module")
def grass():
    plant = cleanup_plant(generate_plant("grass", seed=3, size=1200))
    tr = make_transfer(plant, bands=2)
    return plant, tr, cluster_plant(plant, ClusterSettings())


@pytest.mark.parametrize("preserve_area", [False, True])
def test_the_slab_up_front_is_the_slab_of_the_baked_relief(grass, preserve_area):
    plant, tr, cloud = grass
    s = BakeSettings(texels_per_meter=96, relief="always", preserve_area=preserve_area, sun_table="never")
    baked = bake_textures(plant, tr, cloud, s)
    tpm, _, _, grids = billboard_grids(plant, cloud, s)
    after = slab_texels(baked.placements, baked.atlases, tpm)  # read from the finished atlases
    before = relief_slab(plant, cloud, grids, tpm, s)
    assert after > 1.0  # the grass's blades do stand off their planes
    assert before == pytest.approx(after, rel=1e-6)
    assert baked.stats["relief_slab_texels"] == pytest.approx(after, abs=0.006)  # rounded to 0.01


def test_auto_builds_only_the_layers_it_keeps(grass):
    """A density that puts the slab above the threshold and one below it: "auto" keeps the
    relief and leaves out the sun table, or the reverse, and reports the up-front slab."""
    plant, tr, cloud = grass
    seen = set()
    for tpm in (48, 400):
        s = BakeSettings(texels_per_meter=tpm)
        b = bake_textures(plant, tr, cloud, s)
        slab = b.stats["relief_slab_texels"]
        thick = slab >= MIN_SLAB_TEXELS
        seen.add(thick)
        assert b.stats["relief"] is thick and (b.atlases[0].relief is not None) is thick
        assert b.stats["sun_table"] is (not thick) and (b.atlases[0].sun_visibility is None) is thick
        assert "relief_slab" in b.stats["seconds"]
        # the corners' bound decides the thin case without a pass, and never against the pass
        assert b.stats["relief_decided_by"] == ("bound" if flat_for_sure(plant, cloud, tpm) else "pass")
        if flat_for_sure(plant, cloud, tpm):
            assert not thick
        forced = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=tpm, relief="always", sun_table="never"))
        assert forced.stats["relief_slab_texels"] == pytest.approx(slab, abs=0.011)
        if thick:  # the layers both bakes keep are the same texels
            assert np.array_equal(b.atlases[0].relief[0], forced.atlases[0].relief[0])
    assert seen == {True, False}


def test_the_corners_bound_is_never_below_the_slab(grass):
    """Every billboard's span is at most its faces' corner height range, so the bound can only
    call a cloud flat that is: over a sweep of densities, wherever it says flat the measured
    slab is under the threshold, and it does say so for the thinnest ones."""
    plant, _, cloud = grass
    said = []
    for tpm in (16, 48, 96, 160, 200, 260, 400):
        s = BakeSettings(texels_per_meter=tpm)
        _, _, _, grids = billboard_grids(plant, cloud, s)
        flat = flat_for_sure(plant, cloud, tpm)
        said.append(flat)
        if flat:
            assert relief_slab(plant, cloud, grids, tpm, s) < MIN_SLAB_TEXELS
    assert said[0] and not said[-1]
