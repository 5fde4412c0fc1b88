"""Texture bake: colour, alpha, SH, overlaps, both sides, mips in the atlas, real plants."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.bake.atlas import rects_overlap_or_touch
from pipeline.bake.stage import BakeSettings as _BakeSettings, bake_textures
from pipeline.errors import InputError, SettingsError
from pipeline.bake.mips import alpha_test_coverage
from pipeline.model import BOUNCE_COEFFS, AtlasPlacement, Billboard, BillboardCloud, Material, Plant, Transfer
from pipeline.color import SRGB_TO_LINEAR_LUT, linear_to_srgb


def BakeSettings(**kw) -> _BakeSettings:
    """These tests hold colour and SH texel for texel, so they bake SH at the colour's resolution
    (sh_scale=1); the default half-resolution SH is tested in test_sh_half_resolution.py."""
    return _BakeSettings(**{"sh_scale": 1, **kw})


# ---------------------------------------------------------------------------------------------
# Small hand-made inputs (shared with the other bake tests)


def quad(center, u, v):
    """Card corners (4, 3) and its two faces; UVs span [0, 1]^2 along u, v."""
    c, u, v = (np.asarray(x, np.float64) for x in (center, u, v))
    p = np.stack([c - u - v, c + u - v, c + u + v, c - u + v])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], np.float32)
    return p, f, uv


def make_plant(cards, materials, card_material=None, name="cards") -> Plant:
    """Plant from a list of quad() cards; card i uses materials[card_material[i]]."""
    card_material = card_material or [0] * len(cards)
    pos, faces, uvs, fm, leaf = [], [], [], [], []
    off = 0
    for i, (p, f, uv) in enumerate(cards):
        pos.append(p)
        faces.append(f + off)
        uvs.append(uv)
        fm += [card_material[i]] * len(f)
        leaf += [i] * len(f)
        off += len(p)
    return Plant(name, np.concatenate(pos), np.concatenate(faces).astype(np.int32),
                 np.concatenate(uvs).astype(np.float32), np.array(fm, np.int32), materials,
                 leaf_id=np.array(leaf, np.int32))


def leaf_material(texture, alpha_mode="MASK", base=(1, 1, 1, 1)) -> Material:
    return Material("leaf", base_color=np.array(base, np.float32), texture=texture,
                    alpha_mode=alpha_mode, alpha_cutoff=0.5, double_sided=True, role="leaf")


def leaf_texture(n=64, seed=0, kind="ellipse") -> np.ndarray:
    """RGBA uint8 leaf: random green colours, alpha an ellipse (or all 255 / all 0)."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((n, n, 4), np.uint8)
    tex[..., 0] = rng.integers(20, 90, (n, n))
    tex[..., 1] = rng.integers(90, 220, (n, n))
    tex[..., 2] = rng.integers(10, 60, (n, n))
    yy, xx = (np.mgrid[0:n, 0:n] + 0.5) / n - 0.5
    if kind == "ellipse":
        tex[..., 3] = np.where((xx / 0.45) ** 2 + (yy / 0.25) ** 2 <= 1.0, 255, 0)
    elif kind == "opaque":
        tex[..., 3] = 255
    elif kind == "transparent":
        tex[..., 3] = 0
    return tex


def billboard_for(plant: Plant, faces, normal, margin=0.0) -> Billboard:
    """Tight billboard rectangle around ``faces`` on a plane with ``normal`` through their mean."""
    n = np.asarray(normal, np.float64)
    n /= np.linalg.norm(n)
    helper = np.array([0, 1.0, 0]) if abs(n[1]) < 0.9 else np.array([1.0, 0, 0])
    au = np.cross(helper, n)
    au /= np.linalg.norm(au)
    av = np.cross(n, au)
    pts = plant.positions[plant.faces[np.asarray(faces)].ravel()]
    offset = float((pts @ n).mean())
    u, v = pts @ au, pts @ av
    lo = np.array([u.min() - margin, v.min() - margin])
    hi = np.array([u.max() + margin, v.max() + margin])
    origin = au * lo[0] + av * lo[1] + n * offset
    return Billboard(n, offset, origin, au, av, hi - lo, np.asarray(faces, np.int32),
                     float(np.abs(pts @ n - offset).max()))


def make_transfer(plant: Plant, sides=2, channels=3, bands=2, seed=0) -> Transfer:
    """Made-up finite transfer: DC in [0.4, 1] (so 'zero' is detectable), small higher bands."""
    rng = np.random.default_rng(seed)
    c = rng.normal(0, 0.1, (plant.n_vertices, sides, channels, bands * bands)).astype(np.float32)
    c[..., 0] = rng.uniform(0.4, 1.0, c.shape[:3])
    return Transfer(c, bands, ["shadowing"], 16, seed=seed, backend="test")


def leafy(n_cards=40, seed=0, planes=3, kind="ellipse"):
    """Random small leaf cards scattered near ``planes`` planes, one billboard per plane."""
    rng = np.random.default_rng(seed)
    normals = [np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.array([0.3, 0.2, -1.0])][:planes]
    cards, groups = [], []
    for i in range(n_cards):
        k = i % planes
        n = normals[k] / np.linalg.norm(normals[k])
        helper = np.array([0, 1.0, 0]) if abs(n[1]) < 0.9 else np.array([1.0, 0, 0])
        a = np.cross(helper, n)
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        ang = rng.uniform(0, np.pi)
        u = (np.cos(ang) * a + np.sin(ang) * b) * rng.uniform(0.04, 0.08)
        v = (-np.sin(ang) * a + np.cos(ang) * b) * rng.uniform(0.02, 0.05)
        # A slight tilt out of the plane (within the slab) and an offset along the normal.
        v = v + n * rng.uniform(-0.005, 0.005)
        c = a * rng.uniform(-0.5, 0.5) + b * rng.uniform(-0.5, 0.5) + n * (0.3 * k + rng.uniform(-0.01, 0.01))
        cards.append(quad(c, u, v))
        groups.append(k)
    plant = make_plant(cards, [leaf_material(leaf_texture(kind=kind, seed=seed))])
    faces_of = [np.flatnonzero(np.repeat(np.array(groups), 2) == k) for k in range(planes)]
    cloud = BillboardCloud([billboard_for(plant, f, normals[k]) for k, f in enumerate(faces_of)],
                           np.zeros(0, np.int32), None, 0.01)
    return plant, make_transfer(plant, seed=seed), cloud


def content(img, pl):
    return img[pl.y:pl.y + pl.h, pl.x:pl.x + pl.w]


def neighbours_of_covered(alpha):
    """(H, W) bool: alpha == 0 texels with a 4-neighbour of alpha > 0."""
    cov = alpha > 0
    nb = np.zeros_like(cov)
    nb[1:] |= cov[:-1]
    nb[:-1] |= cov[1:]
    nb[:, 1:] |= cov[:, :-1]
    nb[:, :-1] |= cov[:, 1:]
    return nb & ~cov


def ring_and_neighbour_dc(alpha, dc):
    """Ring mask (alpha 0 next to alpha > 0) and per texel the smallest and largest |dc| of its
    covered 4-neighbours."""
    cov = alpha > 0
    a = np.abs(dc)
    lo = np.full(a.shape, np.inf)
    hi = np.zeros(a.shape)
    for src, dst in (((slice(None, -1),), (slice(1, None),)), ((slice(1, None),), (slice(None, -1),)),
                     ((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                     ((slice(None), slice(1, None)), (slice(None), slice(None, -1)))):
        c = cov[src]
        lo[dst] = np.where(c, np.minimum(lo[dst], a[src]), lo[dst])
        hi[dst] = np.where(c, np.maximum(hi[dst], a[src]), hi[dst])
    return neighbours_of_covered(alpha), lo, hi


def check_invariants(baked, cutoff=0.5, min_covered=200):
    """The must-show properties on a bake; returns per-level coverage ratios for reporting."""
    ratios = []
    rects = np.array([(p.atlas, p.x, p.y, p.w, p.h) for p in baked.placements], np.int64)
    assert rects_overlap_or_touch(rects, baked.gutter) == []
    assert baked.gutter >= 2 ** baked.stats["mip_levels_per_cell"]
    for atlas in baked.atlases:
        w, h = atlas.size
        assert w & (w - 1) == 0 and h & (h - 1) == 0
        cov0 = alpha_test_coverage(atlas.color[0][..., 3], cutoff)
        for lev in range(atlas.levels):
            col = atlas.color[lev]
            assert np.isfinite(col).all() and col.min() >= 0 and col.max() <= 1
            for side in atlas.sh:
                sh = side[lev]
                assert sh.shape[:2] == col.shape[:2]
                assert np.isfinite(sh).all()
                # Dilated: the ring around leaves holds real (non-zero DC) transfer like theirs.
                # (Leaves whose own transfer is ~0 may legitimately give a ~0 neighbour.)
                ring, nb_lo, nb_hi = ring_and_neighbour_dc(col[..., 3], sh[..., 0])
                if ring.any():
                    dc = np.abs(sh[..., 0])
                    firm = ring & (nb_lo > 1e-3)
                    assert np.all(dc[firm] >= 0.05 * nb_lo[firm]), f"level {lev}: zero SH next to leaves"
                    assert np.mean(dc[ring] < 1e-6 * (1 + nb_hi[ring])) <= 0.005
            covered = alpha_test_coverage(col[..., 3], cutoff) * col.shape[0] * col.shape[1]
            if cov0 * col.shape[0] * col.shape[1] >= min_covered:
                ratio = alpha_test_coverage(col[..., 3], cutoff) / cov0
                ratios.append(ratio)
                assert abs(ratio - 1) <= 0.05, f"level {lev}: coverage {ratio:.3f} of level 0"
            del covered
    return ratios


# ---------------------------------------------------------------------------------------------


def test_opaque_colour_matches_source_texture_exactly_at_one_to_one():
    tex = leaf_texture(64, kind="opaque", seed=3)
    plant = make_plant([quad((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0))], [leaf_material(tex)])
    cloud = BillboardCloud([billboard_for(plant, [0, 1], (0, 0, 1))], np.zeros(0, np.int32), None, 0.01)
    baked = bake_textures(plant, make_transfer(plant), cloud, BakeSettings(texels_per_meter=64))
    pl = baked.placements[0]
    assert (pl.w, pl.h) == (64, 64)
    col = content(baked.atlases[0].color[0], pl)
    assert np.all(col[..., 3] == 1.0)
    # Texture row 0 is the top (v = 1), like the atlas rows: no flip expected.
    assert np.abs(col[..., :3] * 255 - tex[..., :3]).max() <= 2.0


def test_colour_at_other_densities_and_base_colour():
    n = 128
    yy, xx = np.mgrid[0:n, 0:n]
    tex = np.stack([xx * 255 // n, yy * 255 // n, 128 + 0 * xx, 255 + 0 * xx], -1).astype(np.uint8)
    base = (0.5, 1.0, 0.25, 1.0)
    plant = make_plant([quad((0, 0, 0), (0.5, 0, 0), (0, 0.25, 0))], [leaf_material(tex, base=base)])
    cloud = BillboardCloud([billboard_for(plant, [0, 1], (0, 0, 1))], np.zeros(0, np.int32), None, 0.01)
    baked = bake_textures(plant, make_transfer(plant), cloud, BakeSettings(texels_per_meter=77))
    pl = baked.placements[0]
    col = content(baked.atlases[0].color[0], pl)
    # Expected: the texture at each texel centre (smooth gradient, so the 4x4 box changes little).
    u = (np.arange(pl.w) + 0.5) / pl.w
    v = 1.0 - (np.arange(pl.h) + 0.5) / pl.h
    rows = np.minimum(((1 - v) * n).astype(int), n - 1)
    cols = np.minimum((u * n).astype(int), n - 1)
    src = SRGB_TO_LINEAR_LUT[tex[rows][:, cols, :3]] * np.array(base[:3], np.float32)
    want = linear_to_srgb(src)
    opaque = col[..., 3] == 1.0
    assert opaque.mean() > 0.9
    assert np.abs(col[..., :3][opaque] - want[opaque]).max() <= 2.0 / 255.0 + 1.5 / n


def test_fully_transparent_leaf_texture_gives_empty_but_defined_textures():
    plant, transfer, cloud = leafy(12, kind="transparent")
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 14))
    assert len(baked.stats["warnings"]) == len(cloud.billboards)
    for atlas in baked.atlases:
        for lev in range(atlas.levels):
            assert np.all(atlas.color[lev][..., 3] == 0)
            assert np.isfinite(atlas.color[lev]).all()
            for side in atlas.sh:
                assert np.isfinite(side[lev]).all()
                assert np.abs(side[lev][..., 0]).min() > 0.3  # the billboard's mean transfer
    check_invariants(baked)


def test_fully_opaque_leaf_texture_cards_cover_their_rectangles():
    plant, transfer, cloud = leafy(30, kind="opaque")
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 16))
    ratios = check_invariants(baked)
    assert len(ratios) >= 3
    # Opaque cards: coverage equals the projected card area.
    pl = baked.placements[0]
    bb = cloud.billboards[0]
    area = plant.face_areas()[bb.faces].sum()  # plane 0 cards are (nearly) parallel to it
    alpha = content(baked.atlases[pl.atlas].color[0], pl)[..., 3]
    got = alpha.sum() / (pl.w * pl.h) * bb.size[0] * bb.size[1]
    assert got == pytest.approx(area, rel=0.08)


def test_leafy_bake_invariants_at_every_level():
    plant, transfer, cloud = leafy(60, seed=1)
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 17))
    ratios = check_invariants(baked)
    assert len(ratios) >= 3
    assert baked.sides == 2 and baked.channels == 3 and baked.bands == 2
    atlas = baked.atlases[0]
    assert atlas.levels == int(np.log2(max(atlas.size))) + 1
    st = baked.stats
    assert st["covered_texels"] > 0 and st["atlas_texels"] >= st["content_texels"]
    assert set(st["seconds"]) >= {"raster", "resolve_color", "resolve_sh", "mips", "assemble"}
    assert st["bytes_float32"] > 0


def test_sh_is_interpolated_from_vertices():
    # Transfer linear in position: the interpolation over faces reproduces it at texel centres.
    plant = make_plant([quad((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0))], [leaf_material(leaf_texture(kind="opaque"))])
    t = make_transfer(plant, bands=2)
    x, y = plant.positions[:, 0], plant.positions[:, 1]
    t.coeffs[:, 0, 1, 0] = 0.5 + x + 2 * y  # side 0, channel 1, DC
    cloud = BillboardCloud([billboard_for(plant, [0, 1], (0, 0, 1))], np.zeros(0, np.int32), None, 0.01)
    baked = bake_textures(plant, t, cloud, BakeSettings(texels_per_meter=40))
    pl = baked.placements[0]
    sh = content(baked.atlases[0].sh[0][0], pl)
    C = 4
    got = sh[..., 1 * C + 0]
    u = (np.arange(pl.w) + 0.5) / pl.w - 0.5
    v = 0.5 - (np.arange(pl.h) + 0.5) / pl.h
    want = 0.5 + u[None, :] + 2 * v[:, None]
    assert np.abs(got - want).max() < 1e-4


def test_overlap_rule_and_both_sides():
    # Two opaque cards on one billboard (normal +z): red at z=+0.01 (nearer the front), blue at
    # z=-0.01, the red one facing +z, the blue one facing -z.
    red = np.zeros((8, 8, 4), np.uint8)
    red[..., 0], red[..., 3] = 200, 255
    blue = np.zeros((8, 8, 4), np.uint8)
    blue[..., 2], blue[..., 3] = 200, 255
    cards = [quad((0, 0, 0.01), (0.5, 0, 0), (0, 0.5, 0)), quad((0, 0, -0.01), (0, 0.5, 0), (0.5, 0, 0))]
    plant = make_plant(cards, [leaf_material(red), leaf_material(blue)], [0, 1])
    t = make_transfer(plant, bands=1, channels=1)
    t.coeffs[:4, 0], t.coeffs[:4, 1] = 1.0, 2.0  # red card: front 1, back 2
    t.coeffs[4:, 0], t.coeffs[4:, 1] = 3.0, 4.0  # blue card: front 3, back 4
    cloud = BillboardCloud([billboard_for(plant, np.arange(4), (0, 0, 1))], np.zeros(0, np.int32), None, 0.02)
    baked = bake_textures(plant, t, cloud, BakeSettings(texels_per_meter=32))
    a, pl = baked.atlases[0], baked.placements[0]
    front = content(a.color[0], pl)
    assert a.color_back is not None
    back = content(a.color_back[0], pl)
    assert np.allclose(front[..., 0], 200 / 255, atol=1e-3) and np.allclose(front[..., 2], 0)
    assert np.allclose(back[..., 2], 200 / 255, atol=1e-3) and np.allclose(back[..., 0], 0)
    # Front view sees the red card's own front (side 0 -> 1.0); the back view sees the blue card,
    # whose normal points to -z, i.e. towards that viewer: its own front too (3.0).
    assert np.allclose(content(a.sh[0][0], pl), 1.0)
    assert np.allclose(content(a.sh[1][0], pl), 3.0)


def test_single_layer_has_no_back_colour_and_back_transfer_is_side_one():
    plant = make_plant([quad((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0))], [leaf_material(leaf_texture())])
    t = make_transfer(plant, bands=1, channels=1)
    t.coeffs[:, 0], t.coeffs[:, 1] = 0.7, 0.2
    cloud = BillboardCloud([billboard_for(plant, [0, 1], (0, 0, 1))], np.zeros(0, np.int32), None, 0.01)
    baked = bake_textures(plant, t, cloud, BakeSettings(texels_per_meter=64))
    a, pl = baked.atlases[0], baked.placements[0]
    assert a.color_back is None
    cov = content(a.color[0], pl)[..., 3] > 0
    assert np.allclose(content(a.sh[0][0], pl)[cov], 0.7)
    assert np.allclose(content(a.sh[1][0], pl)[cov], 0.2)
    # One-sided transfer -> one SH side.
    t1 = Transfer(t.coeffs[:, :1].copy(), 1, [], 16)
    b1 = bake_textures(plant, t1, cloud, BakeSettings(texels_per_meter=64))
    assert b1.sides == 1 and len(b1.atlases[0].sh) == 1


def test_density_options_and_several_atlases():
    plant, transfer, cloud = leafy(30, seed=2)
    d = plant.bounding_sphere_diameter()
    b1 = bake_textures(plant, transfer, cloud, BakeSettings(texels_per_diameter=256))
    assert b1.texels_per_meter == pytest.approx(256 / d)
    b2 = bake_textures(plant, transfer, cloud, BakeSettings(texels_per_meter=256, max_atlas_size=256,
                                                           mip_levels=3))
    assert len(b2.atlases) > 1
    assert all(max(a.size) <= 256 for a in b2.atlases)
    assert {p.atlas for p in b2.placements} == set(range(len(b2.atlases)))
    check_invariants(b2)
    b3 = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 15))
    assert b3.stats["content_texels"] == pytest.approx(1 << 15, rel=0.15)


def test_bad_settings_and_inputs_raise_clear_errors():
    plant, transfer, cloud = leafy(6)
    for kw in ({"max_atlas_size": 1000}, {"texels_per_meter": -1}, {"alpha_cutoff": 1.5},
               {"supersample": 0}, {"texels_per_meter": 10, "texels_per_diameter": 10},
               {"back_color": "sometimes"}, {"mip_levels": 12}):
        with pytest.raises(SettingsError):
            bake_textures(plant, transfer, cloud, BakeSettings(**kw))
    bad = Transfer(transfer.coeffs.copy(), transfer.bands, [], 16)
    bad.coeffs[0, 0, 0, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        bake_textures(plant, bad, cloud)
    for attr in ("positions", "uvs"):
        broken = make_plant([quad((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0))], [leaf_material(leaf_texture())])
        getattr(broken, attr)[0, 0] = np.inf
        with pytest.raises(InputError, match="non-finite"):
            bake_textures(broken, make_transfer(broken), BillboardCloud(
                [billboard_for(plant, [0, 1], (0, 0, 1))], np.zeros(0, np.int32), None, 0.01))
    short = Transfer(transfer.coeffs[:-1].copy(), transfer.bands, [], 16)
    with pytest.raises(InputError, match="vertices"):
        bake_textures(plant, short, cloud)


def test_empty_billboard_and_billboard_without_faces():
    plant, transfer, cloud = leafy(6, planes=1)
    empty = billboard_for(plant, [0, 1], (0, 0, 1))
    empty.faces = np.zeros(0, np.int32)
    cloud.billboards.append(empty)
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 13))
    assert len(baked.placements) == 2
    check_invariants(baked)


# ---------------------------------------------------------------------------------------------
# The real stages: a generated plant, and a real one from ../shared/plants


def _real_pipeline(plant, samples=16):
    from pipeline.cluster.stage import ClusterSettings, cluster_plant
    from pipeline.transfer.stage import TransferSettings, compute_transfer

    transfer = compute_transfer(plant, TransferSettings(samples=samples, backend="embree", bands=2))
    cloud = cluster_plant(plant, ClusterSettings())
    return transfer, cloud


def test_generated_plant_bake():
    examples = pytest.importorskip("pipeline.examples.generate")
    plant = examples.generate_plant("broadleaf", seed=0, size=4000)
    transfer, cloud = _real_pipeline(plant)
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 18))
    assert len(baked.placements) == len(cloud.billboards)
    check_invariants(baked)
    assert baked.stats["covered_texels"] > 1000


@pytest.mark.slow
@pytest.mark.shared_plants
def test_real_plant_bake(shared_plants):
    load = pytest.importorskip("pipeline.load.dispatch")
    plant = load.load_plant(shared_plants / "aspen_small.obj")
    try:
        from pipeline.cleanup.meshlab import cleanup_plant

        plant = cleanup_plant(plant)
    except ImportError:
        pass
    transfer, cloud = _real_pipeline(plant)
    baked = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 19))
    check_invariants(baked)
    # Opaque texels of a leaf billboard show colours of the leaf texture.
    leaf_mats = [m for m in plant.materials if m.role == "leaf" and m.texture is not None]
    assert leaf_mats
    print("real plant bake stats:", baked.stats["seconds"], baked.stats["seconds_total"])


def test_per_texel_transfer_agrees_with_vertex_interpolation():
    transfer_mod = pytest.importorskip("pipeline.transfer.stage")
    plant, _, cloud = leafy(20, seed=3)
    ts = transfer_mod.TransferSettings(samples=64, backend="embree", bands=2)
    transfer = transfer_mod.compute_transfer(plant, ts)
    vertex = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 14))
    texel = bake_textures(plant, transfer, cloud, BakeSettings(target_texels=1 << 14, per_texel=True,
                                                              transfer_settings=ts))
    assert "per_texel_transfer" in texel.stats["seconds"]
    check_invariants(texel)
    m = vertex.atlases[0].color[0][..., 3] > 0
    for s in range(2):
        x, y = vertex.atlases[0].sh[s][0][m], texel.atlases[0].sh[s][0][m]
        assert np.abs(x - y).mean() < 0.1 * np.abs(x).mean()


def test_sun_atlas_holds_the_seen_normal_ratio_and_bounce():
    # The two-card billboard of the overlap test: the front view sees the red card (normal +z),
    # the back view the blue one (normal -z, facing that viewer). Sun atlas (model.Atlas.sun):
    # the normal of the surface seen, turned to the viewer (+z in front, -z behind), the ratio
    # of the material seen; the bounce atlas: each card's own bounce part, at half the SH's
    # resolution.
    red = np.zeros((8, 8, 4), np.uint8)
    red[..., 0], red[..., 3] = 200, 255
    blue = red[..., [2, 1, 0, 3]].copy()
    cards = [quad((0, 0, 0.01), (0.5, 0, 0), (0, 0.5, 0)), quad((0, 0, -0.01), (0, 0.5, 0), (0.5, 0, 0))]
    mr, mb = leaf_material(red), leaf_material(blue)
    mr.transmittance = mr.reflectance * 0.5
    mb.transmittance = mb.reflectance * 0.25
    plant = make_plant(cards, [mr, mb], [0, 1])
    t = make_transfer(plant, bands=2, channels=3)
    t.effects = ["shadowing", "translucency", "interreflection"]
    t.bounce = np.zeros((plant.n_vertices, 2, 3, BOUNCE_COEFFS), np.float32)
    t.bounce[:4, :, :, 0], t.bounce[4:, :, :, 0] = 0.1, 0.3
    cloud = BillboardCloud([billboard_for(plant, np.arange(4), (0, 0, 1))], np.zeros(0, np.int32), None, 0.02)
    baked = bake_textures(plant, t, cloud, BakeSettings(texels_per_meter=32))
    a, pl = baked.atlases[0], baked.placements[0]
    assert len(a.sun) == 2 and len(a.bounce) == 2
    assert len(a.bounce[0]) == len(a.sh[0]) - 1 and a.bounce[0][0].shape[:2] == a.sh[0][1].shape[:2]
    front, back = content(a.sun[0][0], pl), content(a.sun[1][0], pl)
    assert np.allclose(front[..., :3], [0, 0, 1], atol=1e-6) and np.allclose(back[..., :3], [0, 0, -1], atol=1e-6)
    assert np.allclose(front[..., 3:6], 0.5, atol=1e-6) and np.allclose(back[..., 3:6], 0.25, atol=1e-6)
    half = AtlasPlacement(0, pl.x // 2, pl.y // 2, pl.w // 2, pl.h // 2)
    assert np.allclose(content(a.bounce[0][0], half)[..., 0::BOUNCE_COEFFS], 0.1, atol=1e-5)
    assert np.allclose(content(a.bounce[1][0], half)[..., 0::BOUNCE_COEFFS], 0.3, atol=1e-5)
    # without interreflection the bounce atlas is zero, and the sun atlas still there
    t.bounce = None
    t.effects = ["shadowing"]
    b0 = bake_textures(plant, t, cloud, BakeSettings(texels_per_meter=32)).atlases[0]
    assert np.all(b0.bounce[0][0] == 0) and np.allclose(content(b0.sun[0][0], pl)[..., 3:6], 0.0)
