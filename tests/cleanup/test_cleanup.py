"""Cleanup on hand-made meshes: counts per operation, double-sided twins, slivers, non-manifold
fans, the area invariant and UV preservation; generated and real plants."""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline.cleanup.meshlab import CleanupSettings, cleanup_plant
from pipeline.errors import SettingsError
from pipeline.examples.generate import generate_plant
from pipeline.model import Material, Plant


def make(positions, faces, uvs=None, materials=None, face_material=None) -> Plant:
    positions = np.asarray(positions, float)
    faces = np.asarray(faces, np.int32)
    if uvs is None:  # distinct UVs per corner so that any mix-up shows
        uvs = np.random.default_rng(len(faces)).random((len(faces), 3, 2)).astype(np.float32)
    materials = materials or [Material("bark")]
    fm = np.zeros(len(faces), np.int32) if face_material is None else np.asarray(face_material, np.int32)
    return Plant("t", positions, faces, np.asarray(uvs, np.float32), fm, materials)


def leaf_material(name="leaf"):
    return Material(name, texture=np.zeros((2, 2, 4), np.uint8), alpha_mode="MASK", role="leaf",
                    transmittance=np.full(3, 0.1, np.float32))


def check_invariants(src: Plant, out: Plant):
    """Area equals the input minus what the report says was removed; every kept face keeps its
    corners' positions and exact UVs (matched back by position + UV)."""
    rep = out.cleanup_report
    removed = sum(op.get("area_removed_m2", 0.0) for op in rep["operations"].values())
    assert out.face_areas().sum() == pytest.approx(src.face_areas().sum() - removed, rel=1e-6, abs=1e-12)
    assert rep["area_check"]["ok"]
    key_src = {tuple(np.round(np.concatenate([src.positions[f].ravel(), uv.ravel()]), 9))
               for f, uv in zip(src.faces, src.uvs)}
    for f, uv in zip(out.faces, out.uvs):
        assert tuple(np.round(np.concatenate([out.positions[f].ravel(), uv.ravel()]), 9)) in key_src
    assert len(out.double_sided) == out.n_faces and len(out.leaf_id) == out.n_faces


def quad_split(offset=(0, 0, 0)):
    """A unit quad as two triangles with 6 vertices (each triangle its own copies)."""
    o = np.asarray(offset, float)
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 0], [1, 1, 0], [0, 1, 0]], float) + o
    return p, np.array([[0, 1, 2], [3, 4, 5]])


def test_duplicate_vertices_welded_uv_seam_kept():
    p, f = quad_split()
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0.5, 0], [1, 1], [0, 1]]], np.float32)  # seam at corner 0
    src = make(p, f, uvs)
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["merge_duplicate_vertices"]
    assert (op["vertices_before"], op["vertices_after"]) == (6, 4)
    assert out.n_vertices == 4 and out.n_faces == 2
    assert np.array_equal(out.uvs, uvs)  # the two UVs at the shared corner both survive
    check_invariants(src, out)


def test_unreferenced_vertices_removed():
    src = make([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [6, 6, 6]], [[0, 1, 2]])
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["remove_unreferenced_vertices"]
    assert (op["vertices_before"], op["vertices_after"]) == (5, 3)
    assert out.n_vertices == 3


def test_double_sided_twin_pair_becomes_one_flagged_face():
    p, f = quad_split()
    twin = f[:, ::-1] + 6  # reversed copies with their own vertices at the same positions
    mats = [leaf_material()]
    uv = np.random.default_rng(0).random((2, 3, 2)).astype(np.float32)
    src = make(np.concatenate([p, p]), np.concatenate([f, twin]), np.concatenate([uv, uv[:, ::-1]]), mats)
    assert not src.double_sided.any()
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["merge_double_sided_twins"]
    assert op["pairs_merged"] == 2 and (op["faces_before"], op["faces_after"]) == (4, 2)
    assert op["pairs_with_different_uvs"] == 0
    assert out.n_faces == 2 and out.double_sided.all()
    assert out.face_areas().sum() == pytest.approx(1.0)  # neither side lost, nothing doubled
    assert np.all(out.face_normals()[:, 2] > 0.99)  # the first-seen (front) side is kept
    assert np.array_equal(out.uvs, uv)
    check_invariants(src, out)
    # leaf card: both triangles of the quad are one leaf
    assert np.array_equal(out.leaf_id, [0, 0])


def test_twins_kept_when_disabled():
    p, f = quad_split()
    src = make(np.concatenate([p, p]), np.concatenate([f, f[:, ::-1] + 6]))
    out = cleanup_plant(src, CleanupSettings(merge_twins=False))
    assert out.n_faces == 4 and not out.double_sided.any()


def test_exact_duplicate_faces_removed_but_not_across_materials():
    p = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0]]
    # face 1: same vertices, rotated corner order (same orientation) -> duplicate
    src = make(p, [[0, 1, 2], [4, 5, 3], [0, 1, 2]], materials=[Material("a"), Material("b")],
               face_material=[0, 0, 1])
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["remove_duplicate_faces"]
    assert (op["faces_before"], op["faces_after"]) == (3, 2)
    assert sorted(out.face_material.tolist()) == [0, 1]
    check_invariants(src, out)


def test_slivers_and_degenerate_faces():
    p = [[0, 0, 0], [1, 0, 0], [0, 1, 0],  # good
         [0, 0, 1], [1, 0, 1], [2, 0, 1],  # collinear: zero area
         [0, 0, 2], [1, 0, 2], [1e-4, 1e-4, 2]]  # thin but real sliver (area 5e-5 m^2): kept
    f = [[0, 1, 2], [3, 4, 5], [6, 7, 8], [0, 0, 1]]  # last: repeated vertex
    src = make(p, f)
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["remove_zero_area_faces"]
    assert (op["faces_before"], op["faces_after"]) == (4, 2) and op["repeated_vertex"] == 1
    assert out.n_faces == 2
    assert out.face_areas().sum() == pytest.approx(0.5 + 0.5 * 1e-4)
    check_invariants(src, out)


def test_non_manifold_edge_fan_is_split_without_losing_faces():
    # three triangles on the edge (0,1): a non-manifold fan
    p = [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]]
    src = make(p, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["repair_non_manifold_edges"]
    assert op["edges_split"] == 1 and op["non_manifold_edges_before"] > 0 and op["non_manifold_edges_after"] == 0
    assert op["faces_detached"] == 1 and op["vertices_after"] == op["vertices_before"] + 2
    assert out.n_faces == 3
    check_invariants(src, out)


def test_non_manifold_vertex_bowtie_is_split():
    # two triangles touching only at vertex 0
    p = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]]
    src = make(p, [[0, 1, 2], [0, 3, 4]])
    out = cleanup_plant(src)
    op = out.cleanup_report["operations"]["repair_non_manifold_vertices"]
    assert op["non_manifold_vertices_before"] == 1 and op["non_manifold_vertices_after"] == 0
    assert out.n_vertices == 6 and out.n_faces == 2
    check_invariants(src, out)


def test_leaf_ids_per_card_and_material():
    p1, f1 = quad_split()
    p2, f2 = quad_split((0, 0, 5))  # a separate card
    p3, f3 = quad_split((1, 1, 0))  # touches card 1 at the corner (1, 1, 0)
    pos = np.concatenate([p1, p2, p3, p1 + [0, 0, 9]])
    faces = np.concatenate([f1, f2 + 6, f3 + 12, f1 + 18])
    mats = [leaf_material("a"), leaf_material("b"), Material("bark")]
    fm = [0, 0, 0, 0, 0, 0, 2, 2]
    out = cleanup_plant(make(pos, faces, materials=mats, face_material=fm))
    lid = out.leaf_id
    assert lid[0] == lid[1] == lid[4] == lid[5]  # card 1 and card 3 share a vertex: one leaf
    assert lid[2] == lid[3] != lid[0]
    assert np.all(lid[6:] == -1)
    assert out.cleanup_report["output"]["leaf_cards"] == 2
    # a different material at the shared corner separates the cards
    out = cleanup_plant(make(pos, faces, materials=mats, face_material=[0, 0, 0, 0, 1, 1, 2, 2]))
    assert out.leaf_id[4] != out.leaf_id[0]


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 40), st.floats(0.0, 0.5), st.floats(0.0, 0.5))
def test_area_invariant_random_soups(seed, n, dup_frac, twin_frac):
    """Random triangle soups on a coarse grid (shared vertices, fans) plus exact duplicates,
    reversed twins and degenerate faces: the area invariant and UV preservation always hold."""
    rng = np.random.default_rng(seed)
    grid = rng.integers(0, 4, (n * 3, 3)).astype(float) * 0.25
    f = np.arange(n * 3).reshape(n, 3)
    k_dup, k_twin = int(dup_frac * n), int(twin_frac * n)
    dups = f[rng.integers(0, n, k_dup)]
    twins = f[rng.integers(0, n, k_twin)][:, ::-1]
    faces = np.concatenate([f, np.roll(dups, 1, axis=1), twins])
    uv_all = rng.random((len(faces), 3, 2)).astype(np.float32)
    src = make(grid, faces, uv_all, [leaf_material()])
    if (src.face_areas() <= 0).all():
        return
    out = cleanup_plant(src)
    check_invariants(src, out)
    assert out.n_faces <= src.n_faces
    assert out.cleanup_report["topology_after"]["non_manifold_edges"] == 0


@pytest.mark.parametrize("kind", ["broadleaf", "grass"])
def test_generated_plants_survive_cleanup(kind):
    src = generate_plant(kind, 0, 5000)
    out = cleanup_plant(src)
    rep = out.cleanup_report
    assert out.n_faces == src.n_faces  # nothing degenerate or duplicated in our own plants
    assert rep["operations"]["merge_duplicate_vertices"]["vertices_after"] < src.n_vertices or kind == "grass"
    assert out.face_areas().sum() == pytest.approx(src.face_areas().sum(), rel=1e-9)
    assert np.array_equal(out.uvs, src.uvs)
    n_cards = src.is_leaf_face().sum() // (2 if kind != "grass" else 1)
    if kind != "grass":
        assert rep["output"]["leaf_cards"] == n_cards  # one id per leaf card (2 triangles)


def test_settings_validated():
    with pytest.raises(SettingsError):
        CleanupSettings(weld_tolerance=-1)
    with pytest.raises(SettingsError):
        CleanupSettings(zero_area_rel=float("nan"))


def test_willow_is_fast_and_keeps_its_surface(shared_plants):
    from pipeline.load.dispatch import load_plant

    path = shared_plants / "sapling_weeping_willow.glb"
    if not path.exists():
        pytest.skip("willow absent")
    t = time.perf_counter()
    src = load_plant(path)
    out = cleanup_plant(src)
    dt = time.perf_counter() - t
    rep = out.cleanup_report
    assert rep["area_check"]["ok"]
    assert rep["output"]["faces"] >= src.n_faces - 100
    assert rep["topology_after"]["non_manifold_edges"] == 0
    assert out.leaf_id.max() + 1 == rep["output"]["leaf_cards"] > 10000
    assert dt < 60.0  # ~2-5 s on this shared 2-core machine


def test_settings_refuse_a_bad_relative_weld():
    for bad in (-1e-7, float("nan"), 1e-2):
        with pytest.raises(SettingsError):
            CleanupSettings(weld_relative=bad)


def test_vertex_order_of_the_file_does_not_change_the_cleaned_mesh():
    """The same faces over a shuffled vertex list, and the same plant scaled by 1e-3, clean to the
    same arrays (vertices in the order the faces first use them), so per-vertex results line up."""
    from transfer_scenes import cards_plant

    plant = cards_plant(30, seed=5)
    perm = np.random.default_rng(1).permutation(plant.n_vertices)
    inv = np.argsort(perm)
    shuffled = dataclasses.replace(plant, positions=plant.positions[perm], faces=inv[plant.faces].astype(np.int32))
    a, b = cleanup_plant(plant), cleanup_plant(shuffled)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.positions, b.positions)
    small = cleanup_plant(dataclasses.replace(plant, positions=plant.positions * 1e-3))
    np.testing.assert_array_equal(a.faces, small.faces)
    first = np.full(a.n_vertices, a.faces.size)
    np.minimum.at(first, a.faces.ravel(), np.arange(a.faces.size))
    assert np.all(np.diff(first) > 0)
