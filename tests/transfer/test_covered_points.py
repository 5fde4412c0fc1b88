"""Covered transfer points (pipeline/transfer/covered.py): a large alpha-cut leaf card under a small
occluder. Oracle: the transfer computed at covered points themselves (``transfer_at_points``, the
bake's per-texel mode) against the per-vertex transfer interpolated there the way the bake
interpolates it, each averaged over the leaf as a camera outside sees it: every point weighted by
its cosine-weighted visibility over both sides (how much of it is seen from anywhere, the
weight the fit uses for every side), found by a numpy ray cast against the occluder's
triangles."""
import numpy as np
import pytest

from pipeline.model import Material, Plant
from pipeline.transfer.covered import covered_layout
from pipeline.transfer.stage import TransferSettings, compute_transfer, transfer_at_points
from renderer.synthetic import leaf_texture


def occluded_card() -> Plant:
    """A 2 x 2 m leaf card (ellipse leaf, corners transparent) facing +Y at y = 0, and an opaque
    0.8 m bark square 0.25 m above its centre (both windings)."""
    p = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1],
                  [-.4, .25, -.4], [.4, .25, -.4], [.4, .25, .4], [-.4, .25, .4]], float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [4, 6, 5], [4, 7, 6]], np.int32)
    uv = np.array([[[0, 1], [1, 0], [1, 1]], [[0, 1], [0, 0], [1, 0]]] + [[[0, 0]] * 3] * 4, np.float32)
    leaf = Material("leaf", texture=leaf_texture(64), alpha_mode="MASK", role="leaf", double_sided=True,
                    reflectance=np.array([0.1, 0.2, 0.05], np.float32),
                    transmittance=np.array([0.05, 0.15, 0.02], np.float32))
    plant = Plant("card", p, f, uv, np.array([0, 0, 1, 1, 1, 1], np.int32), [leaf, Material("bark")])
    plant.leaf_id = np.array([0, 0, -1, -1, -1, -1], np.int32)
    return plant


def covered_samples(plant, n, seed=0):
    """n uniform points (face, barycentrics) on the leaf faces where the alpha test passes."""
    rng = np.random.default_rng(seed)
    fs, bs = [], []
    for fi in (0, 1):
        r = rng.random((20 * n, 2))
        r[r.sum(1) > 1] = 1 - r[r.sum(1) > 1]
        b = np.column_stack([1 - r.sum(1), r])
        ok = plant.materials[0].opaque_at(np.einsum("nj,jd->nd", b, plant.uvs[fi]))
        fs.append(np.full(ok.sum(), fi))
        bs.append(b[ok])
    f, b = np.concatenate(fs), np.concatenate(bs)
    sel = rng.choice(len(f), n, replace=False)
    return f[sel], b[sel]


@pytest.fixture(scope="module")
def card_and_reference():
    plant = occluded_card()
    f, b = covered_samples(plant, 300)
    pos = np.einsum("nj,njd->nd", b, plant.positions[plant.faces[f]])
    s = TransferSettings(samples=2048, interreflection=False, bounces=0)
    ref = transfer_at_points(plant, pos, np.tile([0.0, 1.0, 0.0], (len(pos), 1)), s, faces=f)
    return plant, f, b, ref


def seen_from_outside(plant, pos, n_dirs=4096, seed=5) -> np.ndarray:
    """(N,) the cosine-weighted visibility at ``pos`` (N, 3) summed over the card's two sides:
    for each side the fraction of cosine-distributed directions whose ray misses every non-leaf
    triangle (Moller-Trumbore in numpy; the card lies in y = 0 and blocks neither side's rays)."""
    return _side_visibility(plant, pos, n_dirs, seed, 1.0) + _side_visibility(plant, pos, n_dirs, seed, -1.0)


def _side_visibility(plant, pos, n_dirs, seed, sign) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u1, u2 = rng.random(n_dirs), rng.random(n_dirs)
    r, phi = np.sqrt(u1), 2 * np.pi * u2
    d = np.stack([r * np.cos(phi), sign * np.sqrt(1 - u1), r * np.sin(phi)], 1)  # cosine about sign * Y
    tris = plant.positions[plant.faces[plant.leaf_id < 0]]
    blocked = np.zeros((len(pos), n_dirs), bool)
    for a, b, c in tris:
        e1, e2 = b - a, c - a
        h = np.cross(d, e2)                      # (M, 3)
        det = h @ e1                             # (M,)
        inv = np.where(np.abs(det) > 1e-12, 1.0 / np.where(det == 0, 1.0, det), 0.0)
        s = pos - a                              # (N, 3)
        q = np.cross(s, e1)                      # (N, 3)
        u = (s @ h.T) * inv                      # (N, M)
        v = (q @ d.T) * inv
        t = (q @ e2)[:, None] * inv
        blocked |= (inv != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
    return 1.0 - blocked.mean(1)


def _ratio(plant, f, b, ref, layout):
    """Interpolated / reference front DC per channel, both averaged as a camera outside sees them."""
    tr = compute_transfer(plant, TransferSettings(samples=1024, interreflection=False, point_layout=layout))
    interp = np.einsum("nj,njskc->nskc", b, tr.coeffs[plant.faces[f]])
    pos = np.einsum("nj,njd->nd", b, plant.positions[plant.faces[f]])
    w = seen_from_outside(plant, pos)[:, None]
    return (w * interp[:, 0, :, 0]).sum(0) / (w * ref[:, 0, :, 0]).sum(0), tr


def test_covered_points_match_the_per_texel_reference(card_and_reference):
    plant, f, b, ref = card_and_reference
    ratio, tr = _ratio(plant, f, b, ref, "covered")
    assert np.all(np.abs(ratio - 1) < 0.03), ratio
    # and no more rays than the corner layout: the 4 leaf vertices are fitted, not cast
    assert tr.stats["vertices_fitted_only"] == 4
    assert tr.stats["points"] <= plant.n_vertices + 32


def test_corner_samples_are_biased_here(card_and_reference):
    # the same oracle sees the old layout's bias (card corners out of the occluder's shadow)
    plant, f, b, ref = card_and_reference
    ratio, _ = _ratio(plant, f, b, ref, "lattice")
    assert np.all(ratio > 1.025), ratio


def test_an_area_weighted_fit_is_seen_too_dark_here(card_and_reference, monkeypatch):
    # fitted with area weights alone (the fit before the visibility weights), the leaf's shaded
    # middle counts as much as its open rim, which the camera sees more of: 0.970-0.977 here
    import pipeline.transfer.covered as covered

    monkeypatch.setattr(covered, "note_seen", lambda *a, **k: None)
    plant, f, b, ref = card_and_reference
    ratio, _ = _ratio(plant, f, b, ref, "covered")
    assert np.all(ratio < 0.98), ratio


def test_covered_points_lie_on_the_leaf():
    plant = occluded_card()
    lay = covered_layout(plant, plant.face_areas())
    assert len(lay.face) > 0 and set(np.unique(lay.face)) <= {0, 1}
    uv = np.einsum("nj,njd->nd", lay.bary, plant.uvs[lay.face])
    assert plant.materials[0].opaque_at(uv).all()
    assert lay.skip[:4].all() and not lay.skip[4:].any()
    assert abs(lay.weight.mean() - 1) < 1e-9 and np.all(lay.weight > 0)


def small_leaf_card() -> Plant:
    """The occluded card with a small leaf off its centre (an ellipse of radii 0.17 x 0.12 of the
    card around uv (0.72, 0.3), about 6 % of the card): most of each face is transparent, as on
    the shared aspen's cards, and the occluder's shadow edge crosses the leaf."""
    plant = occluded_card()
    y, x = (np.mgrid[0:128, 0:128] + 0.5) / 128
    inside = ((x - 0.72) / 0.17) ** 2 + ((1 - y - 0.3) / 0.12) ** 2 <= 1.0  # row 0 = v 1
    tex = np.zeros((128, 128, 4), np.uint8)
    tex[..., :3] = (60, 140, 40)
    tex[..., 3] = np.where(inside, 255, 0)
    plant.materials[0].texture = tex
    plant.positions[4:, 0] += 0.55  # the occluder over part of the leaf (u 0.72 -> x 0.44)
    return plant


@pytest.mark.parametrize("grid,ok", [(None, True), (4, False)])
def test_a_small_leaf_on_a_large_card_matches_its_per_texel_reference(monkeypatch, grid, ok):
    # the candidate lattice must be fine enough to put points on a leaf that covers a small part
    # of its card: 4-fold (16 candidates a face, the layout before) left most of this leaf's
    # area to the fitted corners
    import pipeline.transfer.covered as covered

    if grid is not None:
        monkeypatch.setattr(covered, "CANDIDATE_GRID", grid)
    plant = small_leaf_card()
    f, b = covered_samples(plant, 300, seed=2)
    pos = np.einsum("nj,njd->nd", b, plant.positions[plant.faces[f]])
    ref = transfer_at_points(plant, pos, np.tile([0.0, 1.0, 0.0], (len(pos), 1)),
                             TransferSettings(samples=2048, interreflection=False, bounces=0), faces=f)
    ratio, _ = _ratio(plant, f, b, ref, "covered")
    assert np.all(np.abs(ratio - 1) < 0.03) == ok, ratio


def test_a_denser_layout_spreads_the_same_rays_over_more_leaf_points(card_and_reference):
    """covered_density N: N covered points per vertex they replace (the pine's 19,600 points for
    its 19,680 leaf vertices were about four per needle card, too few to follow what a camera
    sees: docs/transfer.md). With samples / N per point the rays stay the same, and the fit as
    seen still matches the per-point reference here."""
    from pipeline.errors import SettingsError

    plant = occluded_card()
    one, four = covered_layout(plant, plant.face_areas()), covered_layout(plant, plant.face_areas(), 0, 4)
    assert len(four.face) == 4 * len(one.face)
    uv = np.einsum("nj,njd->nd", four.bary, plant.uvs[four.face])
    assert plant.materials[0].opaque_at(uv).all() and np.array_equal(four.skip, one.skip)
    plant, f, b, ref = card_and_reference
    tr = compute_transfer(plant, TransferSettings(samples=256, interreflection=False, covered_density=4))
    assert tr.stats["points"] >= plant.n_vertices - 4 + 4 * 4
    interp = np.einsum("nj,njskc->nskc", b, tr.coeffs[plant.faces[f]])
    pos = np.einsum("nj,njd->nd", b, plant.positions[plant.faces[f]])
    w = seen_from_outside(plant, pos)[:, None]
    ratio = (w * interp[:, 0, :, 0]).sum(0) / (w * ref[:, 0, :, 0]).sum(0)
    assert np.all(np.abs(ratio - 1) < 0.03), ratio
    for bad in (0, 17):
        with pytest.raises(SettingsError):
            TransferSettings(covered_density=bad).validate()


def test_the_bounce_gather_keeps_its_rays_in_all_with_a_denser_layout():
    # N times the points: the gather's floor of rays per point divides by N (64 -> 16 at N = 4),
    # so its rays in all stay those of one point per vertex; above the floor samples // 8 rules
    from pipeline.transfer.stage import MIN_BOUNCE_SAMPLES, bounce_ray_sets

    def rays(**kw):
        return len(bounce_ray_sets(TransferSettings(**kw)).full)

    assert rays(samples=512) == MIN_BOUNCE_SAMPLES
    assert rays(samples=128, covered_density=4) == MIN_BOUNCE_SAMPLES // 4
    assert rays(samples=1024, covered_density=4) == 1024 // 8
