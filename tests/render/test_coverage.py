"""Coverage that survives distance, and the plant's own leaves out of its sun shadow.

Oracle for coverage: the projected area of each card (its 4 corners through the camera's matrix)
times the fraction of its full-resolution texture that passes the alpha test, the brute-force
coverage the path tracer sees for cards that do not overlap in the view."""
import numpy as np
import pytest

from pipeline import daylight
from pipeline.bake.mips import area_preserving_alpha, coverage_fraction_levels
from pipeline.bake.stage import BakeSettings, bake_textures
from renderer.camera import Camera, look_at, orbit_camera, perspective
from renderer.render import RenderSettings
from renderer.scene import Scene, prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import card_cloud, card_plant, leaf_texture, lobe_transfer, sun_lighting

def strand_texture(n=256, strands=24, seed=1):
    """Thin strands: 1-texel lines at random positions and slopes (needles, willow strands)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((n, n, 4), np.uint8)
    img[..., :3] = (60, 140, 40)
    y = np.arange(n)
    for _ in range(strands):
        x = np.floor(rng.uniform(0, n) + rng.uniform(-0.5, 0.5) * y).astype(int) % n
        img[y, x, 3] = 255
    return img


def _projected_area(cam, corners, w, h):
    p = np.concatenate([corners, np.ones((4, 1))], 1) @ cam.viewproj.T
    x, y = (p[:, 0] / p[:, 3]) * 0.5 * w, (p[:, 1] / p[:, 3]) * 0.5 * h
    return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


def test_thin_strands_keep_their_coverage_at_four_distances(renderer):
    tex = strand_texture()
    frac = float((tex[..., 3] >= 128).mean())
    cs = [[(i - 1.5) * 1.1, (j - 1.5) * 1.1, 0.0] for i in range(4) for j in range(4)]
    plant = card_plant(cs, [[0, 0, 1]] * 16, [[0, 1, 0]] * 16, (1.0, 1.0), texture=tex)
    tr = lobe_transfer(plant, 3)
    cloud = card_cloud(plant)
    # 40 texels per card: a strand is 0.16 texel wide in the atlas, far under a fixed 0.5 cut
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=40))
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    w = 1024
    for dist in (1.0, 2.0, 4.0, 8.0):
        cam = orbit_camera(sc.bounds(), 0, 0, dist * 1.05, 40, 1.0)
        want = frac * sum(_projected_area(cam, plant.positions[4 * i:4 * i + 4], w, w) for i in range(16))
        for lod in ("original", "billboards"):
            res = renderer.render(sc, constant_lighting(1.0), cam, RenderSettings(w, w, lod=lod, background=False))
            ratio = float(res.linear[..., 3].sum()) / want
            assert 0.97 <= ratio <= 1.06, (dist, lod, ratio)


def test_area_preserving_alpha_passes_what_a_strand_covers():
    # a field of strands 0.3 texel wide: a fixed cut passes nothing, the level-0 alpha as much as covered
    cov = np.zeros((64, 64), np.float32)
    cov[:, ::4] = 0.3
    a = area_preserving_alpha(cov, 0.5)
    assert (cov >= 0.5).mean() == 0.0
    assert abs((a >= 0.5).mean() - cov.mean()) < 1.0 / 64
    # a resolved leaf: interior and outside untouched, the pass count its area to a texel or two
    y, x = np.mgrid[0:64, 0:64] + 0.5
    disc = np.clip(20.5 - np.hypot(x - 32, y - 32), 0, 1).astype(np.float32)
    d = area_preserving_alpha(disc, 0.5)
    assert np.array_equal(d[(disc == 0) | (disc == 1)], disc[(disc == 0) | (disc == 1)])
    assert abs(int((d >= 0.5).sum()) - float(disc.sum())) <= 2
    fr = coverage_fraction_levels(a, 0.5, 4)
    assert [f.shape for f in fr] == [(64, 64), (32, 32), (16, 16), (8, 8)]
    assert abs(fr[3].mean() - (a >= 0.5).mean()) < 1e-6


@pytest.mark.parametrize("lod", ["billboards", "original"])
def test_own_leaves_do_not_shadow_twice_but_a_neighbour_does(renderer, lod):
    # one plant = a receiver card and an occluder card 1 m above it; the transfer says it holds
    # self-shadowing, so the plant's own occluder must not darken the receiver in the shadow map,
    # while the same occluder as ANOTHER plant instance must
    tex = leaf_texture(32, (200, 200, 200), "square")
    plant = card_plant([[0, 0, 0], [0, 1, 0]], [[0, 1, 0]] * 2, [[0, 0, -1]] * 2, (1.0, 1.0), texture=tex)
    tr = lobe_transfer(plant, 3)
    tr.effects = ["shadowing"]
    cloud = card_cloud(plant)
    one = prototype_from_artifacts(plant, tr, cloud, bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=32)))
    low = card_plant([[0, 0, 0]], [[0, 1, 0]], [[0, 0, -1]], (1.0, 1.0), texture=tex)
    high = card_plant([[0, 1, 0]], [[0, 1, 0]], [[0, 0, -1]], (1.0, 1.0), texture=tex)
    protos = []
    for p in (low, high):
        t = lobe_transfer(p, 3)
        t.effects = ["shadowing"]
        c = card_cloud(p)
        protos.append(prototype_from_artifacts(p, t, c, bake_textures(p, t, c, BakeSettings(texels_per_meter=32))))
    lt = sun_lighting([0.05, 1, 0.02], sky=0.2)
    cam = Camera(look_at([0, 0.5, 0.0001], [0, -1, 0]), perspective(60, 1, 0.05, 10), np.array([0, 0.5, 0]),
                 0.05, 10, 60, 1)
    st = RenderSettings(96, 96, lod=lod, background=False)
    own = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam, st)
    other = renderer.render(Scene(protos, [np.eye(4)[None]] * 2), lt, cam, st)
    alone = renderer.render(Scene([protos[0]], [np.eye(4)[None]]), lt, cam, st)
    lum = lambda r: float((r.linear[..., :3][r.linear[..., 3] > 0.99] @ daylight._RGB_LUMA).mean())
    assert own.stats["shadow_pass"] and other.stats["shadow_pass"]
    assert abs(lum(own) - lum(alone)) < 0.02 * lum(alone), (lum(own), lum(alone))
    assert lum(other) < 0.3 * lum(alone), (lum(other), lum(alone))
    old = renderer.render(Scene([one], [np.eye(4)[None]]), lt, cam,
                          RenderSettings(96, 96, lod=lod, background=False, self_shadow_map=True))
    assert lum(old) < 0.3 * lum(alone), (lum(old), lum(alone))  # the double attenuation, on request
