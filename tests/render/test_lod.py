"""Per-instance level of detail (renderer/lod.py): the screen-space rule, the hashed offsets,
hysteresis, the complementary dither masks (real GL), and a camera dolly through each
transition band of a plant whose levels come from the real cluster and bake stages."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from renderer import lod
from renderer.camera import Camera, look_at, perspective
from renderer.render import RenderSettings, Renderer
from renderer.scene import single_asset_scene
from renderer.sky_sh import daylight_lighting
from renderer.scene import prototype_from_artifacts
from renderer.synthetic import bake_cards, bush, leaf_texture, lod_bush


@pytest.fixture(scope="module")
def proto():
    return lod_bush(60, seed=0)


def test_switch_sizes_follow_the_errors():
    t = lod.switch_sizes([0.01, 0.04, 0.2], 200.0)
    assert t[0] == 200.0 and t[1] == pytest.approx(50.0) and t[2] == pytest.approx(10.0)
    # unknown errors: a factor 4 each; a level barely coarser still switches at most half as far
    assert list(lod.switch_sizes([0.0, 0.0], 100.0)) == [100.0, 25.0]
    assert lod.switch_sizes([0.1, 0.11], 100.0)[1] == pytest.approx(50.0)


def test_projected_pixels_closed_form():
    # a sphere of radius 1 at distance 10 with a 90 degree fov on 500 rows spans 2/20 * 250 px
    s = lod.projected_pixels(np.array([[0.0, 0, -10]]), np.array([1.0]), np.zeros(3), 90.0, 500)
    assert s[0] == pytest.approx(50.0)


def test_level_coordinate_is_continuous_and_monotone():
    sw = lod.switch_sizes([0.0, 0.0, 0.0], 256.0)
    ls = np.log(np.geomspace(1000, 2, 4000))
    lam = lod.level_coordinate(ls, sw)
    assert lam[0] == 0 and lam[-1] == 3
    assert np.all(np.diff(lam) >= 0) and np.max(np.diff(lam)) < 0.02
    # outside the bands the level is an integer; the bands are (1 + BAND) wide either side
    s = np.exp(ls)
    for t in sw:
        out = (s > t * (1 + lod.BAND) * 1.001) | (s < t / (1 + lod.BAND) * 0.999)
        near = out & (np.abs(np.log(s / t)) < 0.5)
        assert np.all(lam[near] == np.round(lam[near]))


def test_batches_are_complementary():
    lam = np.array([0.0, 0.3, 1.0, 1.7, 2.0, 2.0 - 1e-4])
    b = lod.level_batches(lam, 3)
    seen = {}
    for k, (idx, fade) in enumerate(b):
        for i, f in zip(idx, fade):
            seen.setdefault(int(i), []).append((k, float(f)))
    assert seen[0] == [(0, 0.0)] and seen[2] == [(1, 0.0)] and seen[4] == [(2, 0.0)]
    assert sorted(seen[1]) == [(0, pytest.approx(0.3)), (1, pytest.approx(-0.3))]
    assert sorted(seen[3]) == [(1, pytest.approx(0.7)), (2, pytest.approx(-0.7))]
    assert seen[5] == [(2, 0.0)]  # a fade under half a dither step is not drawn twice


def test_hysteresis_is_a_backlash():
    base = np.log(np.array([100.0, 200.0]))
    held = lod.hold(None, base)
    wobble = lod.hold(held, base + 0.5 * lod.HYSTERESIS)
    assert np.array_equal(wobble, held)  # a wobble inside the dead zone changes nothing
    moved = lod.hold(wobble, base + 3 * lod.HYSTERESIS)
    assert np.allclose(moved, base + 2 * lod.HYSTERESIS)


def test_hash_spreads_a_ring_of_instances():
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = np.stack([50 * np.cos(ang), np.zeros_like(ang), 50 * np.sin(ang)], 1)
    eye = np.zeros(3)
    lam, _ = lod.instance_levels(ring, np.ones(400), eye, 40.0, 600, [0.0], pixels=
                                 float(lod.projected_pixels(ring[:1], np.ones(1), eye, 40.0, 600)[0]))
    # all at one distance, right at the switch: without the hash they would all be at 0.5
    assert lam.std() > 0.1 and lam.max() - lam.min() > 0.35 and 0.3 < lam.mean() < 0.7
    # the hash is of the position only: the same plant gets the same offset every frame
    assert np.array_equal(lod.position_hash(ring), lod.position_hash(ring.copy()))


def _camera(proto, size_px, h):
    d = proto.radius * h / (size_px * np.tan(np.radians(20)))
    eye = proto.centre + np.array([0.0, 0.0, d])
    return Camera(look_at(eye, proto.centre), perspective(40.0, 1.0, 0.05, 500.0), eye, 0.05, 500.0,
                  40.0, 1.0), d


def test_complementary_masks_cover_exactly_once(proto):
    """The same level drawn through both masks (fade f and -f) covers exactly the pixels
    the level covers alone."""
    sc = single_asset_scene(proto)
    lt = daylight_lighting(time="10:00")
    cam, _ = _camera(proto, 150.0, 96)
    st = RenderSettings(96, 96, lod="billboards", background=False, shadows=False, msaa=0)
    r = Renderer()
    whole = r.render(sc, lt, cam, st).linear[..., 3]
    twice = type(proto)(**{**proto.__dict__, "coarse": [type(proto.coarse[0])(
        proto.billboards, proto.billboard_meshes, 1.0, "same")]})
    sc2 = single_asset_scene(twice)
    for lam in (1.25, 1.5, 1.9):
        r._levels = lambda grp, camera, s, lam=lam: np.full(len(grp.mats), lam)
        res = r.render(sc2, lt, cam, RenderSettings(96, 96, lod="auto", background=False, shadows=False, msaa=0))
        assert np.array_equal(res.linear[..., 3], whole), lam
        assert res.stats["lod_fading"] == 2
    r.release()


BLOCK = 2  # images compared as 2x2 block means: the dither's finest period (its 2x2 sub-tiles)


def _blocks(img):
    h, w = img.shape[0] // BLOCK, img.shape[1] // BLOCK
    return img[:h * BLOCK, :w * BLOCK].reshape(h, BLOCK, w, BLOCK, -1).mean((1, 3))


def _dolly(proto, pixels, sizes, h, band):
    sc = single_asset_scene(proto)
    lt = daylight_lighting(time="10:00")
    covs, imgs, lams = [], [], []
    r = Renderer()
    try:
        for s in sizes:
            cam, d = _camera(proto, s, h)
            res = r.render(sc, lt, cam, RenderSettings(h, h, lod="auto", lod_pixels=pixels, lod_band=band,
                                                       background=False, sun_disk=False))
            covs.append(res.linear[..., 3].sum() * d * d)
            imgs.append(res.image.astype(np.float64) / 255)
            g = r._protos[id(proto)]
            lams.append(lod.level_coordinate(g.lod_held, lod.switch_sizes(proto.level_errors, pixels), band)[0])
    finally:
        r.release()
    covs, lams = np.array(covs), np.array(lams)
    step_cov = np.abs(np.diff(covs)) / covs[:-1]
    jumps = []
    for a, b in zip(imgs[:-1], imgs[1:]):
        # premultiplied colour seen at the dither's scale (BLOCK x BLOCK means), over the
        # blocks the plant touches in either frame
        a, b = (_blocks(x[..., :3] * x[..., 3:]) for x in (a, b))
        m = (a.sum(-1) > 0) | (b.sum(-1) > 0)
        jumps.append(float(np.abs(a - b)[m].mean()))
    inband = np.abs(np.diff(lams)) > 0
    return step_cov, np.array(jumps), inband, lams


@pytest.fixture(scope="module")
def contrast_proto():
    """The bush with a level 2 that differs on purpose: the same cards baked with a rounder leaf
    (15 % more coverage per card), so that a hard switch is a visible pop."""
    pl, tr, cl, bk = bush(30, seed=0)
    tex = leaf_texture(32)
    y, x = (np.mgrid[0:32, 0:32] + 0.5) / 32 * 2 - 1
    tex[..., 3] = np.where(x * x / 0.7 + y * y / 0.98 <= 1.0, 255, 0)
    mat = dataclasses.replace(pl.materials[0], texture=tex)
    square = bake_cards(dataclasses.replace(pl, materials=[mat]), tr, cl, 32)
    return prototype_from_artifacts(pl, tr, cl, bk, name="contrast", coarse=[(cl, square)])


@pytest.mark.slow
@pytest.mark.parametrize("case", ["original-billboards", "billboards-coarse", "contrast"])
def test_dolly_through_a_transition_band(proto, contrast_proto, case):
    """Camera dolly from near to far through one switch (at 150 px on a 192-px image, 45 steps
    of 3 % in distance over a factor 4): the instance's coverage changes by <= 3 % per step
    inside the band, and no step inside it changes the image more than the largest step
    outside it. 'contrast' checks the test can fail: there a hard switch (band 0) changes the
    coverage by far more than 3 % in one step."""
    h, at = 192, 150.0
    p, level = (contrast_proto, 2) if case == "contrast" else (proto, 1 if case.startswith("original") else 2)
    pixels = at * 4 ** (level - 1)   # the card clouds have no error: a factor 4 per level
    sizes = np.geomspace(2.0 * at, at / 2.0, 46)
    step_cov, jumps, inband, lams = _dolly(p, pixels, sizes, h, lod.BAND)
    assert lams[0] == level - 1 and lams[-1] == level and inband.sum() >= 10
    assert step_cov[inband].max() <= 0.03, step_cov[inband]
    assert jumps[inband].max() <= jumps[~inband].max(), (jumps[inband].max(), jumps[~inband].max())
    if case == "contrast":
        hard_cov, hard, hard_band, _ = _dolly(p, pixels, sizes, h, 0.0)
        assert hard_cov[hard_band].max() > 0.06  # measured 10 %: the pop the band removes


def test_lod_overlay_tints_each_level(proto):
    """Plants drawn at the cloud (blue) and at the coarse level (orange) are tinted so."""
    from renderer.lod_overlay import TINTS, lod_overlay

    sc = single_asset_scene(proto)
    lt = daylight_lighting(time="10:00")
    cam, _ = _camera(proto, 60.0, 64)
    r = Renderer()
    plant = r.render(sc, lt, cam, RenderSettings(64, 64, background=False)).image[..., 3] > 250
    for lod_px, level in ((100.0, 1), (400.0, 2)):   # 60 px: below 100 (cloud), below 400 / 4 (coarse)
        img = lod_overlay(r, sc, lt, cam, RenderSettings(64, 64, lod="auto", lod_pixels=lod_px), 4)
        c = img[plant].astype(float).mean(0)
        other = 2 if level == 1 else 1
        assert np.dot(c, TINTS[level]) / np.linalg.norm(c) > np.dot(c, TINTS[other]) / np.linalg.norm(c), (level, c)
    r.release()
