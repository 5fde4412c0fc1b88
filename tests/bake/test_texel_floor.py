"""The billboards' texel density: 2**20 texels over the cloud's cards, floored at a number of
texels across the plant's diameter (BakeSettings.min_texels_per_diameter) so that a finer cloud
(more, overlapping cards) does not spread its texels below what thin strands need."""
from __future__ import annotations

import dataclasses
import math

import pytest

from pipeline.bake.stage import BakeSettings, bake_textures, texel_density
from pipeline.errors import SettingsError
from renderer.synthetic import bush


@pytest.fixture(scope="module")
def small_bush():
    return bush(30, seed=5)


def test_floor_binds_only_below_it(small_bush):
    pl, _, cl, _ = small_bush
    diam = pl.bounding_sphere_diameter()
    area = sum(float(b.size[0]) * float(b.size[1]) for b in cl.billboards)
    budget = 1 << 12
    plain = texel_density(pl, cl, BakeSettings(target_texels=budget))
    assert plain == pytest.approx(math.sqrt(budget / area), rel=1e-12)
    # a floor above the budget's density wins, exactly floor / diameter
    high = 4.0 * plain * diam
    assert texel_density(pl, cl, BakeSettings(target_texels=budget, min_texels_per_diameter=high)) == \
        pytest.approx(high / diam, rel=1e-12)
    # one below it changes nothing
    assert texel_density(pl, cl, BakeSettings(target_texels=budget, min_texels_per_diameter=0.25 * plain * diam)) == plain
    # explicit densities are not floored
    assert texel_density(pl, cl, BakeSettings(texels_per_meter=1.0, min_texels_per_diameter=high)) == 1.0


def test_the_floor_reaches_the_baked_atlas(small_bush):
    pl, tr, cl, _ = small_bush
    base = BakeSettings(target_texels=1 << 12, mip_levels=3)
    plain = bake_textures(pl, tr, cl, base)
    floor = 2.0 * plain.texels_per_meter * pl.bounding_sphere_diameter()
    floored = bake_textures(pl, tr, cl, dataclasses.replace(base, min_texels_per_diameter=floor))
    assert floored.texels_per_meter == pytest.approx(2.0 * plain.texels_per_meter, rel=1e-9)
    texels = lambda b: sum(p.w * p.h for p in b.placements)  # noqa: E731
    assert texels(floored) > 3.0 * texels(plain)  # twice the density: about four times the texels


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_floor_is_a_settings_error(bad):
    with pytest.raises(SettingsError, match="min_texels_per_diameter"):
        BakeSettings(min_texels_per_diameter=bad).validate()
