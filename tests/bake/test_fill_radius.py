"""The transfer fill radius (pipeline.bake.stage, "Transfer fill radius"): texels farther than 4
from a covered one hold a constant, and the renderer never samples them.

Oracles: a brute-force square dilation for ``near_mask``; for the rule itself the renderer (real
GL) drawing the same bake with every texel filled, pixel for pixel, at four distances and two
view angles under a sun and sky, where a radius of 0 (bilinear taps beside the covered texels
read the constant) must change the image: the comparison can fail."""
import dataclasses

import numpy as np
import pytest

from pipeline.bake.mips import near_mask
from pipeline.bake.stage import TRANSFER_FILL_RADIUS, BakeSettings, bake_textures
from pipeline.errors import SettingsError
from renderer.camera import orbit_camera
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import daylight_lighting
from renderer.synthetic import card_cloud, card_plant, lobe_transfer
from tests.render.test_coverage import strand_texture


@pytest.mark.parametrize("radius", [0, 1, 3, 7])
def test_near_mask_is_a_square_dilation(radius):
    rng = np.random.default_rng(radius)
    known = rng.random((37, 53)) < 0.02
    known[0, 0] = known[-1, 20] = True  # at the borders too
    want = np.zeros_like(known)
    for y, x in zip(*np.nonzero(known)):
        want[max(0, y - radius):y + radius + 1, max(0, x - radius):x + radius + 1] = True
    assert np.array_equal(near_mask(known, radius), want)
    assert not near_mask(np.zeros((4, 5), bool), 3).any()


def test_fill_radius_is_validated():
    with pytest.raises(SettingsError, match="transfer_fill_radius"):
        BakeSettings(transfer_fill_radius=-1).validate()
    BakeSettings(transfer_fill_radius=None).validate()


@pytest.fixture(scope="module")
def strand_cards():
    """9 strand cards (most texels beside emptiness) with a transfer that varies per vertex and a
    bounce part, so that a constant read anywhere near a strand shows."""
    cs = [[(i - 1) * 1.1, (j - 1) * 1.1, 0.0] for i in range(3) for j in range(3)]
    rng = np.random.default_rng(5)
    plant = card_plant(cs, [[0.3, 0.0, 1.0]] * 9, [[0, 1, 0]] * 9, (1.0, 1.0), texture=strand_texture())
    tr = lobe_transfer(plant, 3, translucency=0.3, visibility=rng.uniform(0.2, 1.0, plant.n_vertices))
    bounce = rng.uniform(0.0, 0.05, tr.coeffs.shape[:3] + (4,)).astype(np.float32)
    tr = dataclasses.replace(tr, bounce=bounce)
    return plant, tr, card_cloud(plant)


def _images(renderer, plant, tr, cloud, radius):
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=40, transfer_fill_radius=radius))
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    light = daylight_lighting(time="09:30")
    out = []
    for el in (10.0, 60.0):
        for dist in (0.6, 1.5, 4.0, 10.0):
            cam = orbit_camera(sc.bounds(), 30.0, el, dist * 1.05, 40, 1.0)
            res = renderer.render(sc, light, cam, RenderSettings(256, 256, lod="billboards", background=False))
            out.append(res.linear.copy())
    return baked, out


def test_the_renderer_never_samples_beyond_the_fill_radius(renderer, strand_cards):
    plant, tr, cloud = strand_cards
    full_bk, full = _images(renderer, plant, tr, cloud, None)
    cut_bk, cut = _images(renderer, plant, tr, cloud, TRANSFER_FILL_RADIUS)
    # the rule changed the atlases (most texels of a strand atlas are far from a strand) ...
    sh_full, sh_cut = full_bk.atlases[0].sh[0][0], cut_bk.atlases[0].sh[0][0]
    changed = np.any(sh_full != sh_cut, axis=2).mean()
    assert changed > 0.3, changed
    assert all(np.array_equal(a, b) for a, b in zip(full_bk.atlases[0].color, cut_bk.atlases[0].color))
    # ... and not one pixel
    for i, (a, b) in enumerate(zip(full, cut)):
        assert a[..., 3].sum() > 5, i  # the cards are in view
        assert np.array_equal(a, b), (i, float(np.abs(a - b).max()))
    # a radius of 0 is seen: the comparison above can fail
    _, zero = _images(renderer, plant, tr, cloud, 0)
    assert any(not np.array_equal(a, b) for a, b in zip(full, zero))
