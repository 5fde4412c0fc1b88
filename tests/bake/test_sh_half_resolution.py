"""Lighting atlases at half or a quarter of the colour resolution (BakeSettings.sh_scale 2, the
stage's default, and 4, the default preset's): the chain is the colour's from level 1 (2) on,
survives the file round trip, and renders the same image as full resolution wherever the colour is
sampled at those levels (distant plants)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.job import bake_asset
from pipeline.export.usd_read import read_asset

TINY = {"quality": "draft", "force": {"samples": 32, "bounces": 0},
        "bake": {"target_texels": 65536, "mip_levels": 3}}


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    from pipeline.examples.generate import write_example

    d = tmp_path_factory.mktemp("half")
    src = write_example("grass", d / "tuft.glb", seed=3, size=800)
    half = bake_asset(src, d / "half", TINY)
    full = bake_asset(src, d / "full", {**TINY, "bake": {**TINY["bake"], "sh_scale": 1}})
    quarter = bake_asset(src, d / "quarter", {**TINY, "bake": {**TINY["bake"], "sh_scale": 4}})
    return read_asset(half.usda_path), read_asset(full.usda_path), read_asset(quarter.usda_path)


@pytest.mark.parametrize("which, drop", [(0, 1), (2, 2)])
def test_lighting_chain_follows_the_colour_from_its_level(assets, which, drop):
    full = assets[1]
    for a_low, a_full in zip(assets[which].baked.atlases, full.baked.atlases):
        assert len(a_full.sh[0]) == len(a_full.color)
        assert len(a_low.sh[0]) == len(a_low.color) - drop
        for lev, sh in enumerate(a_low.sh[0]):
            assert sh.shape[:2] == a_low.color[lev + drop].shape[:2]
            assert np.all(np.isfinite(sh))
            # on covered texels the same data as the full chain's level lev+drop (half precision
            # on disk); the empty ones are a push-pull fill from the chain's own first level, so
            # within the range of the covered values (a convex combination of them)
            covered = a_low.color[lev + drop][..., 3] > 0
            np.testing.assert_allclose(sh[covered], a_full.sh[0][lev + drop][covered], rtol=2e-3, atol=2e-3)
            if covered.any() and not covered.all():
                lo, hi = sh[covered].min(0), sh[covered].max(0)
                assert np.all(sh[~covered] >= lo - 2e-3) and np.all(sh[~covered] <= hi + 2e-3)
        # the sun and bounce chains follow the SH's (the bounce from one level further)
        for side in range(len(a_low.sh)):
            assert [x.shape[:2] for x in a_low.sun[side]] == [x.shape[:2] for x in a_low.sh[side]]
            assert a_low.bounce[side][0].shape[:2] == a_low.sh[side][min(1, len(a_low.sh[side]) - 1)].shape[:2]


def test_a_lighting_chain_that_does_not_follow_the_colour_is_refused(assets, tmp_path):
    """Three levels dropped is no sh_scale: the reader names the file."""
    from pipeline.bake.texture_io import read_atlas, write_atlas
    from pipeline.errors import InputError
    from pipeline.model import Atlas

    a = assets[2].baked.atlases[0]
    bad = Atlas(color=a.color, sh=[side[1:] for side in a.sh], coverage_threshold=a.coverage_threshold)
    paths = write_atlas(bad, tmp_path, "bad")
    with pytest.raises(InputError, match="sh_front levels do not match"):
        read_atlas(paths)


def test_distant_render_is_unchanged(assets):
    import subprocess
    import sys

    imgs = []
    for a in assets:
        out = a.path.parent.parent / "far.exr"
        r = subprocess.run([sys.executable, "-m", "pipeline.cli", "render", str(a.path), "-o",
                            str(out.with_suffix(".png")), "--linear", str(out), "--size", "48x48",
                            "--camera", "orbit:30,10,3.0"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        import OpenImageIO as oiio

        imgs.append(oiio.ImageBuf(str(out)).get_pixels(oiio.FLOAT))
    lum = [i[..., :3].mean() for i in imgs]
    assert abs(lum[0] - lum[1]) <= 0.02 * max(lum[1], 1e-6)
    assert abs(lum[2] - lum[1]) <= 0.02 * max(lum[1], 1e-6)
