"""Faces without a back side in the leaf model (pipeline/leaf_model.py: bark, one-sided opaque
leaves) are drawn black from behind, as the path tracer draws them, whatever the transfer's side
count; a double-sided leaf's back is lit."""
from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import orbit_camera
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import bake_cards, card_cloud, card_plant, leaf_texture, lobe_transfer


def _proto(double_sided: bool, sides: int):
    plant = card_plant([[0, 0, 0]], [[0, 0, 1]], [[0, 1, 0]], (1.0, 1.0), double_sided=double_sided,
                       texture=leaf_texture(32, (255, 255, 255), "square"))
    tr = lobe_transfer(plant, 3, 0.0, 1.0, 3, sides=sides)
    cloud = card_cloud(plant)
    return prototype_from_artifacts(plant, tr, cloud, bake_cards(plant, tr, cloud, 32))


@pytest.mark.parametrize("sides", [1, 2])
@pytest.mark.parametrize("double_sided", [True, False])
def test_a_one_sided_opaque_leaf_is_black_from_behind(renderer, double_sided, sides):
    sc = single_asset_scene(_proto(double_sided, sides))
    L = 1.3
    seen = {}
    for az in (0, 180):  # front (+z), back
        cam = orbit_camera(sc.bounds(), az, 10, 1.6, 40, 1.0)
        res = renderer.render(sc, constant_lighting(L), cam, RenderSettings(64, 64, lod="original", background=False))
        covered = res.linear[..., 3] > 0.999
        assert covered.sum() > 100  # the back is covered either way: black, not a hole
        seen[az] = float(res.linear[..., :3][covered].mean())
    assert seen[0] == pytest.approx(L, rel=0.02)
    if double_sided:
        # lit from behind: its own back transfer (sides 2) or its front's (one-sided transfer)
        assert seen[180] > 0.3 * L
    else:
        assert seen[180] == 0.0
