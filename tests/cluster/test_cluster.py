"""Billboard clustering: every face assigned, error bound held (measured), cards never split,
deterministic under permutation, count targets, bark handling, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.errors import InputError, SettingsError
from pipeline.model import Material, Plant

MATS = [Material("leaf", role="leaf", double_sided=True), Material("bark", role="bark")]


def make_plant(positions, faces, leaf_id, material=None, name="test"):
    faces = np.asarray(faces, np.int32).reshape(-1, 3)
    f = len(faces)
    leaf_id = np.asarray(leaf_id, np.int32)
    if material is None:
        material = np.where(leaf_id >= 0, 0, 1).astype(np.int32)
    return Plant(name, np.asarray(positions, float), faces, np.zeros((f, 3, 2), np.float32),
                 np.asarray(material, np.int32), MATS, leaf_id=leaf_id)


def card_plant(n_cards=300, seed=0, half=0.15, spread=2.0):
    """Random square leaf cards (2 triangles each, leaf_id set) in a crown of about `spread` m."""
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(n_cards, 3)) * spread / 3 + [0, spread, 0]
    n = rng.normal(size=(n_cards, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = np.cross(n, [0.3, 0.9, 0.1])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    quad = np.stack([c - (a + b) * half, c + (a - b) * half, c + (a + b) * half, c + (b - a) * half], 1)
    q = np.arange(n_cards)[:, None] * 4
    faces = np.concatenate([q + [0, 1, 2], q + [0, 2, 3]], 1).reshape(-1, 3)
    return make_plant(quad.reshape(-1, 3), faces, np.repeat(np.arange(n_cards), 2))


def tube(p0, p1, radius, sections=12, rings=6):
    """Open cylinder between p0 and p1: (positions, faces)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    ax = p1 - p0
    ax /= np.linalg.norm(ax)
    e1 = np.cross(ax, [0.3, 0.1, 0.9])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    t = np.linspace(0, 1, rings + 1)
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    pos = (p0 + t[:, None, None] * (p1 - p0)
           + radius * (np.cos(a)[None, :, None] * e1 + np.sin(a)[None, :, None] * e2))
    i = np.arange(rings)[:, None] * sections
    j = np.arange(sections)[None, :]
    v00, v01 = i + j, i + (j + 1) % sections
    v10, v11 = v00 + sections, v01 + sections
    faces = np.concatenate([np.stack([v00, v01, v11], -1).reshape(-1, 3),
                            np.stack([v00, v11, v10], -1).reshape(-1, 3)])
    return pos.reshape(-1, 3), faces


def merge(*plants):
    pos, faces, lid, mat, off, top = [], [], [], [], 0, 0
    for p in plants:
        pos.append(p.positions)
        faces.append(p.faces + off)
        l = p.leaf_id.copy()
        l[l >= 0] += top
        top = max(top, int(l.max()) + 1) if (l >= 0).any() else top
        lid.append(l)
        mat.append(p.face_material)
        off += p.n_vertices
    return make_plant(np.concatenate(pos), np.concatenate(faces), np.concatenate(lid), np.concatenate(mat))


def check_cloud(plant, cloud, eps_rel, cards=None):
    """The invariants every cloud must satisfy; returns the measured max error of bounded planes.
    cards: (F,) the card ids no billboard may split (default the plant's leaf ids; the clustering
    splits curved cards first, ``split_curved_cards``)."""
    d = plant.bounding_sphere_diameter()
    eps = eps_rel * d
    all_faces = np.concatenate([b.faces for b in cloud.billboards] + [cloud.bark_faces])
    assert len(all_faces) == plant.n_faces  # count check: no face lost, none duplicated
    assert np.array_equal(np.sort(all_faces), np.arange(plant.n_faces))
    fn, fa = plant.face_normals(), plant.face_areas()
    worst = 0.0
    for i, b in enumerate(cloud.billboards):
        pts = plant.positions[plant.faces[b.faces]].reshape(-1, 3)
        dist = np.abs(pts @ b.normal - b.offset)
        assert dist.max() == pytest.approx(b.max_error, rel=1e-9, abs=1e-12)
        if i not in cloud.stats["oversize"]:
            assert dist.max() <= eps * (1 + 1e-9)
            worst = max(worst, dist.max())
        # frame: orthonormal, right-handed, rectangle contains the projected faces
        assert np.allclose(np.cross(b.axis_u, b.axis_v), b.normal, atol=1e-9)
        assert abs(b.axis_u @ b.normal) < 1e-9 and abs(np.linalg.norm(b.axis_u) - 1) < 1e-9
        assert abs(b.origin @ b.normal - b.offset) < 1e-6 * d
        rel = pts - b.origin
        s, t = rel @ b.axis_u, rel @ b.axis_v
        tol = 1e-7 * d
        assert s.min() >= -tol and t.min() >= -tol
        assert s.max() <= b.size[0] + tol and t.max() <= b.size[1] + tol
        assert 0.0 <= b.coverage <= 1.0
        # front faces the carried faces
        assert np.sum(fa[b.faces] * (fn[b.faces] @ b.normal)) >= -1e-12
    leaf = plant.leaf_id if cards is None else cards
    for b in cloud.billboards:  # never split a card
        ids = np.unique(leaf[b.faces])
        for lid in ids[ids >= 0]:
            assert np.all(np.isin(np.flatnonzero(leaf == lid), b.faces))
    assert not np.any(leaf[cloud.bark_faces] >= 0)
    s = cloud.stats
    assert s["billboards"] == len(cloud.billboards)
    assert s["triangles_in"] == plant.n_faces
    bark_out = len(cloud.bark_mesh.faces) if cloud.bark_mesh is not None else 0
    assert s["triangles_out"] == 2 * len(cloud.billboards) + bark_out
    return worst


@pytest.mark.parametrize("method", ["greedy", "kmeans"])
@pytest.mark.parametrize("eps", [0.01, 0.04])
def test_cards_bound_and_assignment(method, eps):
    plant = card_plant(250)
    cloud = cluster_plant(plant, ClusterSettings(epsilon=eps, method=method))
    check_cloud(plant, cloud, eps)
    assert cloud.stats["oversize"] == []
    assert cloud.stats["max_error"] <= eps * (1 + 1e-9)
    assert 1 < len(cloud.billboards) < 250


def test_smaller_epsilon_needs_more_billboards():
    plant = card_plant(300, seed=5)
    counts = [len(cluster_plant(plant, ClusterSettings(epsilon=e)).billboards) for e in (0.04, 0.01)]
    assert counts[0] < counts[1]


def _worst_angle(plant, cloud) -> float:
    """Largest angle (degrees) between a carried face's normal and its billboard's plane."""
    fn = plant.face_normals()
    c = min(float(np.abs(fn[b.faces] @ b.normal).min()) for b in cloud.billboards)
    return float(np.degrees(np.arccos(min(c, 1.0))))


@pytest.mark.parametrize("angle", [30.0, 45.0])
def test_planes_carry_only_cards_within_the_angle_bound(angle):
    plant = card_plant(250)
    cloud = cluster_plant(plant, ClusterSettings(epsilon=0.04, max_angle=angle))
    check_cloud(plant, cloud, 0.04)
    assert _worst_angle(plant, cloud) <= angle + 1e-6
    # Decoret's distance bound alone flattens cards seen edge-on onto the planes: the angle
    # bound is what holds them, at the price of more planes
    loose = cluster_plant(plant, ClusterSettings(epsilon=0.04, max_angle=90.0))
    assert _worst_angle(plant, loose) > 60.0
    assert len(loose.billboards) < len(cloud.billboards)


def test_a_count_target_ignores_the_angle_bound():
    # 3 cards cannot be 3 planes within 10 degrees of 300 random cards: the count decides
    cloud = cluster_plant(card_plant(300, seed=5), ClusterSettings(billboards=3, max_angle=10.0))
    assert len(cloud.billboards) <= 3


def test_generated_plant():
    from pipeline.examples.generate import generate_plant

    plant = generate_plant("broadleaf", seed=1, size=3000)
    cloud = cluster_plant(plant, ClusterSettings(epsilon=0.03))
    check_cloud(plant, cloud, 0.03)
    assert cloud.stats["texture_area_m2"] > 0
    assert cloud.stats["texture_texels"] == pytest.approx(cloud.stats["texture_area_m2"] * 128.0 ** 2)


def test_coplanar_plant_is_one_billboard():
    rng = np.random.default_rng(0)
    pts = np.zeros((300, 3))
    pts[:, [0, 2]] = rng.uniform(-1, 1, size=(300, 2))
    pts[:, 1] = 0.7
    faces = rng.integers(0, 300, size=(100, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    plant = make_plant(pts, faces, np.arange(len(faces)))
    for method in ("greedy", "kmeans"):
        cloud = cluster_plant(plant, ClusterSettings(epsilon=0.01, method=method))
        check_cloud(plant, cloud, 0.01)
        assert len(cloud.billboards) == 1
        assert abs(abs(cloud.billboards[0].normal[1]) - 1) < 1e-9
        assert cloud.billboards[0].max_error < 1e-12


def test_single_triangle():
    plant = make_plant([[0, 0, 0], [1, 0, 0], [0, 2, 0.5]], [[0, 1, 2]], [0])
    cloud = cluster_plant(plant, ClusterSettings())
    check_cloud(plant, cloud, 0.02)
    (b,) = cloud.billboards
    assert b.max_error < 1e-12
    assert b.size[0] * b.size[1] == pytest.approx(plant.face_areas()[0] * 2, rel=0.6)
    assert 0.3 < b.coverage <= 1.0
    assert np.allclose(b.normal, plant.face_normals()[0])


def test_soup_of_random_slivers():
    rng = np.random.default_rng(7)
    n = 400
    a = rng.uniform(-1, 1, size=(n, 3))
    d = rng.normal(size=(n, 3))
    pos = np.stack([a, a + d * 0.3, a + d * 0.3 + rng.normal(size=(n, 3)) * 1e-5], 1).reshape(-1, 3)
    plant = make_plant(pos, np.arange(3 * n).reshape(-1, 3), np.full(n, -1), np.ones(n))
    for bark in ("billboard", "auto"):
        cloud = cluster_plant(plant, ClusterSettings(epsilon=0.02, bark=bark))
        check_cloud(plant, cloud, 0.02)


def test_folded_card_kept_whole_reports_its_error():
    flat = card_plant(40, seed=2)
    # One big card folded 90 degrees along its diagonal: thicker than any small bound.
    fold = make_plant([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], [[0, 1, 2], [0, 2, 3]], [0, 0])
    plant = merge(flat, fold)
    eps = 0.01
    cloud = cluster_plant(plant, ClusterSettings(epsilon=eps, split_curved=False))
    check_cloud(plant, cloud, eps)
    fold_faces = np.arange(flat.n_faces, plant.n_faces)
    holder = [i for i, b in enumerate(cloud.billboards) if np.isin(fold_faces, b.faces).any()]
    assert len(holder) == 1
    assert holder[0] in cloud.stats["oversize"]
    assert cloud.billboards[holder[0]].max_error > eps * plant.bounding_sphere_diameter()
    assert cloud.stats["max_error"] > eps  # reported, not hidden
    # by default the folded card is curved beyond half the angle bound: split, each half on its
    # own plane within the bound
    from pipeline.cluster.cards import split_curved_cards

    cloud = cluster_plant(plant, ClusterSettings(epsilon=eps))
    check_cloud(plant, cloud, eps, cards=split_curved_cards(plant, plant.leaf_id, 22.5))
    holder = [i for i, b in enumerate(cloud.billboards) if np.isin(fold_faces, b.faces).any()]
    assert len(holder) == 2 and not cloud.stats["oversize"]


@pytest.mark.parametrize("method", ["greedy", "kmeans"])
def test_permuted_face_order_gives_identical_cloud(method):
    plant = merge(card_plant(120, seed=3), make_plant(*tube([0, 0, 0], [0, 2, 0], 0.02), leaf_id=np.full(144, -1)))
    rng = np.random.default_rng(11)
    fperm = rng.permutation(plant.n_faces)
    vperm = rng.permutation(plant.n_vertices)
    inv_v = np.argsort(vperm)
    shuffled = make_plant(plant.positions[vperm], inv_v[plant.faces[fperm]], plant.leaf_id[fperm],
                          plant.face_material[fperm])
    s = ClusterSettings(epsilon=0.02, method=method, bark="billboard")
    a, b = cluster_plant(plant, s), cluster_plant(shuffled, s)
    assert len(a.billboards) == len(b.billboards)
    for x, y in zip(a.billboards, b.billboards):
        assert np.array_equal(np.sort(fperm[y.faces]), x.faces)
        for f in ("normal", "origin", "axis_u", "axis_v", "size"):
            assert np.allclose(getattr(x, f), getattr(y, f), atol=1e-12), f
        assert x.max_error == pytest.approx(y.max_error, abs=1e-12)
        assert x.coverage == pytest.approx(y.coverage, abs=1e-12)


def test_same_input_same_cloud():
    plant = card_plant(150, seed=9)
    a = cluster_plant(plant, ClusterSettings(epsilon=0.02))
    b = cluster_plant(plant, ClusterSettings(epsilon=0.02))
    assert [x.faces.tolist() for x in a.billboards] == [x.faces.tolist() for x in b.billboards]
    assert all(np.array_equal(x.normal, y.normal) for x, y in zip(a.billboards, b.billboards))


@pytest.mark.parametrize("method", ["greedy", "kmeans"])
def test_target_billboard_count(method):
    plant = card_plant(200, seed=4)
    for k in (1, 6):
        cloud = cluster_plant(plant, ClusterSettings(billboards=k, method=method))
        assert 1 <= len(cloud.billboards) <= k
        check_cloud(plant, cloud, cloud.epsilon)
        assert cloud.stats["max_error"] <= cloud.epsilon * (1 + 1e-9)
    # a larger budget never needs a larger error with the greedy bisection
    if method == "greedy":
        e6 = cluster_plant(plant, ClusterSettings(billboards=6)).epsilon
        e20 = cluster_plant(plant, ClusterSettings(billboards=20)).epsilon
        assert e20 < e6


def test_bark_auto_keeps_trunk_as_mesh_and_billboards_twigs():
    leaves = card_plant(150, seed=6, spread=3.0)
    trunk = make_plant(*tube([0, 0, 0], [0, 3, 0], 0.25, sections=24, rings=30), leaf_id=np.full(1440, -1))
    twig = make_plant(*tube([0.5, 2, 0], [1.5, 3, 0.3], 0.005, sections=6, rings=4), leaf_id=np.full(48, -1))
    plant = merge(leaves, trunk, twig)
    n_leaf, n_trunk = leaves.n_faces, trunk.n_faces
    trunk_faces = np.arange(n_leaf, n_leaf + n_trunk)
    twig_faces = np.arange(n_leaf + n_trunk, plant.n_faces)
    cloud = cluster_plant(plant, ClusterSettings(epsilon=0.02, bark="auto", bark_triangles=300))
    check_cloud(plant, cloud, 0.02)
    assert np.isin(trunk_faces, cloud.bark_faces).all()
    assert not np.isin(twig_faces, cloud.bark_faces).any()
    bm = cloud.bark_mesh
    assert bm is not None and 0 < len(bm.faces) <= 300
    assert bm.uvs.shape == (len(bm.faces), 3, 2) and bm.face_material.shape == (len(bm.faces),)
    assert np.all(bm.face_material == 1)
    # decimated trunk stays on the trunk surface (radius 0.25 around the Y axis)
    r = np.linalg.norm(bm.positions[:, [0, 2]], axis=1)
    assert np.all(np.abs(r - 0.25) < 0.05)

    mesh = cluster_plant(plant, ClusterSettings(epsilon=0.02, bark="mesh"))
    check_cloud(plant, mesh, 0.02)
    assert np.isin(twig_faces, mesh.bark_faces).all()
    allbb = cluster_plant(plant, ClusterSettings(epsilon=0.02, bark="billboard"))
    check_cloud(plant, allbb, 0.02)
    assert len(allbb.bark_faces) == 0 and allbb.bark_mesh is None


def test_leaf_cards_found_without_leaf_ids():
    plant = card_plant(60, seed=8)
    plant.leaf_id[:] = -1  # cleanup not run: leaf-role faces grouped by shared vertices
    cloud = cluster_plant(plant, ClusterSettings(epsilon=0.01))
    assert len(cloud.bark_faces) == 0
    for b in cloud.billboards:
        cards = b.faces // 2
        assert np.all(np.isin(cards * 2, b.faces) & np.isin(cards * 2 + 1, b.faces))


def test_bad_input_and_settings():
    plant = card_plant(10)
    for bad in (dict(epsilon=0.0), dict(epsilon=float("nan")), dict(epsilon=2.0), dict(billboards=0),
                dict(bark="tree"), dict(method="magic"), dict(texels_per_meter=-1), dict(max_angle=2.0),
                dict(max_angle=float("nan"))):
        with pytest.raises(SettingsError):
            cluster_plant(plant, ClusterSettings(**bad))
    nan = card_plant(10)
    nan.positions[3, 1] = np.nan
    with pytest.raises(InputError):
        cluster_plant(nan, ClusterSettings())
    point = make_plant([[1, 1, 1]] * 3, [[0, 1, 2]], [0])
    with pytest.raises(InputError):
        cluster_plant(point, ClusterSettings())


def test_cli_json(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli.cluster import cluster_cmd
    from pipeline.examples.generate import write_example

    path = write_example("shrub", tmp_path / "shrub.obj", seed=0, size=1500)
    runner = CliRunner()
    res = runner.invoke(cluster_cmd, [str(path), "--epsilon", "0.03", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    for key in ("billboards", "triangles_in", "triangles_out", "max_error", "mean_error",
                "texture_area_m2", "epsilon", "billboards_detail"):
        assert key in data
    assert data["billboards"] == len(data["billboards_detail"]) > 0
    assert data["max_error"] <= 0.03 * (1 + 1e-9) or data["oversize"]
    d0 = data["billboards_detail"][0]
    assert set(d0) >= {"normal", "offset", "origin", "axis_u", "axis_v", "size", "faces", "max_error", "coverage"}
    res = runner.invoke(cluster_cmd, [str(path), "--billboards", "5", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["billboards"] <= 5
    res = runner.invoke(cluster_cmd, [str(path), "--epsilon", "0.02", "--billboards", "5"])
    assert res.exit_code != 0
    res = runner.invoke(cluster_cmd, [str(path)])
    assert res.exit_code == 0 and "billboards" in res.output


@pytest.mark.shared_plants
def test_real_plant(shared_plants):
    from pipeline.cli.common import load_clean

    plant = load_clean(shared_plants / "aspen_small.obj")
    cloud = cluster_plant(plant, ClusterSettings(epsilon=0.04))
    check_cloud(plant, cloud, 0.04)
    assert len(cloud.billboards) <= 50  # Fuhrmann et al.: 15-50 polygons a tree


def test_bark_mesh_independent_of_face_order():
    trunk = make_plant(*tube([0, 0, 0], [0, 3, 0], 0.25, sections=24, rings=30), leaf_id=np.full(1440, -1))
    plant = merge(card_plant(50, seed=1, spread=3.0), trunk)
    rng = np.random.default_rng(5)
    fperm = rng.permutation(plant.n_faces)
    shuffled = make_plant(plant.positions, plant.faces[fperm], plant.leaf_id[fperm], plant.face_material[fperm])
    s = ClusterSettings(epsilon=0.02, bark="mesh", bark_triangles=200)
    a, b = cluster_plant(plant, s).bark_mesh, cluster_plant(shuffled, s).bark_mesh
    assert len(a.faces) <= 200
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)



@pytest.mark.shared_plants
def test_translated_plant_gives_the_same_cloud_moved(shared_plants):
    """The plane search runs in plant-centred coordinates: the aspen translated by 1e4 m (exactly,
    in float64) gives the same billboards carrying the same faces, moved by the translation (in
    world coordinates its float32 extents lost ~1e-3 m and the greedy found 77 billboards, not
    81). Not every plant is this stable: the greedy's choices can turn on rounding-level ties
    (docs/transfer.md, conditioning)."""
    from pipeline.cli.common import load_clean

    plant = load_clean(shared_plants / "aspen_small.obj")
    shift = np.array([1e4, 1e4, -1e4])
    moved = load_clean(shared_plants / "aspen_small.obj")
    moved.positions = moved.positions + shift
    a, b = cluster_plant(plant), cluster_plant(moved)
    assert len(a.billboards) == len(b.billboards)
    for x, y in zip(a.billboards, b.billboards):
        assert np.array_equal(x.faces, y.faces)
        np.testing.assert_allclose(y.origin - shift, x.origin, atol=1e-6)
        np.testing.assert_allclose(y.normal, x.normal, atol=1e-9)
        assert y.offset == pytest.approx(x.offset + float(np.dot(x.normal, shift)), abs=1e-6)


@pytest.mark.shared_plants
def test_rounding_of_the_coordinates_leaves_the_cloud_alone(shared_plants):
    """The pine rescaled by 1 + 1e-9 (a 9-digit rewrite rounds about so) gives the same billboards
    carrying the same faces. Its crossed needle cards tie in the canonical element order up to
    rounding, so a density grid of a subset in that order (12,000 of its 14,688 elements) changed
    with the rounding: 40 billboards, 43 after the rescale."""
    from pipeline.cli.common import load_clean

    plant = load_clean(shared_plants / "pine_medium.obj")
    scaled = load_clean(shared_plants / "pine_medium.obj")
    scaled.positions = scaled.positions * (1 + 1e-9)
    a, b = cluster_plant(plant), cluster_plant(scaled)
    assert len(a.billboards) == len(b.billboards)
    for x, y in zip(a.billboards, b.billboards):
        assert np.array_equal(x.faces, y.faces)
        np.testing.assert_allclose(y.normal, x.normal, atol=1e-6)


def test_coverage_mask_matches_brute_force():
    """The coverage estimate of small triangles (each inside an 8 x 8 pixel box, tested in
    buckets of 1, 2, 4 and 8 pixels) equals a brute-force test of every pixel centre against
    every triangle, plus each triangle's centroid pixel; sub-pixel leaves included."""
    from pipeline.cluster.stage import _coverage

    rng = np.random.default_rng(7)
    for scale in (0.003, 0.02, 0.05):
        size = np.array([2.0, 1.3])
        res = 64
        c = rng.uniform(0, 1, (150, 1, 2)) * size
        tri = c + rng.normal(0, scale, (150, 3, 2))
        tri = tri[np.all(np.ptp(tri, axis=1) * res / size.max() < 6, axis=1)]
        px = tri * (res / size.max())
        w, h = int(np.ceil(size[0] * res / size.max())), int(np.ceil(size[1] * res / size.max()))
        assert np.all(np.ptp(px, axis=1) < 7)  # every triangle takes the vectorised path
        yy, xx = np.mgrid[0:h, 0:w] + 0.5
        mask = np.zeros((h, w), bool)
        for t in px:
            e = [(t[(i + 1) % 3, 0] - t[i, 0]) * (yy - t[i, 1]) - (t[(i + 1) % 3, 1] - t[i, 1]) * (xx - t[i, 0])
                 for i in range(3)]
            mask |= (np.minimum.reduce(e) >= 0) | (np.maximum.reduce(e) <= 0)
            cen = t.mean(0)
            mask[min(max(int(cen[1]), 0), h - 1), min(max(int(cen[0]), 0), w - 1)] = True
        assert _coverage(tri, size, res) == pytest.approx(mask.mean(), abs=1e-12), scale


def _same_cloud(a, b):
    assert len(a.billboards) == len(b.billboards) and np.array_equal(a.bark_faces, b.bark_faces)
    for x, y in zip(a.billboards, b.billboards):
        assert np.array_equal(x.normal, y.normal) and np.array_equal(x.faces, y.faces)
        assert np.array_equal(x.origin, y.origin) and np.array_equal(x.size, y.size)


def test_reuse_between_clusterings_gives_the_same_clouds():
    """cluster_plant's ``reuse`` (the job's cluster and lod stages): the main cloud, a 4x coarser
    one and a count search on one dict give exactly the clouds of fresh calls, build each bark
    split's elements once, and a dict met with another plant starts over."""
    from pipeline.examples.generate import generate_plant

    plant = generate_plant("broadleaf", seed=2, size=3000)
    runs = [ClusterSettings(epsilon=0.02), ClusterSettings(epsilon=0.08),
            ClusterSettings(billboards=6, bark="billboard")]
    reuse: dict = {}
    for s in runs:
        _same_cloud(cluster_plant(plant, s, reuse=reuse), cluster_plant(plant, s))
    # auto bark splits alike at eps 0.02 and 0.08; the count search's billboard-bark split is one more
    assert len(reuse["elements"]) == 2
    other = generate_plant("broadleaf", seed=3, size=3000)
    _same_cloud(cluster_plant(other, runs[0], reuse=reuse), cluster_plant(other, runs[0]))
    assert reuse["plant"][0] is other.positions and len(reuse["elements"]) == 1


def test_split_curved_cards_splits_only_the_curved_ones():
    from pipeline.cluster.cards import split_curved_cards
    from renderer.synthetic import card_plant

    # cards 0-1: one flat leaf (coplanar halves, one flipped); cards 2-3: one leaf folded 60 deg;
    # card 4: bark (-1)
    t = np.radians(60.0)
    plant = card_plant([[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 3, 0], [3, 3, 3]],
                       [[0, 0, 1], [0, 0, -1], [0, 0, 1], [0, np.sin(t), np.cos(t)], [1, 0, 0]],
                       [[0, 1, 0]] * 5, (1.0, 1.0))
    groups = np.repeat(np.array([7, 7, 9, 9, -1]), 2)
    out = split_curved_cards(plant, groups, 22.5)
    assert np.array_equal(out[:4], groups[:4]) and np.array_equal(out[8:], groups[8:])
    assert len(np.unique(out[4:8])) == 4 and out[4:8].min() > groups.max()
    # within its bound a folded card stays whole
    assert np.array_equal(split_curved_cards(plant, groups, 35.0), groups)

