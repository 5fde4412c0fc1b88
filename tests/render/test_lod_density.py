"""The coarser levels' texel density (pipeline.bake.lod_chain: the main cloud's density times
the level's switch ratio ** DENSITY_EXPONENT) loses nothing where ``--lod auto`` draws them: a
bush's coarse level baked at that density and at the main cloud's own (twice as many texels per
metre, 4x the texels; the earlier rule, a quarter of the main texel budget, gives this bush
nearly the main density too), both rendered by the real renderer at the projected sizes that select it, keeps its
coverage and is no further from the original mesh (FLIP) than the denser bake."""
from __future__ import annotations


import numpy as np
import pytest

from pipeline.bake.lod_chain import bake_lod_chain, cloud_error, level_bake_settings, switch_ratios
from pipeline.bake.stage import BakeSettings, bake_textures, texel_density
from pipeline.cluster.stage import ClusterSettings
from renderer import lod
from renderer.camera import Camera, look_at, perspective
from renderer.compare import flip
from renderer.render import RenderSettings, Renderer
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import daylight_lighting
from renderer.synthetic import bush

TEXELS = 1 << 16


@pytest.fixture(scope="module")
def levels():
    pl, tr, cl, bk = bush(60, seed=0)
    bs = BakeSettings(target_texels=TEXELS)
    bk = bake_textures(pl, tr, cl, bs)
    (name, coarse, new), *_ = bake_lod_chain(pl, tr, cl, ClusterSettings(), bs)
    old = bake_textures(pl, tr, coarse, level_bake_settings(bs, texel_density(pl, cl, bs)))
    protos = {k: prototype_from_artifacts(pl, tr, cl, bk, name=k, coarse=[(coarse, b)])
              for k, b in (("new", new), ("old", old))}
    ratio = float(switch_ratios([cloud_error(cl), cloud_error(coarse)])[-1])
    return protos, ratio, new, old


def _view(proto, size_px, h, az):
    d = proto.radius * h / (size_px * np.tan(np.radians(20)))
    a = np.radians(az)
    eye = proto.centre + d * np.array([np.sin(a), 0.2, np.cos(a)])
    return Camera(look_at(eye, proto.centre), perspective(40.0, 1.0, 0.05, 5 * d), eye, 0.05, 5 * d, 40.0, 1.0)


def test_coarse_level_is_sparser(levels):
    _, _, new, old = levels
    assert new.stats["texels_per_meter"] == pytest.approx(0.5 * old.stats["texels_per_meter"])
    assert new.stats["content_texels"] < 0.3 * old.stats["content_texels"]


@pytest.mark.parametrize("below", [1.0, 2.0, 4.0])  # 8x: ~12 covered pixels in all, too few
def test_coarse_level_unchanged_where_auto_draws_it(levels, below):
    """At the largest size where the coarse level is drawn alone (its switch size over the band
    and the jitter) and at 2x / 4x further, over 8 azimuths: coverage (summed over the
    views: a plant 10 px across covers ~25 pixels) no further from the original mesh's than the
    denser bake's by more than 3 %, and mean FLIP
    against the original mesh no worse than the denser bake's by more than 0.005 (the two
    bakes differ by 0.004-0.007 FLIP: docs/benchmarks.md)."""
    protos, ratio, _, _ = levels
    size = lod.DEFAULT_PIXELS * ratio / (1 + lod.BAND) / np.exp(lod.JITTER) / below
    h = max(48, int(round(2.2 * size)))
    lt = daylight_lighting(time="10:00")
    r = Renderer()
    cov = {"orig": 0.0, "old": 0.0, "new": 0.0}
    flips = {"old": [], "new": []}
    try:
        for az in np.arange(0.0, 360.0, 45.0):
            res = {}
            for key, mode in (("orig", "original"), ("old", "auto"), ("new", "auto")):
                p = protos["old" if key == "orig" else key]
                # every sample drawn at the MSAA rate (msaa_pixels 0): at ~7 px the one-sample
                # split's per-pixel noise (+-4 of these ~50 pixels) would hide a 3 % bake difference
                st = RenderSettings(h, h, lod=mode, background=False, sun_disk=False, msaa_pixels=0)
                res[key] = r.render(single_asset_scene(p), lt, _view(p, size, h, az), st)
                if mode == "auto":
                    assert r._protos[id(p)].lod_held is not None
            lam = lod.level_coordinate(r._protos[id(protos["new"])].lod_held,
                                       lod.switch_sizes(protos["new"].level_errors, lod.DEFAULT_PIXELS))
            assert lam[0] == 2, lam  # the coarse level alone
            for k, v in res.items():
                cov[k] += float(v.linear[..., 3].sum())
            img = {k: v.image[..., :3].astype(np.float32) / 255 for k, v in res.items()}
            for k in flips:
                flips[k].append(flip(img["orig"], img[k])[1])
    finally:
        r.release()
    f_old, f_new = float(np.mean(flips["old"])), float(np.mean(flips["new"]))
    print(below, size, cov, f_old, f_new)
    # coverage against the original mesh's: no further off than the denser bake's, within 3 %
    assert abs(cov["new"] / cov["orig"] - 1) <= abs(cov["old"] / cov["orig"] - 1) + 0.03, cov
    assert f_new <= f_old + 0.005, (f_old, f_new)
