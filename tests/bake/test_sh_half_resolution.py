"""SH atlases at half the colour resolution (the bake job's default, BakeSettings.sh_scale=2):
the chain is the colour's from level 1 on, survives the file round trip, and renders the same
image as full resolution wherever the colour is sampled at level >= 1 (distant plants)."""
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
    return read_asset(half.usda_path), read_asset(full.usda_path)


def test_half_resolution_chain_follows_the_colour_from_level_one(assets):
    half, full = assets
    for a_half, a_full in zip(half.baked.atlases, full.baked.atlases):
        assert len(a_full.sh[0]) == len(a_full.color)
        assert len(a_half.sh[0]) == len(a_half.color) - 1
        for lev, sh in enumerate(a_half.sh[0]):
            assert sh.shape[:2] == a_half.color[lev + 1].shape[:2]
            assert np.all(np.isfinite(sh))
            # the same data as the full chain's level lev+1 (half precision on disk)
            np.testing.assert_allclose(sh, a_full.sh[0][lev + 1], rtol=2e-3, atol=2e-3)


def test_distant_render_is_unchanged(assets):
    import subprocess
    import sys

    half, full = assets
    imgs = []
    for a in (half, full):
        out = a.path.parent.parent / "far.exr"
        r = subprocess.run([sys.executable, "-m", "pipeline.cli", "render", str(a.path), "-o",
                            str(out.with_suffix(".png")), "--linear", str(out), "--size", "48x48",
                            "--camera", "orbit:30,10,3.0"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        import OpenImageIO as oiio

        imgs.append(oiio.ImageBuf(str(out)).get_pixels(oiio.FLOAT))
    lum = [i[..., :3].mean() for i in imgs]
    assert abs(lum[0] - lum[1]) <= 0.02 * max(lum[1], 1e-6)
