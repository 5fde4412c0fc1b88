"""The level-of-detail chain of an asset: coarser clouds baked by the real cluster and bake
stages from the same transfer, written as further ``lod`` variants, read back exactly, every
variant validating clean (UsdValidation). (tests/core/test_job.py bakes a whole job, the
``lod`` stage included, and validates it.)"""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.bake.lod_chain import DENSITY_EXPONENT, FAR_CARDS, bake_lod_chain, cloud_error, switch_ratios
from pipeline.bake.stage import BakeSettings, texel_density
from pipeline.cluster.stage import ClusterSettings
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.export.validate import validate_asset
from pipeline.export.usd_read import read_asset
from pipeline.model import EffectPlan
from renderer import lod
from renderer.synthetic import bush


@pytest.fixture(scope="module")
def chain_asset(tmp_path_factory):
    pl, tr, cl, bk = bush(60, seed=3)
    chain = bake_lod_chain(pl, tr, cl, ClusterSettings(), BakeSettings(target_texels=1 << 15))
    path = export_asset(pl, tr, cl, bk, EffectPlan(), ExportSettings(name="bush"),
                        tmp_path_factory.mktemp("chain") / "bush", lod_chain=chain)
    return path, chain, cl


def test_chain_levels_get_coarser(chain_asset):
    _, chain, cl = chain_asset
    counts = [len(cl.billboards)] + [len(c.billboards) for _, c, _ in chain]
    assert len(chain) >= 1 and all(a > b for a, b in zip(counts, counts[1:])), counts
    assert counts[-1] <= FAR_CARDS


def test_switch_ratios_closed_form():
    assert list(switch_ratios([0.01, 0.04, 0.2])) == pytest.approx([1.0, 0.25, 0.05])
    assert list(switch_ratios([0.0, 0.0, 0.0])) == [1.0, 0.25, 0.0625]  # unknown: a quarter each
    assert list(switch_ratios([0.1, 0.11])) == [1.0, 0.5]  # barely coarser: still half as far
    # the renderer switches where the bake's ratios say
    assert np.allclose(lod.switch_sizes([0.01, 0.04, 0.2], 150.0), 150.0 * switch_ratios([0.01, 0.04, 0.2]))


def test_chain_texel_density_follows_the_switch(chain_asset):
    """Level k is baked at the main cloud's texels per metre times its switch ratio **
    DENSITY_EXPONENT (0.5: between the same texels per pixel at its largest drawn size as the
    main cloud at its own, and the main cloud's density), capped at r times the main cloud's
    texels in all."""
    _, chain, cl = chain_asset
    pl = bush(60, seed=3)[0]
    main = texel_density(pl, cl, BakeSettings(target_texels=1 << 15))
    ratios = switch_ratios([cloud_error(cl)] + [cloud_error(c) for _, c, _ in chain])
    assert len(chain) == 2 and ratios[-1] <= 0.25 ** 2
    for (_, c, b), r in zip(chain, ratios[1:]):
        cap = main * np.sqrt(r * cl.card_area() / c.card_area())  # r times the main cloud's texels
        assert b.stats["texels_per_meter"] == pytest.approx(min(main * r ** DENSITY_EXPONENT, cap), rel=1e-9)
        assert b.stats["texels_per_meter"] ** 2 * c.card_area() <= r * main ** 2 * cl.card_area() * (1 + 1e-9)


def test_far_level_skipped_when_coarse_is_small_enough():
    """A bush whose coarse level has <= FAR_CARDS cards gets no far level (no count search);
    one whose coarse level has more gets it (test above: 60 cards -> 10 -> 8)."""
    pl, tr, cl, _ = bush(20, seed=3)
    chain = bake_lod_chain(pl, tr, cl, ClusterSettings(), BakeSettings(target_texels=1 << 12))
    assert [n for n, _, _ in chain] == ["coarse"] and len(chain[0][1].billboards) <= FAR_CARDS


def test_chain_round_trips_and_validates(chain_asset):
    path, chain, _ = chain_asset
    a = read_asset(path)
    assert [n for n, _, _ in a.lod_chain] == [n for n, _, _ in chain]
    for (_, c0, b0), (_, c1, b1) in zip(chain, a.lod_chain):
        assert len(c1.billboards) == len(c0.billboards)
        assert np.allclose([b.origin for b in c1.billboards], [b.origin for b in c0.billboards])
        assert [p.__dict__ for p in b1.placements] == [p.__dict__ for p in b0.placements]
        assert np.allclose(b1.atlases[0].color[0], b0.atlases[0].color[0], atol=1 / 255)
    assert validate_asset(path) == []
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("lod")
    assert {"billboards", "original", "coarse"} <= set(vset.GetVariantNames())
    for variant in vset.GetVariantNames():  # each variant shows exactly one group
        vset.SetVariantSelection(variant)
        geo = stage.GetDefaultPrim().GetChild("Geometry")
        active = sorted(c.GetName() for c in geo.GetChildren() if c.IsActive())
        assert active == [variant.capitalize()], (variant, active)
    m = json.loads((path.parent / "manifest.json").read_text())
    assert [l["name"] for l in m["lod_chain"]] == [n for n, _, _ in chain]
