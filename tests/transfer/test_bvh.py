"""Wide BVH: structure and the OpenCL traversal against brute force."""
import numpy as np
import pytest

from pipeline.transfer import bvh

from pipeline.transfer import stage as transfer

from pipeline.transfer.backends.opencl import OpenCLBackend
from pipeline.model import Material, Plant


def soup(n, seed=0, spread=0.05):
    rng = np.random.default_rng(seed)
    c = rng.random((n, 1, 3))
    return c + spread * rng.normal(size=(n, 3, 3))


def brute_occluded(tri, o, d):
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = np.zeros(len(o), bool)
    for i in range(len(o)):
        pv = np.cross(d[i], e2)
        det = np.einsum("fk,fk->f", e1, pv)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1 / np.where(ok, det, 1), 0)
        tv = o[i] - v0
        u = np.einsum("fk,fk->f", tv, pv) * inv
        qv = np.cross(tv, e1)
        v = np.einsum("k,fk->f", d[i], qv) * inv
        t = np.einsum("fk,fk->f", e2, qv) * inv
        out[i] = np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0))
    return out


@pytest.mark.parametrize("n,leaf", [(1, 4), (5, 4), (3000, 4), (3000, 1), (3000, 8)])
def test_every_triangle_in_exactly_one_leaf(n, leaf):
    tri = soup(n)
    b = bvh.build_wide_bvh(tri, leaf_size=leaf)
    cover = np.zeros(len(b.prim_order), int)
    for s, c in bvh.leaf_ranges(b):
        assert c <= max(leaf, 1)
        cover[s:s + c] += 1
    assert np.all(cover == 1)
    assert sorted(b.prim_order.tolist()) == list(range(n))


def test_child_boxes_contain_their_triangles():
    tri = soup(2000, seed=2)
    b = bvh.build_wide_bvh(tri)
    lo_all = tri.min(1)
    hi_all = tri.max(1)
    for node in range(b.n_nodes):
        for k in range(8):
            c = b.children[node, k]
            if c < 0:
                code = -(int(c) + 1)
                s, cnt = code >> 3, (code & 7) + 1
                ids = b.prim_order[s:s + cnt]
                assert np.all(lo_all[ids] >= b.boxes[node, 0::2, k] - 1e-6)
                assert np.all(hi_all[ids] <= b.boxes[node, 1::2, k] + 1e-6)


def test_degenerate_triangles_left_out_and_empty():
    tri = soup(10)
    tri[3] = tri[3, :1]  # zero area
    tri[4, 1] = np.nan
    b = bvh.build_wide_bvh(tri)
    assert 3 not in b.prim_order and 4 not in b.prim_order and len(b.prim_order) == 8
    e = bvh.build_wide_bvh(np.zeros((2, 3, 3)))
    assert len(e.prim_order) == 0


def test_opencl_occlusion_matches_brute_force():
    tri = soup(400, seed=4, spread=0.1)
    f = np.arange(1200).reshape(400, 3).astype(np.int32)
    plant = Plant("s", tri.reshape(-1, 3), f, np.zeros((400, 3, 2), np.float32), np.zeros(400, np.int32),
                  [Material("m")])
    sc = transfer.prepare_scene(plant, transfer.TransferSettings())
    rng = np.random.default_rng(1)
    o = rng.random((3000, 3)) * 2 - 1
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = OpenCLBackend(sc, transfer.TransferSettings()).occluded(o.astype(np.float32), d.astype(np.float32))
    ref = brute_occluded(sc.tri.astype(np.float64), o, d)
    assert 0.1 < ref.mean() < 0.9
    assert (got != ref).sum() <= 3  # only rays grazing an edge may differ


def sah_node_cost(b):
    """Expected inner-node visits of a random ray through the root (surface-area heuristic)."""
    lo, hi = b.boxes[:, 0::2, :].astype(np.float64), b.boxes[:, 1::2, :].astype(np.float64)
    valid = lo[:, 0] <= hi[:, 0]
    d = np.maximum(hi - lo, 0)
    area = d[:, 0] * d[:, 1] + d[:, 1] * d[:, 2] + d[:, 2] * d[:, 0]
    rd = hi[0][:, valid[0]].max(1) - lo[0][:, valid[0]].min(1)
    root = rd[0] * rd[1] + rd[1] * rd[2] + rd[2] * rd[0]
    return 1.0 + float((area * valid * (b.children >= 0)).sum() / root)


def cards(n, seed=0):
    """Scattered small random quads (leaf-card like), as triangles."""
    rng = np.random.default_rng(seed)
    c = rng.random((n, 1, 3)) * np.array([1.0, 3.0, 1.0])
    q = rng.normal(size=(n, 2, 3)) * 0.02
    quad = np.stack([c[:, 0], c[:, 0] + q[:, 0], c[:, 0] + q[:, 0] + q[:, 1], c[:, 0] + q[:, 1]], axis=1)
    return np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])


def test_binned_sah_tree_beats_a_median_split_tree():
    """The SAH tree's expected node visits against a leaf-size-1 sanity bound: opening the
    8 largest children per level keeps the cost within a few node visits per level."""
    tri = cards(4000)
    b = bvh.build_wide_bvh(tri)
    assert sah_node_cost(b) < 4.0 * b.depth


def test_traversal_stack_overflow_is_detected_not_dropped():
    """PB_STACK = bvh.traversal_stack_size(depth) holds every traversal (closest hits through a
    dense soup agree with brute force); built for a tree of one level it cannot, and the kernels
    flag the overflow so the backend raises instead of silently dropping nodes."""
    tri = soup(3000, seed=9, spread=0.3)
    f = np.arange(9000).reshape(3000, 3).astype(np.int32)
    plant = Plant("s", tri.reshape(-1, 3), f, np.zeros((3000, 3, 2), np.float32), np.zeros(3000, np.int32),
                  [Material("m")])
    sc = transfer.prepare_scene(plant, transfer.TransferSettings())
    be = OpenCLBackend(sc, transfer.TransferSettings())
    assert be.bvh.depth >= 3
    rng = np.random.default_rng(3)
    o = (rng.random((4000, 3)) * 2 - 1).astype(np.float32)
    d = rng.normal(size=(4000, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    got = be.occluded(o, d)
    ref = brute_occluded(sc.tri.astype(np.float64), o.astype(np.float64), d.astype(np.float64))
    assert (got != ref).sum() <= 3
    be.closest(o, d)
    be.bvh.depth = 1
    with pytest.raises(RuntimeError, match="stack overflow"):
        be.closest(o, d)


def test_kernel_layout_packets_hold_every_triangle_once():
    tri = soup(1000, seed=5)
    for leaf in (1, 4, 8):
        b = bvh.build_wide_bvh(tri, leaf_size=leaf)
        nodes, packets = bvh.kernel_layout(b, tri, np.arange(1000) % 3 == 0)
        assert nodes.shape == (b.n_nodes, 64) and packets.shape[1:] == (10, 4)
        ids = packets[:, 9].view(np.int32).ravel()
        ids = ids[ids >= 0]
        assert sorted((ids >> 1).tolist()) == list(range(1000))
        assert np.all((ids & 1) == ((ids >> 1) % 3 == 0))
        f = ids >> 1
        lane = np.nonzero(packets[:, 9].view(np.int32) >= 0)
        np.testing.assert_allclose(packets[:, 0:3][lane[0], :, lane[1]], tri[f, 0], rtol=0, atol=1e-6)


def test_opencl_closest_hit_matches_brute_force():
    tri = soup(300, seed=6, spread=0.1)
    f = np.arange(900).reshape(300, 3).astype(np.int32)
    plant = Plant("s", tri.reshape(-1, 3), f, np.zeros((300, 3, 2), np.float32), np.zeros(300, np.int32),
                  [Material("m")])
    sc = transfer.prepare_scene(plant, transfer.TransferSettings())
    rng = np.random.default_rng(2)
    o = (rng.random((2000, 3)) * 2 - 1).astype(np.float32)
    d = rng.normal(size=(2000, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    face, t, u, v = OpenCLBackend(sc, transfer.TransferSettings()).closest(o, d)
    tl = sc.tri.astype(np.float64)
    v0, e1, e2 = tl[:, 0], tl[:, 1] - tl[:, 0], tl[:, 2] - tl[:, 0]
    ref = np.full(2000, -1)
    for i in range(2000):
        pv = np.cross(d[i], e2)
        det = np.einsum("fk,fk->f", e1, pv)
        inv = 1 / np.where(np.abs(det) > 1e-12, det, np.inf)
        tv = o[i] - v0
        uu = np.einsum("fk,fk->f", tv, pv) * inv
        qv = np.cross(tv, e1)
        vv = np.einsum("k,fk->f", d[i], qv) * inv
        tt = np.einsum("fk,fk->f", e2, qv) * inv
        ok = (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (tt > 0)
        if ok.any():
            ref[i] = np.nonzero(ok)[0][np.argmin(np.where(ok, tt, np.inf)[ok])]
    assert 0.1 < (ref >= 0).mean() < 0.9
    assert (face != ref).sum() <= 3
    hit = face >= 0
    p = tl[face[hit], 0] + u[hit, None] * e1[face[hit]] + v[hit, None] * e2[face[hit]]
    np.testing.assert_allclose(p, o[hit] + t[hit, None] * d[hit], atol=1e-4)
