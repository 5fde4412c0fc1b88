"""Coverage of alpha-cut leaves that survives distance, in both levels of detail (real GL).

Oracle: the projected area of each card (its 4 corners through the camera's matrix) times the
fraction of its full-resolution texture that passes the alpha test, i.e. the coverage a path
tracer cutting the full-resolution texture sees when the cards do not overlap in the view."""
import numpy as np
import pytest

from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.cleanup.meshlab import CleanupSettings, cleanup_plant
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.load.dispatch import LoadSettings, load_plant
from renderer.camera import orbit_camera
from renderer.gpu import coverage_alpha
from renderer.render import RenderSettings
from renderer.scene import prototype_from_artifacts, single_asset_scene
from renderer.sky_sh import constant_lighting
from renderer.synthetic import card_cloud, card_plant, lobe_transfer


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
    """Pixel area of a planar quad (4, 3) in front of the camera (shoelace in screen space)."""
    p = np.concatenate([corners, np.ones((4, 1))], 1) @ cam.viewproj.T
    x, y = (p[:, 0] / p[:, 3]) * 0.5 * w, (p[:, 1] / p[:, 3]) * 0.5 * h
    return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


def _coverage_ratios(renderer, tex, frac, centres, w, dists, u_range=(0.0, 1.0), ups=None, msaa=4):
    """{(distance, lod): rendered coverage / oracle} of 1 m cards at ``centres`` facing +Z (their
    ``ups`` in the XY plane, default +Y) that map u in ``u_range`` of ``tex`` (``frac``: the cut
    fraction of that part of it)."""
    m = len(centres)
    ups = [[0, 1, 0]] * m if ups is None else ups
    plant = card_plant(centres, [[0, 0, 1]] * m, ups, (1.0, 1.0), texture=tex)
    plant.uvs[..., 0] = u_range[0] + (u_range[1] - u_range[0]) * plant.uvs[..., 0]
    tr = lobe_transfer(plant, 3)
    cloud = card_cloud(plant)
    # 40 texels per card: a 1-texel strand of a 256^2 texture is 0.16 texel wide in the atlas
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=40))
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    got = {}
    for dist in dists:
        cam = orbit_camera(sc.bounds(), 0, 0, dist * 1.05, 40, 1.0)
        want = frac * sum(_projected_area(cam, plant.positions[4 * i:4 * i + 4], w, w) for i in range(m))
        for lod in ("original", "billboards"):
            st = RenderSettings(w, w, lod=lod, background=False, msaa=msaa)
            res = renderer.render(sc, constant_lighting(1.0), cam, st)
            got[dist, lod] = round(float(res.linear[..., 3].sum()) / want, 4)
    return got


def test_thin_strands_keep_their_coverage_at_four_distances(renderer):
    tex = strand_texture()
    frac = float((tex[..., 3] >= 128).mean())
    cs = [[(i - 1.5) * 1.1, (j - 1.5) * 1.1, 0.0] for i in range(4) for j in range(4)]
    # each card 151, 75, 38, 19 px wide: a strand 0.59 .. 0.07 px, an atlas texel 3.8 .. 0.47 px
    got = _coverage_ratios(renderer, tex, frac, cs, 1024, (1.0, 2.0, 4.0, 8.0))
    assert all(0.97 <= r <= 1.06 for r in got.values()), got


def test_thin_strands_keep_their_coverage_without_msaa(renderer):
    # --msaa 0: one sample per pixel, the hashed test keeps each pixel with the covered fraction's
    # probability, so the coverage summed over the cards stays what 4x MSAA shows (whose own
    # distance from the oracle the test above bounds: the billboards' level-0 cut, settled to
    # its covered area, draws 1.026-1.035 of it here); one sample is noisier: at 8x the cards
    # cover ~520 px, a binomial sum with ~4.5 % relative spread
    tex = strand_texture()
    frac = float((tex[..., 3] >= 128).mean())
    cs = [[(i - 1.5) * 1.1, (j - 1.5) * 1.1, 0.0] for i in range(4) for j in range(4)]
    dists = (1.0, 2.0, 4.0, 8.0)
    got = _coverage_ratios(renderer, tex, frac, cs, 1024, dists, msaa=0)
    msaa = _coverage_ratios(renderer, tex, frac, cs, 1024, dists)
    rel = {k: got[k] / msaa[k] for k in got}
    assert all(0.97 <= r <= 1.03 for (d, _), r in rel.items() if d <= 2.0), (got, msaa)
    assert all(0.91 <= r <= 1.09 for r in rel.values()), (got, msaa)


def _speckle_cards():
    """(texture: a speckle of half its 256^2 texels, its cut fraction, 4 card centres 1.1 m apart)."""
    rng = np.random.default_rng(7)
    tex = np.zeros((256, 256, 4), np.uint8)
    tex[..., :3] = (60, 140, 40)
    tex[..., 3] = np.where(rng.random((256, 256)) < 0.5, 255, 0)
    cs = [[(i - 0.5) * 1.1, (j - 0.5) * 1.1, 0.0] for i in range(2) for j in range(2)]
    return tex, float((tex[..., 3] >= 128).mean()), cs


def test_magnified_billboards_cover_what_their_dithered_texels_hold(renderer):
    # a speckle of half the texels: every atlas texel of the billboards holds ~0.5 coverage, so
    # their level-0 mask is a dither of passed and failed texels. Magnified, the bilinear cut of
    # that mask at gpu.ATLAS_MASK_CUT drew 1.25 of the oracle at each of these distances; its
    # texels as squares over the pixel (alpha.glsl level0_box) draw their own area (0.993)
    tex, frac, cs = _speckle_cards()
    got = _coverage_ratios(renderer, tex, frac, cs, 1024, (1.0, 2.0, 4.0))
    assert all(0.97 <= r <= 1.03 for r in got.values()), got


def test_billboards_cast_the_shadow_their_dithered_texels_hold(renderer, monkeypatch):
    # the same speckle seen by the sun: a shadow-map texel is smaller than an atlas texel
    # (magnified), and the shadow pass read the mask's bilinear cut at gpu.ATLAS_MASK_CUT there,
    # 1.25-1.27 of the oracle at these map sizes; as squares (alpha.glsl level0_box) 0.990-0.994.
    # Oracle: the cards' area x their cut fraction over a map texel's area (sun along their
    # normal, no overlap in the light's view)
    import renderer.render as render_module
    from renderer.passes import shadow as shadow_module

    tex, frac, cs = _speckle_cards()
    plant = card_plant(cs, [[0, 0, 1]] * 4, [[0, 1, 0]] * 4, (1.0, 1.0), texture=tex)
    tr = lobe_transfer(plant, 3)
    cloud = card_cloud(plant)
    baked = bake_textures(plant, tr, cloud, BakeSettings(texels_per_meter=40))
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    maps = []

    def keep(*a, **k):
        m = shadow_module.shadow_pass(*a, **k)
        maps.append((np.frombuffer(m.texture.read(), np.float32).reshape(-1, 2), m.texel))
        return m

    monkeypatch.setattr(render_module, "shadow_pass", keep)
    lt = constant_lighting(0.2)
    lt.sun_direction = np.array([0.0, 0.0, 1.0])
    lt.sun_irradiance = np.full(3, 10.0)
    cam = orbit_camera(sc.bounds(), 0, 0, 3.0, 40, 1.0)
    got = {}
    for size in (256, 512, 1024):  # an atlas texel over 2.2, 4.4, 8.8 map texels
        for lod in ("original", "billboards"):
            renderer.render(sc, lt, cam, RenderSettings(64, 64, lod=lod, background=False, shadow_size=size))
            depth_id, texel = maps.pop()
            got[size, lod] = round(float((depth_id[:, 1] >= 0).sum()) * texel ** 2 / (4 * frac), 4)
    assert all(0.97 <= r <= 1.03 for r in got.values()), got


def test_leaves_mapping_a_strip_of_their_texture_keep_their_coverage(renderer):
    # the willow's case: each leaf maps u in [0.4, 0.6] of a texture that holds strands there and
    # a few rows around it, which the coarse levels' footprints reach; billboard atlas cells sit
    # in empty gutters the same way (without gpu.uv_island_mask: original LoD 0.88 / 0.59 / 0.47,
    # billboards 0.97 / 0.78 / 0.56)
    n = 512
    tex = strand_texture(n, 160, seed=3)
    lo, hi = int(0.4 * n), int(0.6 * n)
    tex[:, :lo, 3] = 0
    tex[:, hi:, 3] = 0
    tex[::7, :lo, 3] = 255
    frac = float((tex[:, lo:hi, 3] >= 128).mean())
    k = 12
    rng = np.random.default_rng(4)
    # cards turned at random in their plane and jittered: no lattice beating against the pixels
    grid = (np.arange(k) - (k - 1) / 2) * 1.5
    cs = [[x + rng.uniform(-0.03, 0.03), y + rng.uniform(-0.03, 0.03), 0.0] for x in grid for y in grid]
    a = rng.uniform(0, 2 * np.pi, k * k)
    ups = np.stack([np.cos(a), np.sin(a), np.zeros(k * k)], 1)
    # each card 14, 3.5, 1.7 px: a pixel spans 37 .. 290 texels along v, the strip is 102 wide
    got = _coverage_ratios(renderer, tex, frac, cs, 384, (1.0, 4.0, 8.0), (0.4, 0.6), ups)
    assert all(0.97 <= r <= 1.06 for r in got.values()), got


def test_uploaded_levels_carry_the_covered_fraction_of_level_zeros_cut():
    # 8x8 level 0 with a 1-texel strand at alpha 0.6 (passes 0.5) and one at 0.4 (fails)
    a0 = np.zeros((8, 8), np.float32)
    a0[:, 2], a0[:, 5] = 0.6, 0.4
    levels = [np.dstack([np.full((s, s, 3), 0.3, np.float32), a]) for s, a in
              ((8, a0), (4, np.full((4, 4), 0.1, np.float32)), (2, np.zeros((2, 2), np.float32)),
               (1, np.zeros((1, 1), np.float32)))]
    out = coverage_alpha(levels, 0.5)
    assert np.array_equal(out[0][..., 3], a0)  # level 0 keeps the texture's alpha
    for lv in out[1:]:
        assert abs(float(lv[..., 3].mean()) - 1 / 8) < 1e-6  # one column of 8 passes
        assert np.all(lv[..., :3] == np.float32(0.3))
    assert float(out[3][0, 0, 3]) == 0.125  # even the 1x1 level: a fixed cut there keeps all or nothing
    mask = coverage_alpha(levels, 0.5, mask0=True)
    assert set(np.unique(mask[0][..., 3])) == {0.0, 1.0}
    assert mask[0][:, 2, 3].all() and not mask[0][:, 5, 3].any()


def _lod_ratios(renderer, plant, cloud, w=384):
    """{(azimuth, distance): billboards / original coverage (alpha summed)} of one plant."""
    tr = lobe_transfer(plant, 2)
    baked = bake_textures(plant, tr, cloud, BakeSettings())
    sc = single_asset_scene(prototype_from_artifacts(plant, tr, cloud, baked))
    got = {}
    for az in (0.0, 90.0):
        for dist in (1.0, 2.0, 4.0, 8.0):
            cam = orbit_camera(sc.bounds(), az, 10.0, dist * 1.05, 40, 1.0)
            cov = {}
            for lod in ("original", "billboards"):
                res = renderer.render(sc, constant_lighting(1.0), cam, RenderSettings(w, w, lod=lod, background=False))
                cov[lod] = float(res.linear[..., 3].sum())
            got[az, dist] = round(cov["billboards"] / cov["original"], 4)
    return got


@pytest.mark.slow
def test_a_needle_plant_keeps_its_coverage_through_the_pipeline(renderer, shared_plants):
    # the shared pine's needle cards, clustered with the defaults (pipeline.cluster) and baked,
    # seen from two sides at 4 distances: billboards against the original LoD, which the
    # projected-area oracle above checks (and the path tracer, docs/accuracy/ground-truth.md)
    plant = cleanup_plant(load_plant(shared_plants / "pine_medium.obj", LoadSettings()), CleanupSettings())
    # measured 0.969-1.034. Up to 1.08 was allowed while a magnified pixel cut the mask's bilinear
    # value at 0.42 (alpha.glsl level0_box): that cut's rim added up to 8 % where the texels are
    # magnified and 0.1 % at twice the distance, where the flat billboards' own cut now shows its
    # flattening (the needles that overlap on the plane and not in the view: 0.969 relief and
    # flat alike); the path tracer's coverage is the measure, >= 0.97 there (1.019 on the
    # 384² grid, docs/accuracy/ground-truth.md)
    got = _lod_ratios(renderer, plant, cluster_plant(plant, ClusterSettings()))
    assert all(0.965 <= r <= 1.04 for r in got.values()), got
    # Decoret's distance bound alone flattens the needles seen edge-on onto their planes
    flat = _lod_ratios(renderer, plant, cluster_plant(plant, ClusterSettings(max_angle=90.0)))
    assert min(flat.values()) < 0.85, flat


def folded_leaves(n=30, fold=80.0, seed=2):
    """n leaves, each two 0.2 x 0.3 m halves folded ``fold`` degrees about a shared line (one
    leaf id: a curved card, as the flower bushes' leaf clumps), at random orientations."""
    rng = np.random.default_rng(seed)
    cs, ns, ups = [], [], []
    for _ in range(n):
        c = rng.uniform(-1, 1, 3) * [1.0, 0.8, 1.0] + [0, 1.2, 0]
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = rng.normal(size=3)
        a -= a.dot(axis) * axis
        a /= np.linalg.norm(a)
        t = np.radians(fold)
        nb = np.cos(t) * a + np.sin(t) * np.cross(axis, a)
        cs += [c + 0.1 * np.cross(a, axis), c + 0.1 * np.cross(axis, nb)]
        ns += [a, nb]
        ups += [axis, axis]
    plant = card_plant(cs, ns, ups, (0.2, 0.3))
    plant.leaf_id = np.repeat(np.arange(n, dtype=np.int32), 4)
    return plant


def test_curved_cards_are_split_and_keep_their_coverage(renderer):
    # measured: split 0.918-0.981 (34 billboards), kept whole 0.765-0.888 (30): a whole folded
    # card lies on one plane, and its half seen edge-on there is lost
    plant = folded_leaves()
    split = _lod_ratios(renderer, plant, cluster_plant(plant, ClusterSettings()))
    whole = _lod_ratios(renderer, plant, cluster_plant(plant, ClusterSettings(split_curved=False)))
    assert min(split.values()) >= 0.90 and np.mean(list(split.values())) >= 0.95, split
    assert min(split.values()) > max(whole.values()), (split, whole)

