"""Issue 11 invariants, through files and every stage that feeds the light:

* the transfer (and the baked SH atlas) is unchanged, within 1e-3 relative, when the plant file
  is translated by 1e4 m or uniformly scaled by 1e-3 ... 1e3;
* rotating the plant and the lighting together leaves the relit values unchanged (exactly for
  the analytic unshadowed transfer, within Monte Carlo noise when shadowed, and in the renderer
  for a rotated instance under rotated lighting seen by the rotated camera);
* clustering is deterministic and independent of the face (and vertex) order of the file.

(tests/test_transfer.py checks translation/scale on in-memory plants; here the loader's number
parsing and the cleanup's welding are in the loop too.)
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import hardcases as H
from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.load.dispatch import load_plant
from pipeline.sh import sh_basis
from pipeline.transfer.stage import TransferSettings, compute_transfer
from pipeline.sh import rotate_sh
from renderer.sky_sh import daylight_lighting

SETTINGS = TransferSettings(samples=64, bands=3)


def rel(a, b) -> float:
    """Relative RMS difference ||a - b|| / ||b||."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300))


def plant_file(folder, name, transform=lambda p: p, n_cards=8, seed=30, suffix=".obj"):
    spec = H.base_plant(n_cards, seed=seed)
    spec.positions = transform(spec.positions)
    return H.write_mesh(spec, folder / f"{name}{suffix}")


def cleaned(path):
    return cleanup_plant(load_plant(path))


def random_rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("inv_ref")
    return H.run_stages(plant_file(d, "ref"), d, transfer={"samples": 64})


# ---------------------------------------------------------------------------------------------
# translation and scale


@pytest.mark.parametrize("offset,scale", [
    ((1e4, 0.0, 0.0), 1.0), ((-1e4, 1e4, 1e4), 1.0),
    (0.0, 1e-3), (0.0, 1e-2), (0.0, 1e-1), (0.0, 10.0), (0.0, 1e2), (0.0, 1e3),
    ((1e4, 0.0, -1e4), 1e-3),
], ids=lambda v: str(v))
def test_transfer_unchanged_by_translation_and_scale(offset, scale, reference, tmp_path):
    off = np.asarray(offset, np.float64)
    path = plant_file(tmp_path, "moved", lambda p: p * scale + off)
    moved = cleaned(path)
    ref = reference.plant
    np.testing.assert_array_equal(moved.faces, ref.faces)
    ts = TransferSettings.from_plan(reference.plan, **{**H.FAST_TRANSFER, "samples": 64})
    got = compute_transfer(moved, ts).coeffs
    assert got.shape == reference.transfer.coeffs.shape
    assert rel(got, reference.transfer.coeffs) < 1e-3


@pytest.mark.parametrize("offset,scale", [
    ((1e4, 0.0, 0.0), 1.0), (0.0, 1e-3), (0.0, 1e-2), (0.0, 1e3), ((-1e4, 1e4, 0.0), 1e-2),
], ids=["t1e4", "s1e-3", "s1e-2", "s1e3", "t1e4_s1e-2"])
@pytest.mark.parametrize("method", ["greedy", "kmeans"])
def test_cloud_unchanged_by_translation_and_scale(offset, scale, method, reference, tmp_path):
    """epsilon is relative to the plant's size: a moved or rescaled plant gets the same
    billboards (same faces, same planes, sizes scaled) -- flat cards stay exact planes."""
    off = np.asarray(offset, np.float64)
    moved = cleaned(plant_file(tmp_path, "moved", lambda p: p * scale + off))
    s = ClusterSettings(method=method)
    ref = cluster_plant(reference.plant, s)
    got = cluster_plant(moved, s)
    # the same billboards (compared as a set: k-means may list them in another order)
    by_faces = {tuple(b.faces.tolist()): b for b in ref.billboards}
    assert sorted(by_faces) == sorted(tuple(b.faces.tolist()) for b in got.billboards)
    for a in got.billboards:
        b = by_faces[tuple(a.faces.tolist())]
        # float64 rounding of coordinates 1e4 m out on a 1 cm plant is ~1e-9 of its size
        np.testing.assert_allclose(a.normal, b.normal, rtol=0, atol=1e-6)
        np.testing.assert_allclose(a.size / scale, b.size, rtol=1e-6)
    assert got.stats["max_error"] == pytest.approx(ref.stats["max_error"], abs=1e-6)


@pytest.mark.parametrize("offset,scale", [((1e4, 0.0, 0.0), 1.0), (0.0, 1e-3), (0.0, 1e3)],
                         ids=["t1e4", "s1e-3", "s1e3"])
def test_baked_sh_atlas_unchanged_by_translation_and_scale(offset, scale, reference, tmp_path):
    """The bake rasterises the same billboards into the same texels (density follows the
    scale), so the SH atlas is the same image -- up to the supersamples that land exactly on
    a leaf-texture texel boundary (card, rectangle and texture grids are aligned here, so a
    1e-12 rounding difference flips whole sample rows of the nearest-texel alpha lookup;
    measured at 1e4 m and at x1e3: 1.3 % of the texels, 0.7 % RMS of the SH)."""
    off = np.asarray(offset, np.float64)
    out = H.run_stages(plant_file(tmp_path, "moved", lambda p: p * scale + off), tmp_path,
                       until="bake", transfer={"samples": 64})
    assert len(out.cloud.billboards) == len(reference.cloud.billboards)
    a, b = out.baked.atlases, reference.baked.atlases
    assert [x.size for x in a] == [x.size for x in b]
    assert out.baked.texels_per_meter * scale == pytest.approx(reference.baked.texels_per_meter, rel=1e-9)
    for x, y in zip(a, b):
        for side in range(len(y.sh)):
            assert rel(x.sh[side][0], y.sh[side][0]) < 2e-2
        assert np.mean(np.abs(x.color[0][..., 3] - y.color[0][..., 3]) > 1e-6) < 0.03


# ---------------------------------------------------------------------------------------------
# rotation of plant and lighting together


def relit(coeffs, sky, sun_dir, sun_e, bands):
    """(V, S, K) relit value: sky term sum_c L[k, c] T[..., k, c] + sun term E T(w_sun)."""
    c = bands * bands
    t = np.asarray(coeffs, np.float64)
    k = t.shape[2]
    sky_k = sky[:k, :c] if k == 3 else sky[1:2, :c]
    y = sh_basis(np.asarray(sun_dir, np.float64)[None], bands)[0]
    return np.einsum("vskc,kc->vsk", t, sky_k) + sun_e * np.einsum("vskc,c->vsk", t, y)


def _rotated_case(tmp_path, seed, **transfer):
    rot = random_rotation(seed)
    base = cleaned(plant_file(tmp_path, "base"))
    turned = cleaned(plant_file(tmp_path, "turned", lambda p: p @ rot.T))
    np.testing.assert_array_equal(base.faces, turned.faces)
    s = TransferSettings(**{"samples": 256, "bands": 3, **transfer})
    lt = daylight_lighting(time="10:00")
    sky = lt.sky_for(3)
    args = (sky, lt.sun_direction, 50.0, 3)
    rot_args = (rotate_sh(sky, rot), rot @ lt.sun_direction, 50.0, 3)
    return base, turned, s, args, rot_args


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_unshadowed_relit_values_exactly_rotation_invariant(seed, tmp_path):
    base, turned, s, args, rot_args = _rotated_case(tmp_path, seed, shadowing=False)
    a = relit(compute_transfer(base, s).coeffs, *args)
    b = relit(compute_transfer(turned, s).coeffs, *rot_args)
    assert rel(b, a) < 1e-4


@pytest.mark.parametrize("seed", [4, 5])
def test_shadowed_relit_values_rotation_invariant_within_noise(seed, tmp_path):
    """Rotating plant + sky + sun changes the relit values no more than changing the Monte
    Carlo seed does (the sample frames are not rotated with the plant, so the noise differs)."""
    base, turned, s, args, rot_args = _rotated_case(tmp_path, seed)
    a = relit(compute_transfer(base, s).coeffs, *args)
    a2 = relit(compute_transfer(base, dataclasses.replace(s, seed=99)).coeffs, *args)
    b = relit(compute_transfer(turned, s).coeffs, *rot_args)
    noise = rel(a2, a)
    assert 0 < noise < 0.1
    assert rel(b, a) < 2.0 * noise + 1e-4, (rel(b, a), noise)


def test_rendered_instance_rotated_with_lighting_and_camera_looks_the_same(reference, renderer):
    """The renderer rotates the sky SH and the sun into each instance's frame: an instance
    rotated by R, lit by the rotated sky and sun and seen by the rotated camera, must give the
    picture of the unrotated asset (up to shadow-map resampling)."""
    from renderer.camera import Camera, orbit_camera
    from renderer.render import RenderSettings
    from renderer.scene import Scene, load_asset_prototype

    usda = reference.usda
    proto = load_asset_prototype(usda)
    lt = daylight_lighting(time="10:00")
    # a rotation that keeps the sun well above the world horizon (below it the sun is off by
    # design, which would not be a rotation of the same lighting)
    rot = next(r for r in map(random_rotation, range(7, 100)) if (r @ lt.sun_direction)[1] > 0.3)
    m = np.eye(4)
    m[:3, :3] = rot
    lt_rot = daylight_lighting(time="10:00")
    lt_rot.sky_sh = rotate_sh(lt.sky_sh, rot)
    lt_rot.sun_direction = rot @ lt.sun_direction
    cam = orbit_camera(proto.bounds, 30, 20)
    inv = np.linalg.inv(m)
    cam_rot = Camera(cam.view @ inv, cam.proj, rot @ cam.eye, cam.near, cam.far, cam.fov_deg, cam.aspect)
    assert lt.has_sun and lt_rot.has_sun
    st = RenderSettings(96, 96, msaa=0, shadow_size=1024, background=False)
    for lod in ("billboards", "original"):
        st.lod = lod
        a = renderer.render(Scene([proto], [np.eye(4)[None]]), lt, cam, st).linear
        b = renderer.render(Scene([proto], [m[None]]), lt_rot, cam_rot, st).linear
        assert np.isfinite(b).all()
        cov = (a[..., 3] > 0.99) & (b[..., 3] > 0.99)
        assert np.abs(a[..., 3] - b[..., 3]).mean() < 0.01, lod
        ya, yb = a[..., :3][cov].sum(1), b[..., :3][cov].sum(1)
        assert abs(yb.mean() / ya.mean() - 1) < 0.03, lod
        assert np.median(np.abs(yb - ya) / np.maximum(ya, 1e-6)) < 0.05, lod


# ---------------------------------------------------------------------------------------------
# clustering: deterministic, independent of the file's face order


def _cloud_key(plant, cloud):
    """Billboards as (sorted face keys, normal, size) with faces named by their rounded corner
    positions (so two files listing the faces in different orders compare equal)."""
    pts = np.round(plant.positions[plant.faces], 9)
    keys = [tuple(sorted(map(tuple, tri.tolist()))) for tri in pts]
    out = []
    for b in cloud.billboards:
        out.append((tuple(sorted(keys[f] for f in b.faces)), np.round(b.normal, 9).tolist(),
                    np.round(b.size, 9).tolist(), round(float(b.max_error), 12)))
    bark = tuple(sorted(keys[f] for f in cloud.bark_faces))
    return out, bark


@pytest.mark.parametrize("method", ["greedy", "kmeans"])
def test_clustering_deterministic_and_independent_of_face_order(method, tmp_path):
    spec = H.base_plant(30, seed=31)
    rng = np.random.default_rng(5)
    fperm = rng.permutation(len(spec.faces))
    vperm = rng.permutation(len(spec.positions))
    inv_v = np.argsort(vperm)
    shuffled = H.MeshSpec(spec.positions[vperm], inv_v[spec.faces[fperm]], spec.uvs[fperm],
                          spec.face_material[fperm], spec.materials)
    a_path = H.write_obj(spec, tmp_path / "a.obj")
    b_path = H.write_obj(shuffled, tmp_path / "b.obj")
    s = ClusterSettings(method=method)
    pa, pb = cleaned(a_path), cleaned(b_path)
    ca1, ca2, cb = cluster_plant(pa, s), cluster_plant(cleaned(a_path), s), cluster_plant(pb, s)
    assert len(ca1.billboards) > 3
    # deterministic: the same file twice gives the identical cloud, in the same order
    assert _cloud_key(pa, ca1) == _cloud_key(pa, ca2)
    for x, y in zip(ca1.billboards, ca2.billboards):
        assert np.array_equal(x.faces, y.faces) and np.array_equal(x.origin, y.origin)
    # independent of the face order: the same billboards carrying the same faces
    ka, kb = _cloud_key(pa, ca1), _cloud_key(pb, cb)
    assert ka[1] == kb[1]
    assert sorted(ka[0]) == sorted(kb[0])
    assert ka[0] == kb[0], "same billboards, but listed in another order"
