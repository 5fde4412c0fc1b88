"""The transfer through files: rounding and rescaling of the coordinates (OBJ with 9 significant
digits) against the unmoved plant. Scale is exact (the local frame divides it out); translation
and rounding move the transfer only through the rays whose hit lies within the rounding of an
edge (each flips one of 64 rays of a vertex), so the change grows like sqrt(rounding), measured
in docs/transfer.md."""
import shutil

import numpy as np
import pytest

from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.load.dispatch import load_plant
from pipeline.model import Material, Plant
from pipeline.transfer import oracle
from pipeline.transfer import stage as transfer
from pipeline.transfer.rays import corner_position_ids
from pipeline.transfer.stage import TransferSettings, compute_transfer

SETTINGS = TransferSettings(samples=64, bands=3, seed=7, shadowing=True, translucency=True)


def rewrite_obj(src, dst_dir, transform):
    """Copy OBJ + MTL + textures to dst_dir with every 'v' line transformed, 9 digits."""
    lines = src.read_text().splitlines()
    for f in src.parent.iterdir():
        if f.suffix.lower() in (".mtl", ".png", ".jpg"):
            shutil.copy(f, dst_dir / f.name)
    out = []
    for line in lines:
        if line.startswith("v "):
            p = transform(np.array([float(x) for x in line.split()[1:4]]))
            line = "v %.9g %.9g %.9g" % tuple(p)
        out.append(line)
    path = dst_dir / src.name
    path.write_text("\n".join(out) + "\n")
    return path


def transfer_of(path):
    return compute_transfer(cleanup_plant(load_plant(path)), SETTINGS).coeffs


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


@pytest.mark.slow
def test_scale_through_files_is_exact_and_rounding_is_small(shared_plants, tmp_path):
    src = shared_plants / "aspen_small.obj"
    ref = transfer_of(src)
    outs = {}
    for name, tf in (("nine", lambda p: p), ("milli", lambda p: p * 1e-3), ("kilo", lambda p: p * 1e3)):
        d = tmp_path / name
        d.mkdir()
        outs[name] = transfer_of(rewrite_obj(src, d, tf))
    # 9 significant digits are relative: scaled files round alike, and the frame divides scale out
    np.testing.assert_allclose(outs["milli"], outs["nine"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(outs["kilo"], outs["nine"], rtol=0, atol=1e-6)
    # rounding to 9 digits (~1e-9 of the size) flips only a handful of edge rays
    assert rel_rms(outs["nine"], ref) < 2e-3


def perturbed(plant, rel, seed=0):
    """The plant with every vertex moved by ``rel`` of its diameter in a random direction; copies
    of one position (within the transfer's weld tolerance, pipeline/transfer/rays.py) move
    together: a perturbation of the geometry, not a tear of the mesh."""
    p = plant.positions.astype(np.float64)
    lo, hi = p.min(0), p.max(0)
    vid, _ = corner_position_ids((p - 0.5 * (lo + hi)) / (0.5 * np.linalg.norm(hi - lo)), plant.faces)
    noise = np.random.default_rng(seed).normal(size=(int(vid.max()) + 1, 3))
    noise /= np.linalg.norm(noise, axis=1, keepdims=True)
    out = load_plant(plant.source)
    out.positions = p + (noise * rel * plant.bounding_sphere_diameter())[vid]
    return out


def oracle_rays(plant, idx, frames=None):
    """Oracle hits of the +n rays of vertices ``idx``; ``frames`` (P, 3, 3) replace the plant's
    own sample frames (so two plants can be traced along the same directions)."""
    st = TransferSettings(samples=64, seed=7)
    sc = transfer.prepare_scene(plant, st)
    pts = transfer.sample_points(plant, sc, st)
    batch = transfer.point_batch(sc, pts, st, transfer.ray_sets(st))
    if frames is not None:
        batch.frames = frames
    o, d = batch.hemisphere(idx, 0, batch.sets.full)
    # fragile at the perturbation's reach
    return (oracle.trace(oracle.oracle_scene(sc, sc.corners), o, d, batch.skip[idx], oracle.PERTURBATION_1E6),
            batch.frames)


@pytest.mark.slow
def test_a_perturbation_flips_only_rays_at_an_edge(shared_plants):
    """Move the aspen's vertices by 1e-6 of its diameter and trace the same rays (same points,
    same directions) with the oracle: the rays that change are few, and every one of them lies
    within the perturbation's reach of a triangle edge, a texel edge of the alpha mask where the
    cut changes, a tie or the origin in one of the two plants. (The directions themselves turn
    with the vertex normal, by about the perturbation over the size of a leaf card, ~5e-4 rad
    here; that moves far hits by texels and is the Monte Carlo estimator's own sensitivity,
    measured in docs/transfer.md, not the rays'.)"""
    a = cleanup_plant(load_plant(shared_plants / "aspen_small.obj"))
    b = cleanup_plant(perturbed(load_plant(shared_plants / "aspen_small.obj"), 1e-6))
    assert a.n_vertices == b.n_vertices
    idx = np.sort(np.random.default_rng(1).choice(a.n_vertices, 150, replace=False))
    ra, frames = oracle_rays(a, idx)
    rb, _ = oracle_rays(b, idx, frames)
    flip = ra.occluded != rb.occluded
    assert 0.2 < ra.occluded.mean() < 0.9
    assert flip.mean() < 0.01
    unexplained = flip & (ra.fragile == 0) & (rb.fragile == 0)
    assert unexplained.sum() == 0, (int(flip.sum()), int(unexplained.sum()))


def folded_card(scale=1.0) -> Plant:
    """A leaf card of two quads of opposite orientation side by side (its area-weighted normal sums
    to zero, as five cards of the flower bushes do) and an opaque square above, scaled by ``scale``."""
    p = np.array([[-.7, 0, -.3], [.1, 0, -.3], [.1, 0, .9], [-.7, 0, .9], [.9, 0, -.3], [.9, 0, .9],
                  [-.4, .3, -.4], [.4, .3, -.4], [.4, .3, .4], [-.4, .3, .4]], float) * scale
    # awkward coordinates: the two halves' areas round differently, the sum is rounding noise
    f = np.array([[0, 2, 1], [0, 3, 2], [1, 5, 2], [1, 4, 5], [6, 7, 8], [6, 8, 9], [6, 8, 7], [6, 9, 8]], np.int32)
    uv = np.zeros((len(f), 3, 2), np.float32)
    leaf = Material("leaf", role="leaf", double_sided=True, reflectance=np.array([0.1, 0.2, 0.05], np.float32),
                    transmittance=np.array([0.05, 0.15, 0.02], np.float32))
    plant = Plant("folded", p, f, uv, np.array([0, 0, 0, 0, 1, 1, 1, 1], np.int32), [leaf, Material("bark")])
    plant.leaf_id = np.array([0, 0, 0, 0, -1, -1, -1, -1], np.int32)
    return plant


def test_a_card_without_a_normal_gives_its_points_their_faces_normals():
    """The points of a card whose faces' normals cancel take their faces' own normals, so a
    rescaling by 1 + 1e-7 (a float32 rounding) leaves them where they were. (The card's summed
    normal is rounding noise: with it the flower bushes' points turned by up to 180 degrees and a
    glTF rewritten at 1e3 scale moved the transfer by 5.9e-2 relative RMS; measured in
    docs/transfer.md.)"""
    st = TransferSettings(samples=64, seed=7, extra_spacing=0.2)
    normals = []
    for scale in (1.0, 1.0 + 1e-7):
        plant = folded_card(scale)
        sc = transfer.prepare_scene(plant, st)
        pts = transfer.sample_points(plant, sc, st)
        normals.append(pts.normal / np.linalg.norm(pts.normal, axis=1, keepdims=True))
        fn = plant.face_normals()
    on_leaf = np.nonzero(np.isin(pts.src, [0, 1, 2, 3]))[0]
    assert len(on_leaf) >= 4
    np.testing.assert_allclose(normals[1], normals[0], atol=1e-6)
    np.testing.assert_allclose(normals[0][on_leaf], fn[pts.src[on_leaf]], atol=1e-9)
