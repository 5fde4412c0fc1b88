"""Issue 11 property-based tests (hypothesis) on random triangle soups and random rotations:

* cleanup keeps the surface: output area = input area - what it reports removing, never more;
  every kept face keeps its exact corners and UVs;
* cluster assigns every face exactly once, and every billboard holds its faces within the
  error bound (measured here independently), at any scale, position and rotation;
* transfer is finite and bounded on any soup, and (unshadowed) rotates exactly with the plant.

Soups mix real triangles, zero-area ones (repeated and collinear vertices), exact duplicates,
reversed twins, coincident vertices and non-manifold fans: what broken plant files contain.
Examples are few (max_examples 10-20) and small so the module runs in well under a minute.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.errors import InputError
from pipeline.model import DEFAULT_LEAF_REFLECTANCE, DEFAULT_LEAF_TRANSMITTANCE, Material, Plant
from pipeline.sh import sh_basis
from pipeline.transfer.stage import TransferSettings, compute_transfer
from pipeline.sh import rotate_sh

FAST = settings(max_examples=15, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _materials():
    leaf = Material("leaf", role="leaf", double_sided=True,
                    reflectance=np.array(DEFAULT_LEAF_REFLECTANCE, np.float32),
                    transmittance=np.array(DEFAULT_LEAF_TRANSMITTANCE, np.float32))
    return [leaf, Material("bark")]


@st.composite
def soups(draw, max_vertices=24, max_faces=40):
    """A random Plant: vertices on a coarse grid (so coincidences happen) scaled and moved,
    faces drawn from them plus injected degenerate faces, duplicates and reversed twins."""
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    nv = draw(st.integers(3, max_vertices))
    nf = draw(st.integers(1, max_faces))
    scale = 10.0 ** draw(st.integers(-3, 3))
    offset = draw(st.sampled_from([0.0, 1.0, 1e4])) * rng.normal(size=3)
    pos = rng.integers(-4, 5, size=(nv, 3)) / 4.0 + rng.normal(scale=0.05, size=(nv, 3)) * draw(st.booleans())
    pos = pos * scale + offset
    faces = np.stack([rng.choice(nv, 3, replace=False) for _ in range(nf)])
    extra = []
    if draw(st.booleans()):  # a repeated-vertex face
        extra.append([faces[0, 0], faces[0, 0], faces[0, 1]])
    if draw(st.booleans()) and nf > 1:  # exact duplicate and reversed twin
        extra += [faces[1].tolist(), faces[1, ::-1].tolist()]
    if draw(st.booleans()) and nv >= 6:  # fan of four faces on one edge (non-manifold)
        extra += [[0, 1, k] for k in range(2, 6)]
    if extra:
        faces = np.concatenate([faces, np.array(extra)])
    f = len(faces)
    uvs = rng.random((f, 3, 2)).astype(np.float32)
    fm = rng.integers(0, 2, f).astype(np.int32)
    return Plant("soup", pos.astype(np.float64), faces.astype(np.int32), uvs, fm, _materials())


def random_rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def rotated(plant: Plant, rot: np.ndarray) -> Plant:
    c = plant.positions.mean(0)
    return Plant(plant.name, (plant.positions - c) @ rot.T + c, plant.faces.copy(), plant.uvs.copy(),
                 plant.face_material.copy(), plant.materials, double_sided=plant.double_sided.copy(),
                 leaf_id=plant.leaf_id.copy())


def clean_or_none(plant):
    try:
        return cleanup_plant(plant)
    except InputError:
        # only allowed when nothing but degenerate faces is left
        assert plant.face_areas().max() <= 1e-14 * plant.bounding_sphere_diameter() ** 2 * 10
        return None


def corner_key(positions, faces, uvs):
    """Set of (corner positions, corner UVs) per face, as exact bytes."""
    p = positions[faces]
    return {(p[i].tobytes(), uvs[i].tobytes()) for i in range(len(faces))}


# ---------------------------------------------------------------------------------------------
# cleanup


@FAST
@given(soups())
def test_cleanup_keeps_area_and_exact_corners(plant):
    out = clean_or_none(plant)
    if out is None:
        return
    rep = out.cleanup_report
    a_in = plant.face_areas().sum()
    a_out = out.face_areas().sum()
    removed = sum(op.get("area_removed_m2", 0.0) for op in rep["operations"].values())
    assert a_out <= a_in * (1 + 1e-9) + 1e-300
    assert a_out == pytest.approx(a_in - removed, rel=1e-6, abs=1e-12 * a_in)
    assert rep["area_check"]["ok"]
    # every kept face is an input face: same corner positions (in order) and the same UVs
    src = corner_key(plant.positions, plant.faces, plant.uvs)
    assert corner_key(out.positions, out.faces, out.uvs) <= src
    assert np.all(np.isfinite(out.positions))
    assert out.cleanup_report["topology_after"]["non_manifold_edges"] == 0


# ---------------------------------------------------------------------------------------------
# cluster


def check_cloud(plant, cloud):
    owned = np.concatenate([b.faces for b in cloud.billboards] + [cloud.bark_faces]).astype(np.int64)
    assert np.array_equal(np.sort(owned), np.arange(plant.n_faces)), "face lost or carried twice"
    diam = plant.bounding_sphere_diameter()
    eps = cloud.epsilon * diam
    leaf = plant.is_leaf_face()
    for i, b in enumerate(cloud.billboards):
        d = np.abs(plant.positions[plant.faces[b.faces]].reshape(-1, 3) @ b.normal - b.offset).max()
        assert np.isfinite(d) and np.all(np.isfinite(b.origin)) and np.all(b.size > 0)
        assert d <= b.max_error + 1e-9 * diam, "reported error is below the real one"
        if i in cloud.stats["oversize"]:
            # only a leaf card (never split) thicker than the bound may exceed it
            assert leaf[b.faces].any(), "a bark-only billboard exceeds the bound"
        else:
            assert d <= eps * (1 + 1e-9) + 1e-12 * diam, (d, eps)


@FAST
@given(soups(), st.sampled_from([0.01, 0.05, 0.2]), st.sampled_from(["greedy", "kmeans"]),
       st.integers(0, 1000))
def test_cluster_assigns_every_face_within_the_bound(plant, eps, method, rot_seed):
    out = clean_or_none(plant)
    if out is None:
        return
    for p in (out, rotated(out, random_rotation(rot_seed))):
        check_cloud(p, cluster_plant(p, ClusterSettings(epsilon=eps, method=method, bark="billboard")))


@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(soups(), st.integers(0, 1000))
def test_cluster_with_bark_meshes_and_a_billboard_count(plant, rot_seed):
    out = clean_or_none(plant)
    if out is None:
        return
    p = rotated(out, random_rotation(rot_seed))
    check_cloud(p, cluster_plant(p, ClusterSettings(bark="auto")))
    cloud = cluster_plant(p, ClusterSettings(billboards=3, bark="billboard"))
    check_cloud(p, cloud)


# ---------------------------------------------------------------------------------------------
# transfer


def _ymax(bands):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.abs(sh_basis(d, bands)).max(0) * 1.0001


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(soups(max_vertices=16, max_faces=24), st.sampled_from([2, 3]), st.sampled_from([1, 16]),
       st.booleans(), st.integers(0, 1000))
def test_transfer_finite_and_bounded(plant, bands, samples, extra_points, rot_seed):
    out = clean_or_none(plant)
    if out is None:
        return
    p = rotated(out, random_rotation(rot_seed))
    tr = compute_transfer(p, TransferSettings(samples=samples, bands=bands, extra_points=extra_points))
    c = tr.coeffs
    assert c.shape[0] == p.n_vertices and c.shape[3] == bands * bands
    assert np.all(np.isfinite(c))
    ratio = float(np.max(np.asarray(DEFAULT_LEAF_TRANSMITTANCE) / np.asarray(DEFAULT_LEAF_REFLECTANCE)))
    bound = (1 + ratio) * _ymax(bands)
    if extra_points:
        # vertex values are then a least-squares fit to the vertex and card-interior points,
        # which may overshoot the per-point bound, and go below 0, by a fraction of it
        # (1 sample: measured up to 9 %; see test_hard_cases.test_transfer_finite_and_bounded)
        assert np.all(np.abs(c) <= 1.25 * bound + 1e-6)
        assert c[..., 0].min() >= -0.25 * bound[0]
    else:
        # each vertex value is one Monte Carlo point estimate: |T_c| <= (1 + tau/rho) max|Y_c|
        # (visibility in [0, 1]) and the DC term, an integral of visibility, is >= 0
        assert np.all(np.abs(c) <= bound + 1e-6)
        assert c[..., 0].min() >= -1e-6


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(soups(max_vertices=16, max_faces=24), st.integers(0, 1000))
def test_unshadowed_transfer_rotates_with_the_plant(plant, rot_seed):
    """T'(w) = T(R^T w) for the plant rotated by R: the coefficients rotate by the SH rotation."""
    out = clean_or_none(plant)
    if out is None:
        return
    rot = random_rotation(rot_seed)
    s = TransferSettings(samples=8, bands=3, shadowing=False, extra_points=False)
    a = compute_transfer(out, s).coeffs.astype(np.float64)
    b = compute_transfer(rotated(out, rot), s).coeffs.astype(np.float64)
    want = rotate_sh(a, rot)
    scale = max(np.abs(a).max(), 1e-12)
    assert np.abs(b - want).max() <= 2e-4 * scale
