"""Texture files: explicit mip levels written and read back exactly; PNG preview; contact sheet."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.bake.contact_sheet import write_contact_sheet
from pipeline.errors import InputError
from pipeline.model import SUN_CHANNELS, SUN_TABLE_DIRECTIONS, Atlas, normal_moments
from pipeline.bake.texture_io import read_atlas, read_levels, sh_channel_names, split_channels, write_atlas


def random_chain(w, h, c, rng, lo=0.0, hi=1.0):
    out = []
    lev = 0
    while True:
        hh, ww = max(1, h >> lev), max(1, w >> lev)
        out.append(rng.uniform(lo, hi, (hh, ww, c)).astype(np.float32))
        if (hh, ww) == (1, 1):
            return out
        lev += 1


def half(x):
    return x.astype(np.float16).astype(np.float32)


def test_round_trip_of_explicit_levels(tmp_path):
    rng = np.random.default_rng(0)
    color = random_chain(128, 64, 4, rng)
    color[0][..., 3][:10] = 0.0  # straight alpha 0 with colour must survive
    back = random_chain(128, 64, 4, rng)
    sh = [random_chain(128, 64, 12, rng, -2, 2), random_chain(128, 64, 12, rng, -2, 2)]
    atlas = Atlas(color=color, sh=sh, coverage_threshold=0.4, color_back=back)
    paths = write_atlas(atlas, tmp_path / "tex", "atlas0")
    assert list(paths)[0] == "color_png"
    assert set(paths) == {"color_png", "color", "color_back", "color_back_png", "sh_front", "sh_back"}
    got = read_atlas(paths)
    assert got.levels == atlas.levels == 8
    assert got.coverage_threshold == pytest.approx(0.4)
    for a, b in zip(atlas.color, got.color):
        assert np.array_equal(half(a), b)
    for a, b in zip(atlas.color_back, got.color_back):
        assert np.array_equal(half(a), b)
    for s in range(2):
        for a, b in zip(atlas.sh[s], got.sh[s]):
            assert np.array_equal(half(a), b)
    levels, meta = read_levels(paths["sh_back"])
    assert meta["channelnames"] == sh_channel_names(12) == [f"sh.{k}.{c}" for k in range(3) for c in range(4)]
    assert meta["plantbake:side"] == 1 and meta["plantbake:channels"] == 3
    # Level 0 PNG: 8-bit, straight alpha kept (colour under alpha 0 not premultiplied away).
    png = np.asarray(Image.open(paths["color_png"]))
    assert np.array_equal(png, np.round(np.clip(color[0], 0, 1) * 255).astype(np.uint8))


def test_many_bands_and_the_sun_atlases_come_back_in_written_order(tmp_path):
    # OpenEXR stores channels sorted by name: sh.0.10 before sh.0.2 (5 bands = 25 coefficients),
    # bounce.* before normal.* before ratio.*; read_atlas restores the written order
    rng = np.random.default_rng(3)
    color = random_chain(16, 16, 4, rng)
    sh = [random_chain(16, 16, 75, rng, -2, 2)]
    sun = [random_chain(16, 16, SUN_CHANNELS, rng, -1, 1)]
    bounce = [random_chain(8, 8, 12, rng, -1, 1)]
    vis = [random_chain(8, 8, SUN_TABLE_DIRECTIONS, rng, 0, 1)]
    got = read_atlas(write_atlas(Atlas(color=color, sh=sh, sun=sun, bounce=bounce, sun_visibility=vis),
                                 tmp_path, "a"))
    for want, have in ((sh, got.sh), (sun, got.sun), (bounce, got.bounce), (vis, got.sun_visibility)):
        assert len(want[0]) == len(have[0])
        for a, b in zip(want[0], have[0]):
            assert np.array_equal(half(a), b)
    # an atlas without the sun table reads back without one
    got = read_atlas(write_atlas(Atlas(color=color, sh=sh, sun=sun, bounce=bounce), tmp_path, "b"))
    assert got.sun_visibility is None


def test_a_sun_atlas_without_the_normals_moment_reads_with_no_spread(tmp_path):
    """Assets written before the second moment (6 sun channels) read back with E[n n^T] = m m^T,
    so the renderer's spread is zero there and it lights them as before."""
    from pipeline.bake.texture_io import SUN_CHANNEL_NAMES_V1, _write_exr_chain

    rng = np.random.default_rng(4)
    color = random_chain(16, 16, 4, rng)
    sh = [random_chain(16, 16, 9, rng, -2, 2)]
    sun = [random_chain(16, 16, SUN_CHANNELS, rng, -1, 1)]
    bounce = [random_chain(8, 8, 4, rng, -1, 1)]
    paths = write_atlas(Atlas(color=color, sh=sh, sun=sun, bounce=bounce), tmp_path, "old")
    old = [lv[..., :6] for lv in sun[0]]
    _write_exr_chain(paths["sun_front"], old, SUN_CHANNEL_NAMES_V1, {})
    got = read_atlas(paths).sun[0]
    for a, b in zip(old, got):
        assert b.shape[-1] == SUN_CHANNELS and np.array_equal(half(a), b[..., :6])
        m = b[..., :3]
        assert np.allclose(b[..., 6:], normal_moments(m), atol=1e-6)
    with pytest.raises(ValueError, match="channels"):
        _write_exr_chain(tmp_path / "bad.exr", old, SUN_CHANNEL_NAMES_V1[:5], {})


def test_channel_split_is_unambiguous():
    assert split_channels(27) == (3, 9) and split_channels(9) == (1, 9)
    assert split_channels(12) == (3, 4) and split_channels(4) == (1, 4) and split_channels(1) == (1, 1)
    with pytest.raises(ValueError):
        split_channels(10)


def test_write_rejects_incomplete_or_nonfinite_chains(tmp_path):
    rng = np.random.default_rng(1)
    color = random_chain(32, 32, 4, rng)
    sh = [random_chain(32, 32, 4, rng)]
    with pytest.raises(ValueError, match="1x1"):
        write_atlas(Atlas(color=color[:3], sh=[sh[0][:3]]), tmp_path, "a")
    bad = [x.copy() for x in sh[0]]
    bad[2][0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        write_atlas(Atlas(color=color, sh=[bad]), tmp_path, "b")


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_atlas({"color": tmp_path / "missing.exr"})
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"not an exr at all")
    with pytest.raises(InputError) as e:
        read_atlas({"color": junk})
    assert "junk.exr" in str(e.value)


def test_bake_write_read_and_contact_sheet(tmp_path):
    from test_bake import leafy

    plant, transfer, cloud = leafy(30, seed=4)
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 15))
    atlas = baked.atlases[0]
    paths = write_atlas(atlas, tmp_path, "atlas0")
    got = read_atlas(paths)
    assert got.levels == atlas.levels
    for a, b in zip(atlas.sh[0], got.sh[0]):
        assert np.array_equal(half(a), b)
    # Alpha-test coverage survives the half-float round trip at every level.
    for a, b in zip(atlas.color, got.color):
        assert np.array_equal(a[..., 3] >= 0.5, b[..., 3] >= 0.5)
    sheets = write_contact_sheet(baked, tmp_path / "sheet.png", thumb=64)
    img = np.asarray(Image.open(sheets[0]))
    assert img.ndim == 3 and img.shape[0] > 64 * 4 and img.shape[1] > 64 * 5
    assert img.std() > 10  # not blank


def test_the_relief_comes_back_and_must_match_the_colour_chain(tmp_path):
    rng = np.random.default_rng(3)
    color = random_chain(64, 32, 4, rng)
    sh = [random_chain(64, 32, 12, rng, -2, 2)]
    relief = random_chain(64, 32, 2, rng, -0.3, 0.3)
    paths = write_atlas(Atlas(color=color, sh=sh, relief=relief), tmp_path / "tex", "atlas0")
    assert paths["relief"].name == "atlas0_relief.exr"
    got = read_atlas(paths)
    assert len(got.relief) == len(relief)
    for a, b in zip(got.relief, relief):
        assert np.array_equal(a, half(b))
    # an atlas without one reads as flat
    assert read_atlas({k: v for k, v in paths.items() if k != "relief"}).relief is None
    # a relief of another size than the colour's is an error naming the file
    other = write_atlas(Atlas(color=random_chain(32, 32, 4, rng), sh=[random_chain(32, 32, 12, rng)],
                              relief=random_chain(32, 32, 2, rng)), tmp_path / "other", "atlas0")
    with pytest.raises(InputError, match="relief levels"):
        read_atlas({**paths, "relief": other["relief"]})
