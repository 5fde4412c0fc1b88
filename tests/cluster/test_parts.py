"""Separate plants in one asset (pipeline.cluster.parts): each is clustered with the error bound
of its own size, as if baked alone; a single plant is one part and its cloud does not change."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.cluster.parts import PART_JOIN, PART_LINK, face_parts
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.examples.generate import generate_plant
from tests.cluster.test_cluster import check_cloud


def _moved(plant, scale=1.0, shift=(0.0, 0.0, 0.0)):
    return dataclasses.replace(plant, positions=np.asarray(plant.positions) * scale + np.asarray(shift))


def merge(a, b):
    """Two plants with the same materials as one (b's leaf ids after a's)."""
    lid_b = np.where(b.leaf_id >= 0, b.leaf_id + int(a.leaf_id.max()) + 1, -1)
    cat = np.concatenate
    return dataclasses.replace(a, positions=cat([a.positions, b.positions]), faces=cat([a.faces, b.faces + a.n_vertices]),
                               uvs=cat([a.uvs, b.uvs]), face_material=cat([a.face_material, b.face_material]),
                               double_sided=cat([a.double_sided, b.double_sided]), leaf_id=cat([a.leaf_id, lid_b]).astype(np.int32))


@pytest.fixture(scope="module")
def bush():
    from pipeline.cleanup.meshlab import cleanup_plant

    return cleanup_plant(generate_plant("broadleaf", seed=3, size=1500))


def _group(bush):
    """The bush, and a copy at half its size three diameters away (x)."""
    d = bush.bounding_sphere_diameter()
    return merge(bush, _moved(bush, 0.5, (3.0 * d, 0.0, 0.0)))


def test_a_plant_is_one_part_and_two_apart_are_two(bush):
    labels, diam, _ = face_parts(bush.positions, bush.faces, bush.bounding_sphere_diameter())
    assert len(diam) == 1 and np.all(labels == 0)
    assert diam[0] == pytest.approx(bush.bounding_sphere_diameter(), rel=1e-9)
    group = _group(bush)
    labels, diam, _ = face_parts(group.positions, group.faces, group.bounding_sphere_diameter())
    assert len(diam) == 2
    assert np.array_equal(labels, np.repeat([0, 1], bush.n_faces))
    assert diam == pytest.approx([bush.bounding_sphere_diameter(), 0.5 * bush.bounding_sphere_diameter()], rel=1e-9)


def test_a_gap_under_the_link_joins_and_over_it_separates(bush):
    """The bush and a half-size copy: inside the bush's crown (its centre on the bush's), one
    part; beside it, over three cells of the group's grid away, two."""
    lo, hi = bush.bounds()
    d = bush.bounding_sphere_diameter()
    c = 0.5 * (lo + hi)
    beside = np.array([float(hi[0]) + 3.0 * PART_LINK * 2 * d - 0.5 * float(lo[0]), 0.0, 0.0])
    for shift, parts in ((0.5 * c, 1), (beside, 2)):
        group = merge(bush, _moved(bush, 0.5, shift))
        _, diam, _ = face_parts(group.positions, group.faces, group.bounding_sphere_diameter())
        assert len(diam) == parts, gap


def test_parts_of_half_the_asset_or_more_are_searched_together(bush):
    """Two equal copies well apart are each over PART_JOIN of the pair's diameter: one part,
    clustered as before (a coplanar pair keeps its shared planes)."""
    lo, hi = bush.bounds()
    group = merge(bush, _moved(bush, 1.0, (1.5 * float(hi[0] - lo[0]), 0, 0)))
    d = group.bounding_sphere_diameter()
    _, diam, _ = face_parts(group.positions, group.faces, d, link=PART_LINK)
    assert len(diam) == 1 and diam[0] == pytest.approx(d, rel=1e-9)
    raw_labels, raw_diam, _ = face_parts(group.positions, group.faces, d, link=PART_LINK, join=1.1)
    assert len(raw_diam) == 2 and np.all(raw_diam >= PART_JOIN * d)


def test_a_single_plant_clusters_as_before(bush):
    a = cluster_plant(bush, ClusterSettings())
    b = cluster_plant(bush, ClusterSettings(per_part=False))
    assert a.stats["parts"] == 1
    assert len(a.billboards) == len(b.billboards)
    for x, y in zip(a.billboards, b.billboards):
        assert np.array_equal(x.faces, y.faces)
        assert np.allclose(x.normal, y.normal) and x.max_error == y.max_error


def test_each_plant_of_a_group_gets_its_own_bound(bush):
    """Oracle: the bush baked alone. In the group, its half-size copy far away used to be
    flattened with the group's bound (3.4x its own); now every billboard carries faces of one
    part, within epsilon times that part's diameter, and each (the copy too: the bound scales
    with it) gets about as many billboards as the bush alone."""
    eps = 0.02
    alone = cluster_plant(bush, ClusterSettings(epsilon=eps))
    group = _group(bush)
    cloud = cluster_plant(group, ClusterSettings(epsilon=eps))
    check_cloud(group, cloud, eps)
    assert cloud.stats["parts"] == 2
    d = bush.bounding_sphere_diameter()
    assert cloud.stats["epsilon_m_parts"] == pytest.approx([eps * d, eps * 0.5 * d], rel=1e-9)
    part_of = np.repeat([0, 1], bush.n_faces)
    counts = [0, 0]
    for b in cloud.billboards:
        p = np.unique(part_of[b.faces])
        assert len(p) == 1
        counts[p[0]] += 1
        assert b.max_error <= eps * d * (0.5 if p[0] else 1.0) * (1 + 1e-9)
    n = len(alone.billboards)
    # not exactly n: the bark's weld tolerance is relative to the whole asset, so a few twig
    # faces are kept as mesh or billboarded differently (51 alone, 49 and 49 here)
    assert all(abs(c - n) <= max(2, 0.1 * n) for c in counts), (counts, n)
    whole = cluster_plant(group, ClusterSettings(epsilon=eps, per_part=False))
    assert whole.stats["parts"] == 1
    far = [b for b in whole.billboards if np.all(part_of[b.faces] == 1)]
    assert max(b.max_error for b in far) > eps * 0.5 * d  # what the per-part bound fixes
