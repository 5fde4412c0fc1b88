"""Point 3 of the fidelity issue: self-shadowing of alpha-cut needle cards on a generated conifer,
in glTF and OBJ (the two UV conventions). Oracles: a brute-force ray cast in numpy (Moller-Trumbore
against every triangle, the alpha test at every hit, nearest texel) for the visibility the
transfer kernels compute; the transfer computed at the needle points themselves for what the
per-vertex transfer interpolates there."""
import numpy as np
import pytest

from pipeline import sh
from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.examples.generate import write_example
from pipeline.load.dispatch import load_plant
from pipeline.transfer.covered import covered_layout
from pipeline.transfer.stage import TransferSettings, compute_transfer, transfer_at_points


def brute_force_visibility(plant, origin, normal, skip, rays, rng):
    """Cosine-weighted fraction of directions about ``normal`` from ``origin`` that leave the plant
    (no alpha-test-passing hit with t > 0, face ``skip`` excluded)."""
    a, b = rng.random(rays), rng.random(rays)
    t1 = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(normal, t1)
    d = ((np.sqrt(a) * np.cos(2 * np.pi * b))[:, None] * t1 + (np.sqrt(a) * np.sin(2 * np.pi * b))[:, None] * t2
         + np.sqrt(1 - a)[:, None] * normal)
    tri = plant.positions[plant.faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(d[:, None, :], e2[None])
    det = np.einsum("rfk,fk->rf", pv, e1)
    inv = 1.0 / np.where(np.abs(det) < 1e-14, np.inf, det)
    tv = origin - tri[:, 0]
    u = np.einsum("fk,rfk->rf", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = np.einsum("fk,rk->rf", qv, d) * inv
    t = np.einsum("fk,fk->f", qv, e2)[None] * inv
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-7)
    hit[:, skip] = False
    r_i, f_i = np.nonzero(hit)
    bu, bv = u[r_i, f_i], v[r_i, f_i]
    uvs = plant.uvs[f_i]
    huv = (1 - bu - bv)[:, None] * uvs[:, 0] + bu[:, None] * uvs[:, 1] + bv[:, None] * uvs[:, 2]
    fm = np.asarray(plant.face_material)[f_i]
    opaque = np.zeros(len(r_i), bool)
    for mi, m in enumerate(plant.materials):
        opaque[fm == mi] = m.opaque_at(huv[fm == mi])
    blocked = np.zeros(rays, bool)
    np.logical_or.at(blocked, r_i[opaque], True)
    return float(1.0 - blocked.mean())


@pytest.fixture(scope="module", params=["glb", "obj"])
def conifer(request, tmp_path_factory):
    path = write_example("conifer", tmp_path_factory.mktemp("conifer") / f"c.{request.param}", seed=2, size=1200)
    plant = cleanup_plant(load_plant(path))
    lay = covered_layout(plant, plant.face_areas())
    rng = np.random.default_rng(5)
    sel = rng.choice(len(lay.face), 20, replace=False)
    f, b = lay.face[sel], lay.bary[sel]
    pos = np.einsum("nj,njd->nd", b, plant.positions[plant.faces[f]])
    nrm = plant.face_normals()[f]
    return plant, f, b, pos, nrm


def test_needle_visibility_matches_a_brute_force_cast(conifer):
    plant, f, b, pos, nrm = conifer
    assert any(m.role == "leaf" and m.alpha_tested for m in plant.materials)
    rng = np.random.default_rng(0)
    bf = np.array([brute_force_visibility(plant, p, n, fi, 384, rng) for p, n, fi in zip(pos, nrm, f)])
    st = TransferSettings(samples=2048, interreflection=False, bounces=0, translucency=False)
    t = transfer_at_points(plant, pos, nrm, st, faces=f)
    vis = t[:, 0, 0, 0] / sh.clamped_cosine_coeffs(np.array([[0, 0, 1.0]]), 3)[0, 0]
    assert bf.mean() > 0.2
    assert abs(vis.mean() / bf.mean() - 1) < 0.05, (vis.mean(), bf.mean())
    assert np.abs(vis - bf).max() < 0.12, np.abs(vis - bf).max()


def test_needle_transfer_is_sampled_where_the_needles_are(conifer):
    # the per-vertex transfer, interpolated at the needles as the bake does, against the transfer
    # at those points: the needle cards' corners (at the twig, inside the branch) must not set it
    plant, f, b, pos, nrm = conifer
    st = TransferSettings(samples=1024, interreflection=False, bounces=0)
    ref = transfer_at_points(plant, pos, nrm, st, faces=f)[:, 0, :, 0]
    tr = compute_transfer(plant, st)
    got = np.einsum("nj,njk->nk", b, tr.coeffs[plant.faces[f]][:, :, 0, :, 0])
    seen = ref.sum(1) > 0.02 * np.median(ref.sum(1))  # points inside a branch are never seen
    ratio = got[seen].mean(0) / ref[seen].mean(0)
    assert np.all(np.abs(ratio - 1) < 0.08), ratio
