"""Host BVH build (numpy-vectorised): top-down binned-SAH binary BVH, collapsed to an 8-wide BVH.

Build: ``build_binary_sah`` (Wald 2007's binned SAH, all nodes of a level at once).

Collapse: each wide node takes the binary children of its binary node and greedily opens the
child of largest surface area until it has 8 children (vectorised over all nodes of a level).

Tree: ``boxes (N, 6, 8) float32`` rows lo_x, hi_x, lo_y, hi_y, lo_z, hi_z over the 8 child slots
(an empty slot has lo=+1e30, hi=-1e30, which a sign-selected slab test always misses);
``children (N, 8) int32``: >= 0 a wide node index, < 0 a leaf ``-(start << 3 | (count - 1)) - 1``
over ``prim_order``. ``kernel_layout`` turns it into the records kernels/traverse.cl reads; the
layout constants below are handed to the kernels as build options (pipeline/transfer/backends/variants.py),
so the kernel source holds no copy of them.

``morton_codes`` orders sample points for coherent kernel launches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WIDTH = 8
EMPTY_LO = np.float32(1e30)
EMPTY_HI = np.float32(-1e30)
MAX_LEAF = 8  # count is stored in 3 bits


@dataclass
class WideBVH:
    """8-wide BVH over triangles. prim_order (M,) int32: original triangle ids in leaf order
    (degenerate triangles are left out). depth: deepest wide level (for the traversal stack)."""

    boxes: np.ndarray
    children: np.ndarray
    prim_order: np.ndarray
    depth: int
    n_binary_nodes: int

    @property
    def n_nodes(self) -> int:
        return int(len(self.children))

    def nbytes(self) -> int:
        return int(self.boxes.nbytes + self.children.nbytes + self.prim_order.nbytes)


def _spread_bits_21(v: np.ndarray) -> np.ndarray:
    x = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


def morton_codes(points: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N,) uint64 63-bit Morton codes in their bounding box."""
    lo = points.min(0)
    ext = np.maximum(points.max(0) - lo, 1e-30)
    q = np.clip(((points - lo) / ext * 2097151.0), 0, 2097151).astype(np.uint64)
    return (_spread_bits_21(q[:, 0]) << np.uint64(2)) | (_spread_bits_21(q[:, 1]) << np.uint64(1)) | _spread_bits_21(q[:, 2])


def _segment_index(s: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Concatenation of the index ranges [s_i, e_i) (vectorised)."""
    cnt = e - s
    total = int(cnt.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    first = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    return np.arange(total, dtype=np.int64) + np.repeat(s - first, cnt)


def build_binary_sah(tri_lo: np.ndarray, tri_hi: np.ndarray, leaf_size: int = 4, bins: int = 16):
    """Binary BVH by top-down binned SAH (Wald 2007), all nodes of a level at once.

    Per level: every node to split bins its triangles' centroids along the longest axis of its
    centroid bounds (``bins`` bins); ``np.minimum.at`` / ``np.maximum.at`` give every bin's box
    and centroid bounds, prefix/suffix accumulates over the bins the SAH cost of all bins-1
    planes *and* the boxes and centroid bounds of both children (no level reduces over its
    triangles twice); a stable partition by cumulative sums (no sort) moves the triangles of each
    node left or right of its plane. Degenerate nodes (all centroids in one bin) split at the
    median. Per-triangle data is one (12, M) float32 array (lo, centroid, hi, centroid rows).
    Returns (order (M,) triangle ids in leaf order, then per binary node breadth-first: left,
    right child ids (-1 for a leaf), start, count into ``order``, box lo, hi (n, 3))."""
    m = len(tri_lo)
    lo32 = np.asarray(tri_lo, np.float32)
    hi32 = np.asarray(tri_hi, np.float32)
    cen = 0.5 * (lo32 + hi32)
    data = np.ascontiguousarray(np.concatenate([lo32, cen, hi32, cen], axis=1).T)  # (12, M)
    perm = np.arange(m, dtype=np.int64)
    starts_all, counts_all, left_all, right_all, lo_all, hi_all = [], [], [], [], [], []
    lvl_s = np.array([0], np.int64)
    lvl_e = np.array([m], np.int64)
    # node bounds: min rows (box lo, centroid lo) and max rows (box hi, centroid hi), (n, 6)
    nmin = np.concatenate([lo32.min(0), cen.min(0)])[None].astype(np.float64)
    nmax = np.concatenate([hi32.max(0), cen.max(0)])[None].astype(np.float64)
    next_id = 1
    while len(lvl_s):
        cnt = lvl_e - lvl_s
        split_me = cnt > leaf_size
        s, e = lvl_s[split_me], lvl_e[split_me]
        n = len(s)
        left = np.full(len(lvl_s), -1, np.int64)
        right = np.full(len(lvl_s), -1, np.int64)
        ids = next_id + 2 * np.arange(n)
        left[split_me] = ids
        right[split_me] = ids + 1
        next_id += 2 * n
        starts_all.append(lvl_s)
        counts_all.append(cnt)
        left_all.append(left)
        right_all.append(right)
        lo_all.append(nmin[:, :3])
        hi_all.append(nmax[:, :3])
        if not n:
            break
        # fewer bins once the level's nodes are small (the bin arrays are n * bins long)
        nb = int(min(bins, max(4, 1 << int(np.ceil(np.log2(max(float(np.median(e - s)), 1.0)))))))
        ext = (nmax[:, 3:] - nmin[:, 3:])[split_me]
        clo = nmin[split_me, 3:]
        axis = np.argmax(ext, axis=1)
        rows = np.arange(n)
        a_lo, a_ext = clo[rows, axis], ext[rows, axis]
        idx = _segment_index(s, e)
        node_of = np.repeat(rows, e - s)
        cols = data[:, idx]  # (12, A) the active triangles
        cv = cols[3 + axis[node_of], np.arange(len(idx))]
        scale = np.where(a_ext > 0, nb / np.where(a_ext > 0, a_ext, 1.0), 0.0).astype(np.float32)
        b = ((cv - a_lo[node_of].astype(np.float32)) * scale[node_of]).astype(np.int64)
        np.clip(b, 0, nb - 1, out=b)
        key = node_of * nb + b
        counts = np.bincount(key, minlength=n * nb).reshape(n, nb)
        bmin = np.full((6, n * nb), np.inf, np.float32)
        bmax = np.full((6, n * nb), -np.inf, np.float32)
        for k in range(6):
            np.minimum.at(bmin[k], key, cols[k])
            np.maximum.at(bmax[k], key, cols[6 + k])
        bmin = bmin.T.reshape(n, nb, 6).astype(np.float64)
        bmax = bmax.T.reshape(n, nb, 6).astype(np.float64)
        l_min = np.minimum.accumulate(bmin, axis=1)[:, :-1]
        l_max = np.maximum.accumulate(bmax, axis=1)[:, :-1]
        r_min = np.minimum.accumulate(bmin[:, ::-1], axis=1)[:, ::-1][:, 1:]
        r_max = np.maximum.accumulate(bmax[:, ::-1], axis=1)[:, ::-1][:, 1:]
        n_l = np.cumsum(counts, axis=1)[:, :-1]
        n_r = (e - s)[:, None] - n_l
        with np.errstate(invalid="ignore"):
            cost = _area(l_min[..., :3], l_max[..., :3]) * n_l + _area(r_min[..., :3], r_max[..., :3]) * n_r
        cost = np.where((n_l > 0) & (n_r > 0), cost, np.inf)
        best = np.argmin(cost, axis=1)
        ok = np.isfinite(cost[rows, best])
        # side of every active triangle; degenerate nodes: first half of the current order left
        pos_in = np.arange(len(idx)) - np.repeat(np.cumsum(e - s) - (e - s), e - s)
        go_left = np.where(ok[node_of], b <= best[node_of], pos_in < ((e - s) // 2)[node_of])
        n_left = np.bincount(node_of, go_left, n).astype(np.int64)
        mid = s + n_left
        # stable partition by cumulative sums
        rank_l = np.cumsum(go_left) - 1
        rank_r = np.cumsum(~go_left) - 1
        seg_first = np.cumsum(e - s) - (e - s)
        before_l = np.concatenate([[0], np.cumsum(n_left)[:-1]])
        before_r = seg_first - before_l
        dest = np.where(go_left, s[node_of] + rank_l - before_l[node_of],
                        mid[node_of] + rank_r - before_r[node_of])
        data[:, dest] = cols
        perm[dest] = perm[idx]
        lb_min, lb_max = l_min[rows, best], l_max[rows, best]
        rb_min, rb_max = r_min[rows, best], r_max[rows, best]
        if not ok.all():  # median splits: bounds of both halves by reduction
            bad = np.nonzero(~ok)[0]
            for lo_r, hi_r, (a0, a1) in ((lb_min, lb_max, (s[bad], mid[bad])), (rb_min, rb_max, (mid[bad], e[bad]))):
                for j, (x0, x1) in enumerate(zip(a0, a1)):
                    lo_r[bad[j]] = data[0:6, x0:x1].min(1)
                    hi_r[bad[j]] = data[6:12, x0:x1].max(1)
        ns = np.empty(2 * n, np.int64)
        ne = np.empty(2 * n, np.int64)
        ns[0::2], ne[0::2] = s, mid
        ns[1::2], ne[1::2] = mid, e
        nmin = np.empty((2 * n, 6))
        nmax = np.empty((2 * n, 6))
        nmin[0::2], nmin[1::2] = lb_min, rb_min
        nmax[0::2], nmax[1::2] = lb_max, rb_max
        lvl_s, lvl_e = ns, ne
    cat = np.concatenate
    return perm, cat(left_all), cat(right_all), cat(starts_all), cat(counts_all), cat(lo_all), cat(hi_all)


def _area(lo, hi):
    d = np.maximum(hi - lo, 0.0)
    return d[..., 0] * d[..., 1] + d[..., 1] * d[..., 2] + d[..., 2] * d[..., 0]


def build_wide_bvh(vertices: np.ndarray, leaf_size: int = 4) -> WideBVH:
    """8-wide BVH over triangles ``vertices (F, 3, 3)`` (float, local frame) by binned SAH
    (``build_binary_sah``) collapsed to 8 children per node. Triangles of zero area or with
    non-finite vertices are left out (they can't occlude anything)."""
    v = np.asarray(vertices, np.float64)
    leaf_size = int(min(max(leaf_size, 1), MAX_LEAF))
    cr = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    good = np.all(np.isfinite(v.reshape(len(v), -1)), axis=1) & (np.linalg.norm(cr, axis=1) > 0)
    ids = np.nonzero(good)[0]
    if len(ids) == 0:
        boxes = np.empty((1, 6, WIDTH), np.float32)
        boxes[:, 0::2] = EMPTY_LO
        boxes[:, 1::2] = EMPTY_HI
        return WideBVH(boxes, np.zeros((1, WIDTH), np.int32), np.zeros(0, np.int32), 1, 0)
    tv = v[ids]
    tlo, thi = tv.min(1), tv.max(1)
    order, left, right, start, count, lo, hi = build_binary_sah(tlo, thi, leaf_size)
    nb = len(left)
    is_leaf = left < 0
    area = np.where(is_leaf, -1.0, _area(lo, hi))

    # collapse: wide node w <- binary node; slots hold binary node ids
    wide_bin = [np.array([0], np.int64)]
    wide_slots = []
    level = np.array([0], np.int64)
    wide_count = 1
    children_rows = []
    depth = 0
    while len(level):
        depth += 1
        n = len(level)
        slots = np.full((n, WIDTH), -1, np.int64)
        root_leaf = is_leaf[level]
        slots[:, 0] = np.where(root_leaf, level, left[level])
        slots[:, 1] = np.where(root_leaf, -1, right[level])
        nfill = np.where(root_leaf, 1, 2)
        rows = np.arange(n)
        for _ in range(WIDTH - 2):
            a = np.where(slots >= 0, area[np.maximum(slots, 0)], -1.0)
            k = np.argmax(a, axis=1)
            best = slots[rows, k]
            can = (a[rows, k] >= 0) & (nfill < WIDTH)
            if not can.any():
                break
            r = rows[can]
            b = best[can]
            slots[r, k[can]] = left[b]
            slots[r, nfill[can]] = right[b]
            nfill = nfill + can
        wide_slots.append(slots)
        internal = (slots >= 0) & ~is_leaf[np.maximum(slots, 0)]
        nxt = slots[internal]
        # child wide ids assigned in row-major order of this level
        child_ids = np.full(slots.shape, -1, np.int64)
        child_ids[internal] = wide_count + np.arange(len(nxt))
        wide_count += len(nxt)
        children_rows.append((slots, internal, child_ids))
        level = nxt
    total = wide_count
    boxes = np.empty((total, 6, WIDTH), np.float32)
    boxes[:, 0::2, :] = EMPTY_LO
    boxes[:, 1::2, :] = EMPTY_HI
    children = np.zeros((total, WIDTH), np.int64)
    base = 0
    for slots, internal, child_ids in children_rows:
        n = len(slots)
        rows = slice(base, base + n)
        valid = slots >= 0
        sidx = np.maximum(slots, 0)
        blo = np.where(valid[..., None], lo[sidx], EMPTY_LO)
        bhi = np.where(valid[..., None], hi[sidx], EMPTY_HI)
        boxes[rows, 0::2, :] = np.transpose(blo, (0, 2, 1))
        boxes[rows, 1::2, :] = np.transpose(bhi, (0, 2, 1))
        leafcode = -((start[sidx] << 3) | (np.maximum(count[sidx], 1) - 1)) - 1
        ch = np.where(internal, child_ids, np.where(valid, leafcode, 0))
        children[rows] = ch
        base += n
    # round boxes outward so float32 never shrinks them
    lo32 = boxes[:, 0::2, :]
    hi32 = boxes[:, 1::2, :]
    valid_box = lo32 <= hi32
    boxes[:, 0::2, :] = np.where(valid_box, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    boxes[:, 1::2, :] = np.where(valid_box, np.nextafter(hi32, np.float32(np.inf)), hi32)
    if start.max() >= (1 << 27):
        raise ValueError("too many triangles for the leaf encoding")
    return WideBVH(boxes, children.astype(np.int32), ids[order].astype(np.int32), depth, nb)


def leaf_ranges(bvh: WideBVH) -> list[tuple[int, int]]:
    """(start, count) of every leaf slot (for tests)."""
    c = bvh.children[bvh.children < 0].astype(np.int64)
    code = -(c + 1)
    return list(zip((code >> 3).tolist(), ((code & 7) + 1).tolist()))


# ----------------------------------------------------------------------------------------------
# Kernel layout (kernels/traverse.cl)

NODE_FLOATS = 64  # 6 x 8 box floats, 8 child ints, 8 pad: one 256-byte record per node
CHILD_OFFSET = 6 * WIDTH  # float index of the 8 child ints in a node record
PACKET = 4  # triangles per leaf packet (SoA float4)
PACKET_FLOAT4 = 10  # v0 x/y/z, e1 x/y/z, e2 x/y/z, ids
LEAF_SHIFT = 1  # kernel leaf code -(first_packet << LEAF_SHIFT | (packets - 1)) - 1
LEAF_MASK = (1 << LEAF_SHIFT) - 1  # packets - 1 (a leaf holds MAX_LEAF // PACKET = 2 packets)
# the constants the kernels are built with (pipeline/transfer/backends/variants.py)
KERNEL_CONSTANTS = {"PB_NODE_FLOATS": NODE_FLOATS, "PB_CHILD_OFFSET": CHILD_OFFSET,
                    "PB_PACKET_FLOAT4": PACKET_FLOAT4, "PB_LEAF_SHIFT": LEAF_SHIFT, "PB_LEAF_MASK": LEAF_MASK}


def traversal_stack_size(depth: int) -> int:
    """Stack entries the kernels' depth-first traversal of a tree of ``depth`` wide levels needs.

    The stack holds, for every level on the path from the root to the current node, the
    children of that level's node not yet visited: at most WIDTH - 1 (one was taken to descend),
    and the current node pushes at most WIDTH before popping one. So (WIDTH - 1) * (depth - 1)
    + WIDTH entries always suffice (leaf children are never pushed, so even this is slack by one
    level); the kernels still flag a push past it and the host raises."""
    return (WIDTH - 1) * max(int(depth) - 1, 0) + WIDTH


def kernel_layout(bvh: WideBVH, tri: np.ndarray, alpha_tested: np.ndarray | None = None):
    """The BVH in the layout of kernels/traverse.cl.

    nodes (N, 64) float32: rows lo_x[8] hi_x[8] lo_y[8] hi_y[8] lo_z[8] hi_z[8], then the 8
    children as int32 bits (>= 0 inner node; < 0 leaf -(first_packet << 1 | (packets - 1)) - 1).
    packets (Q, 10, 4) float32: 4 triangles SoA (v0, e1 = v1 - v0, e2 = v2 - v0 per axis) and
    the int32 lane ids (original triangle id << 1 | alpha tested; padding lanes have e1 = e2 = 0,
    which never hit, and id -2). tri (F, 3, 3) local vertices; alpha_tested (F,) bool."""
    n = bvh.n_nodes
    nodes = np.zeros((n, NODE_FLOATS), np.float32)
    nodes[:, :CHILD_OFFSET] = bvh.boxes.reshape(n, CHILD_OFFSET)
    ch = bvh.children.astype(np.int64).copy()
    leaf = ch < 0
    code = -(ch[leaf] + 1)
    start, count = code >> 3, (code & 7) + 1
    npk = (count + PACKET - 1) // PACKET
    if np.any(npk > LEAF_MASK + 1):
        raise ValueError(f"leaves hold at most {PACKET * (LEAF_MASK + 1)} triangles")
    first = np.concatenate([[0], np.cumsum(npk)[:-1]]).astype(np.int64)
    ch[leaf] = -((first << LEAF_SHIFT) | (npk - 1)) - 1
    nodes[:, CHILD_OFFSET:CHILD_OFFSET + WIDTH] = ch.astype(np.int32).view(np.float32)
    q = int(npk.sum())
    packets = np.zeros((q, PACKET_FLOAT4, PACKET), np.float32)
    ids = np.full((q, PACKET), -2, np.int32)
    # every (leaf, packet, lane) -> position in prim_order
    pk_leaf = np.repeat(np.arange(len(first)), npk)
    pk_local = np.arange(q) - first[pk_leaf]
    lane = np.arange(PACKET)
    pos = start[pk_leaf, None] + PACKET * pk_local[:, None] + lane[None, :]
    valid = (PACKET * pk_local[:, None] + lane[None, :]) < count[pk_leaf, None]
    face = np.where(valid, bvh.prim_order[np.minimum(pos, max(len(bvh.prim_order) - 1, 0))], 0)
    tv = np.asarray(tri, np.float32)[face]  # (Q, 4, 3, 3)
    v0 = tv[:, :, 0]
    e1 = tv[:, :, 1] - v0
    e2 = tv[:, :, 2] - v0
    for a in range(3):
        packets[:, a] = np.where(valid, v0[..., a], 0)
        packets[:, 3 + a] = np.where(valid, e1[..., a], 0)
        packets[:, 6 + a] = np.where(valid, e2[..., a], 0)
    tested = np.zeros(len(tri), bool) if alpha_tested is None else np.asarray(alpha_tested, bool)
    ids[valid] = (face[valid].astype(np.int32) << 1) | tested[face[valid]].astype(np.int32)
    packets[:, PACKET_FLOAT4 - 1] = ids.view(np.float32)
    return nodes, packets
