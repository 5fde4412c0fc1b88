"""A curved leaf card's points are lit about their own face's normal, as the path tracer shades
them (pipeline/transfer/points.py, ``CARD_NORMAL_MIN_RATIO``).

Oracle: a V-shaped card (two flat halves at a 120 degree dihedral, concave side up), one-sided,
shadowing only. Each half's mean direct light is the cosine-weighted visibility about that half's
own normal with the other half as the occluder, here brute-forced in numpy (every ray against
both triangles of the other half): 0.898. With the card's mean normal (the fold's bisector, 30
degrees off each half; the rule before) it came out 0.986: half the rays about the bisector leave
below the half's own plane, past the other half."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.model import Material, Plant
from pipeline.transfer.points import plant_card_normal_defined
from pipeline.transfer.stage import TransferSettings, compute_transfer

HALF_ANGLE = math.radians(30.0)  # each half tilted this far from the horizontal: 120 degree dihedral
Y00 = 0.5 / math.sqrt(math.pi)


def v_card():
    """Hinge along z at the origin; halves rising to x = -1 and x = +1, fronts facing up/in."""
    h = math.tan(HALF_ANGLE)
    p = np.array([[0, 0, -1], [0, 0, 1], [-1, h, -1], [-1, h, 1], [1, h, -1], [1, h, 1]], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [0, 4, 5], [0, 5, 1]], np.int32)
    # orient every face's front upward (+y side)
    n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    f = np.where((n[:, 1] < 0)[:, None], f[:, [0, 2, 1]], f)
    m = Material("leaf", role="leaf", double_sided=False, alpha_mode="OPAQUE")
    return Plant("v", p, f, np.zeros((4, 3, 2), np.float32), np.zeros(4, np.int32), [m],
                 leaf_id=np.zeros(4, np.int32))


def _hits(o, d, tri):
    """(N,) bool: rays o + t d (t > 1e-9) hit triangle tri (3, 3) (Moller-Trumbore, float64)."""
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    pv = np.cross(d, e2)
    det = pv @ e1
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - tri[0]
    u = np.einsum("ij,ij->i", s, pv) * inv
    q = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, q) * inv
    t = (q @ e2) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)


def brute_force_half(plant, face_ids, other_ids, n_pts=300, n_rays=4000, seed=0):
    """Mean over the faces ``face_ids`` (by area) of the cosine-weighted visibility about their
    own normal, occluded by the faces ``other_ids``."""
    rng = np.random.default_rng(seed)
    tris = plant.positions[plant.faces]
    vals = []
    for fi in face_ids:
        t = tris[fi]
        n = np.cross(t[1] - t[0], t[2] - t[0])
        n /= np.linalg.norm(n)
        a = rng.random((n_pts, 2))
        flip = a.sum(1) > 1
        a[flip] = 1 - a[flip]
        pts = t[0] + a[:, :1] * (t[1] - t[0]) + a[:, 1:] * (t[2] - t[0])
        # cosine-weighted directions about n
        r1, r2 = rng.random(n_rays), rng.random(n_rays)
        e1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        phi, sr = 2 * math.pi * r1, np.sqrt(r2)
        d = (np.cos(phi) * sr)[:, None] * e1 + (np.sin(phi) * sr)[:, None] * e2 + np.sqrt(1 - r2)[:, None] * n
        for p in pts:
            o = np.broadcast_to(p, d.shape)
            blocked = np.zeros(n_rays, bool)
            for oj in other_ids:
                blocked |= _hits(o, d, tris[oj])
            vals.append(1.0 - blocked.mean())
    return float(np.mean(vals))


def test_a_folded_card_is_not_flat():
    assert not plant_card_normal_defined(v_card()).any()


@pytest.mark.parametrize("backend", ["opencl", "embree"])
def test_a_folded_card_is_lit_about_each_half_s_own_normal(backend):
    plant = v_card()
    tr = compute_transfer(plant, TransferSettings(backend=backend, samples=4096, bands=2, seed=3,
                                                  shadowing=True, translucency=False,
                                                  interreflection=False, two_sided=False))
    dc = tr.coeffs[:, 0, 0, 0] / Y00  # (V,) cosine-weighted visibility, RGB alike here
    # the transfer as drawn: vertex values interpolated over each face, area mean over a half
    g = np.array([(i + 1 / 3, j + 1 / 3) for i in range(12) for j in range(12 - i)], float) / 12.0
    bary = np.stack([1 - g.sum(1), g[:, 0], g[:, 1]], 1)
    shown = [float((bary @ dc[plant.faces[f]]).mean()) for f in range(4)]
    left = brute_force_half(plant, [0, 1], [2, 3])
    right = brute_force_half(plant, [2, 3], [0, 1])
    assert 0.6 < left < 0.95  # the other half hides a real part of the sky
    assert np.mean(shown[:2]) == pytest.approx(left, abs=0.012)
    assert np.mean(shown[2:]) == pytest.approx(right, abs=0.012)

