"""Plane search for billboard clouds: elements, plane fitting and the two clustering algorithms.

An *element* is the unit that is never split: one leaf card (all faces sharing a ``leaf_id``) or
one bark triangle. Each element is stored as its set of distinct vertex positions, sorted
lexicographically, and the elements themselves are sorted by a geometric key (centroid, area,
spread). Every later step iterates in that canonical order, so the result does not depend on the
order of faces or vertices in the input file.

An element is *valid* for the plane dot(n, x) = rho when all its vertices lie within eps of it,
i.e. when ``max_v n.v - eps <= rho <= min_v n.v + eps``. For a fixed normal that is an interval in
rho, which is what makes both searches cheap: a sweep over interval end points finds the densest
rho of one normal exactly in O(E log E).
With an angle bound (``greedy_planes(max_angle=...)``) it must also face the plane: |n_e . n| >=
cos(max_angle); an element beyond it weighs 0 for that plane (``projected_weight``).

Algorithms (compared in ``bench/cluster.py``):

* ``greedy`` -- Décoret et al. 2003 style. The (direction, rho) plane space is discretised
  (Fibonacci hemisphere x rho bins); every element adds its projected area
  ``area * |n_elem . n|`` to the rho bins where it is valid and a penalty (Décoret's miss
  penalty) to the bins where the plane would cut it just out of tolerance. The densest cell is
  taken, then refined: least-squares (PCA) refit of the normal over the collected elements,
  exact rho sweep for that normal, repeated while the carried projected area grows. The carried
  elements leave the grid (their contributions are subtracted, O(elements x directions) in
  total, so the whole search is near-linear in faces). Elements that fit no plane at all (a card
  thicker than 2 eps) become their own billboard on their best plane.
* ``kmeans`` -- Huang et al. 2004 style k-means over planes, made to honour the bound: Lloyd
  iterations (assign every element to the plane of smallest error, refit each plane), then new
  planes seeded at elements still out of tolerance, until none is. With a fixed count it is the
  plain k-planes clustering and the error follows.

Why greedy is the default: it honours eps by construction, needs no count guess, each step
takes the plane that carries most leaf area face-on (good texture use), and on the test plants
it gives fewer planes than k-means at the same bound in less time (see docs/benchmarks-cluster.md).

Over 500 lines: the elements, the validity rule and the two searches that share them stay in one
module (``kmeans`` does not apply the angle bound).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRID_ELEMENTS = 50_000  # greedy's density grid subsampled above this: clouds turn on rounding there

# Chunk size (vertex x direction products) so that projection matrices stay small in memory.
_CHUNK = 1 << 22


@dataclass
class Elements:
    """Unsplittable groups of faces, in canonical order.

    verts: (M, 3) float64 distinct vertex positions, grouped by element (element e owns rows
        ptr[e]:ptr[e+1]), lexicographically sorted inside each element.
    ptr: (E+1,) int64 row offsets into verts.
    area: (E,) float64 m^2.   normal: (E, 3) unit normal (area-weighted, PCA when that cancels).
    centroid: (E, 3).   face_elem: (F_sub,) int64 element of each input face (input order).
    """

    verts: np.ndarray
    ptr: np.ndarray
    area: np.ndarray
    normal: np.ndarray
    centroid: np.ndarray
    face_elem: np.ndarray

    @property
    def n(self) -> int:
        return int(len(self.area))

    def vert_elem(self) -> np.ndarray:
        """(M,) element index of each vertex row."""
        return np.repeat(np.arange(self.n), np.diff(self.ptr))


def build_elements(positions: np.ndarray, faces: np.ndarray, group: np.ndarray) -> Elements:
    """Group faces (F,3) into elements by ``group`` (F,) int64 keys; canonical order (see module)."""
    faces = np.asarray(faces, np.int64)
    tri = positions[faces]
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    f_area = 0.5 * np.linalg.norm(cr, axis=1)
    _, gid = np.unique(group, return_inverse=True)
    gid = gid.ravel()
    n_el = int(gid.max()) + 1 if len(gid) else 0

    # Distinct vertex positions per element, sorted by (element, x, y, z).
    pe = np.repeat(gid, 3)
    pp = tri.reshape(-1, 3)
    order = np.lexsort((pp[:, 2], pp[:, 1], pp[:, 0], pe))
    pe, pp = pe[order], pp[order]
    keep = np.ones(len(pe), bool)
    keep[1:] = (pe[1:] != pe[:-1]) | np.any(pp[1:] != pp[:-1], axis=1)
    pe, pp = pe[keep], pp[keep]
    counts = np.bincount(pe, minlength=n_el)
    ptr = np.concatenate([[0], np.cumsum(counts)])

    area = np.bincount(gid, f_area, minlength=n_el)
    nsum = np.stack([np.bincount(gid, cr[:, k] * 0.5, minlength=n_el) for k in range(3)], 1)
    centroid = np.stack([np.bincount(pe, pp[:, k], minlength=n_el) for k in range(3)], 1)
    centroid /= np.maximum(counts, 1)[:, None]
    spread = np.bincount(pe, np.sum((pp - centroid[pe]) ** 2, axis=1), minlength=n_el)

    # Normal: area-weighted face normal; when that cancels (folded / two-sided element), PCA.
    nlen = np.linalg.norm(nsum, axis=1)
    normal = np.divide(nsum, nlen[:, None], out=np.zeros_like(nsum), where=nlen[:, None] > 0)
    weak = np.flatnonzero(nlen < 0.5 * np.maximum(area, 1e-300))
    for e in weak:
        normal[e] = fit_plane(pp[ptr[e]:ptr[e + 1]])[0]
    normal = canonical_sign(normal)

    # Canonical element order: geometry only (primary key last in lexsort).
    eorder = np.lexsort((spread, area, centroid[:, 2], centroid[:, 1], centroid[:, 0]))
    rank = np.empty(n_el, np.int64)
    rank[eorder] = np.arange(n_el)
    new_counts = counts[eorder]
    vorder = _gather_rows(ptr, eorder, new_counts) if n_el else np.zeros(0, np.int64)
    return Elements(
        verts=pp[vorder],
        ptr=np.concatenate([[0], np.cumsum(new_counts)]).astype(np.int64),
        area=area[eorder],
        normal=normal[eorder],
        centroid=centroid[eorder],
        face_elem=rank[gid],
    )


def canonical_sign(n: np.ndarray) -> np.ndarray:
    """Flip (N,3) vectors so the first non-negligible component is positive (sign-free axes)."""
    n = np.array(n, float, copy=True)
    single = n.ndim == 1
    n = np.atleast_2d(n)
    big = np.abs(n) > 1e-12
    first = np.where(big.any(1), big.argmax(1), 0)
    s = np.sign(n[np.arange(len(n)), first])
    s[s == 0] = 1
    n *= s[:, None]
    return n[0] if single else n


def fit_plane(points: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Least-squares plane of (N,3) points: (unit normal, offset), normal = smallest PCA axis."""
    pts = np.asarray(points, float)
    if weights is None:
        weights = np.ones(len(pts))
    wsum = weights.sum()
    c = (weights[:, None] * pts).sum(0) / wsum
    d = pts - c
    # Normalise before the covariance: it scales with size**4, so an absolute "is it zero" test
    # would call every plant smaller than ~10 cm degenerate.
    scale = float(np.abs(d).max()) if len(d) else 0.0
    cov = (weights[:, None] * (d / scale)).T @ (d / scale) if scale > 0 else np.zeros((3, 3))
    if not np.all(np.isfinite(cov)) or not np.any(cov):
        n = np.array([0.0, 1.0, 0.0])
    else:
        w, v = np.linalg.eigh(cov)
        n = v[:, 0]
        # A collinear or single-point set: any normal orthogonal to the line; eigh picks one.
    n = canonical_sign(n / np.linalg.norm(n))
    return n, float(n @ c)


def hemisphere_directions(count: int) -> np.ndarray:
    """(count, 3) unit vectors on the +Y hemisphere, Fibonacci spiral, plus the 3 axes."""
    i = np.arange(count) + 0.5
    y = i / count
    r = np.sqrt(np.maximum(0.0, 1 - y * y))
    phi = np.pi * (3 - np.sqrt(5)) * i
    d = np.stack([r * np.cos(phi), y, r * np.sin(phi)], 1)
    return np.concatenate([np.eye(3), d])


def element_extents(el: Elements, normals: np.ndarray, idx: np.ndarray | None = None,
                    dtype=np.float64):
    """Min and max of n.v over each element's vertices: (E', N) arrays for (N,3) normals.

    idx: subset of elements, default all. Elements are grouped by vertex count so that the
    reduction is a dense (n, count, N) max/min (cards: 4 vertices, triangles: 3).
    """
    normals = np.atleast_2d(np.asarray(normals, float)).astype(dtype)
    if idx is None:
        idx = np.arange(el.n)
    idx = np.asarray(idx, np.int64)
    n_dir = len(normals)
    lo_out = np.empty((len(idx), n_dir), dtype)
    hi_out = np.empty((len(idx), n_dir), dtype)
    if len(idx) == 0:
        return lo_out, hi_out
    counts = el.ptr[idx + 1] - el.ptr[idx]
    if n_dir == 1:  # one normal: project every vertex once, then gather per element
        proj_all = el.verts @ normals[0].astype(np.float64)
        for c in np.unique(counts):
            sel = np.flatnonzero(counts == c)
            pr = proj_all[el.ptr[idx[sel]][:, None] + np.arange(c)]
            hi_out[sel, 0] = pr.max(1)
            lo_out[sel, 0] = pr.min(1)
        return lo_out, hi_out
    verts = el.verts.astype(dtype, copy=False)
    for c in np.unique(counts):
        sel = np.flatnonzero(counts == c)
        step = max(1, _CHUNK // max(int(c) * n_dir, 1))
        for s in range(0, len(sel), step):
            part = sel[s:s + step]
            rows = el.ptr[idx[part]][:, None] + np.arange(c)
            proj = verts[rows] @ normals.T  # (n, c, N)
            hi_out[part] = proj.max(1)
            lo_out[part] = proj.min(1)
    return lo_out, hi_out


def _gather_rows(ptr, idx, counts):
    """Vertex row indices of elements idx, concatenated."""
    total = int(counts.sum())
    starts = np.repeat(ptr[idx] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    return starts + np.arange(total)


def best_offset(lo: np.ndarray, hi: np.ndarray, w: np.ndarray, eps: float):
    """Exact densest rho for one normal.

    lo, hi: (E,) min/max of n.v per element; w: (E,) weights. Element e is valid for rho when
    hi_e - eps <= rho <= lo_e + eps. Returns (rho, weight) of the best interval (midpoint of
    the optimal stretch), or (nan, 0) when no element fits.
    """
    a = hi - eps
    b = lo + eps
    ok = a <= b
    if not ok.any():
        return float("nan"), 0.0
    a, b, wv = a[ok], b[ok], w[ok]
    pos = np.concatenate([a, b])
    delta = np.concatenate([wv, -wv])
    order = np.argsort(pos, kind="stable")  # starts (first half) before ends where equal
    run = np.cumsum(delta[order])
    k = int(np.argmax(run))
    p = pos[order]
    nxt = p[k + 1] if k + 1 < len(p) else p[k]
    return float(0.5 * (p[k] + nxt)), float(run[k])


def valid_mask(lo: np.ndarray, hi: np.ndarray, rho: float, eps: float) -> np.ndarray:
    return (hi - eps <= rho) & (rho <= lo + eps)


def centred_plane(el: Elements, members: np.ndarray, n: np.ndarray):
    """Offset centring the slab of ``members`` along n; returns (rho, max error)."""
    lo, hi = element_extents(el, n[None], members)
    top, bot = hi.max(), lo.min()
    rho = 0.5 * (top + bot)
    return float(rho), float(0.5 * (top - bot))


def refine_plane(el, remaining, w_fn, n, eps, members, refits=3):
    """Least-squares refits of a plane: PCA over the members, exact rho sweep over remaining.

    Keeps a refit only while it carries more weight. An element of weight 0 (``w_fn``: outside
    the angle bound, projected_weight) is never a member. Returns (n, members).
    """
    best_w = w_fn(n)[members].sum() if len(members) else 0.0
    for _ in range(refits):
        if len(members) == 0:
            break
        rows = _gather_rows(el.ptr, remaining[members], el.ptr[remaining[members] + 1] - el.ptr[remaining[members]])
        wts = np.repeat(el.area[remaining[members]] / np.diff(el.ptr)[remaining[members]],
                        np.diff(el.ptr)[remaining[members]])
        n2, _ = fit_plane(el.verts[rows], wts)
        lo, hi = element_extents(el, n2[None], remaining)
        w2 = w_fn(n2)
        rho2, _ = best_offset(lo[:, 0], hi[:, 0], w2, eps)
        if not np.isfinite(rho2):
            break
        m2 = np.flatnonzero(valid_mask(lo[:, 0], hi[:, 0], rho2, eps) & (w2 > 0))
        tot = w2[m2].sum()
        if tot <= best_w * (1 + 1e-9) or len(m2) == 0:
            break
        n, members, best_w = n2, m2, tot
    return n, members


def projected_weight(el: Elements, floor: float = 0.05, min_cos: float = 0.0):
    """Weight function n -> (E,) area * (floor + (1-floor)|n_e . n|) (Décoret's projected area),
    0 for the elements whose normal is further than the angle bound from n (|n_e . n| < min_cos):
    those a plane may not carry."""

    def w(n):
        c = np.abs(el.normal @ n)
        return np.where(c >= min_cos, el.area * (floor + (1 - floor) * c), 0.0)

    return w


def greedy_planes(el: Elements, eps: float, center: np.ndarray, radius: float,
                  directions: int = 250, penalty: float = 1.0, refits: int = 3,
                  grid_elements: int = GRID_ELEMENTS, max_planes: int | None = None,
                  max_angle: float = 90.0):
    """Décoret-style greedy in discretised plane space. Returns list of (normal, member elems).

    eps: absolute tolerance (m). center/radius: bounding sphere (rho range).
    max_angle: degrees (90: Décoret's distance bound alone). A face projected onto a plane at
    angle t keeps cos t of its coverage, averaged over view directions (ground-truth.md).
    grid_elements: at most this many elements populate the density grid (an evenly spaced
    subset in canonical order); the grid only proposes candidate planes, membership is always
    decided exactly over all remaining elements, and the grid is rebuilt from the remaining
    elements once most of its sample is used up. Keeps the cost O(E) for large plants.
    max_planes: stop as soon as more planes than this are needed (the count search only needs
    to know that); the partial list is returned.
    """
    E = el.n
    dirs = hemisphere_directions(directions)
    n_dir = len(dirs)
    rho0 = (dirs @ center - radius).astype(np.float32)
    d_rho = max(eps / 2.0, 2 * radius / 4096)
    n_rho = int(np.ceil(2 * radius / d_rho)) + 2
    n_cell = n_dir * (n_rho + 1)
    diff = np.zeros(n_cell)
    min_cos = float(np.cos(np.radians(max_angle))) if max_angle < 90.0 else 0.0
    cosw = projected_weight(el, min_cos=min_cos)
    dirs32 = dirs.astype(np.float32)
    base = (np.arange(n_dir) * (n_rho + 1))[None, :]
    e_d = np.float32(eps / d_rho)
    in_grid = np.zeros(E, bool)

    def contribute(idx, sign):
        """Add (+1) or remove (-1) elements idx from the density grid (difference array), in
        place in float32 (the same operations as plain expressions, fewer temporaries)."""
        step = max(1, _CHUNK // (4 * n_dir))
        for s in range(0, len(idx), step):
            sub = idx[s:s + step]
            lo, hi = element_extents(el, dirs32, sub, np.float32)
            w = np.abs(el.normal[sub].astype(np.float32) @ dirs32.T)
            w = np.where(w >= np.float32(min_cos), w, np.float32(np.nan))  # NaN: outside the angle
            w *= np.float32(0.95)
            w += np.float32(0.05)
            w *= el.area[sub, None].astype(np.float32)
            for x in (hi, lo):  # bin coordinates (extent - rho0) / d_rho - 0.5
                np.subtract(x, rho0, out=x)
                x /= np.float32(d_rho)
                x -= np.float32(0.5)
            # with Décoret's miss penalty: planes that cut an element just out of eps
            bands = [(e_d, (1 + penalty) * sign)] + ([(2 * e_d, -penalty * sign)] if penalty > 0 else [])
            b0, b1, wt = np.empty_like(hi), np.empty_like(lo), np.empty_like(w)
            for reach, scale in bands:
                np.clip(np.ceil(np.subtract(hi, reach, out=b0), out=b0), 0, n_rho, out=b0)
                np.clip(np.floor(np.add(lo, reach, out=b1), out=b1), -1, n_rho - 1, out=b1)
                b1 += 1
                # no valid bin, or outside the angle bound (NaN): no weight (a zero adds
                # nothing wherever b1 < b0 lands in the row)
                np.multiply(w, np.float32(scale), out=wt)
                np.copyto(wt, np.float32(0), where=(b1 <= b0) | np.isnan(wt))
                for b, sgn in ((b0, 1.0), (b1, -1.0)):
                    i = b.astype(np.int64)
                    i += base
                    diff[:] += sgn * np.bincount(i.ravel(), wt.ravel(), minlength=n_cell)

    def fill(remaining):
        diff[:] = 0
        in_grid[:] = False
        take = remaining
        if len(take) > grid_elements:
            take = remaining[np.linspace(0, len(remaining) - 1, grid_elements).astype(np.int64)]
        in_grid[take] = True
        contribute(take, +1.0)
        return len(take)

    remaining = np.arange(E)
    sample_size = fill(remaining)
    planes = []
    while len(remaining):
        if max_planes is not None and len(planes) > max_planes:
            break
        left_in_grid = int(in_grid[remaining].sum())
        if left_in_grid < 0.1 * sample_size and left_in_grid < len(remaining):
            sample_size = fill(remaining)
        dens = np.cumsum(diff.reshape(n_dir, n_rho + 1), axis=1)[:, :n_rho]
        flat = int(np.argmax(dens))
        members = np.zeros(0, np.int64)
        if dens.flat[flat] > 1e-9 * float(el.area[remaining].sum()):
            j, b = divmod(flat, n_rho)
            n = dirs[j]
            rho = float(rho0[j]) + (b + 0.5) * d_rho
            lo, hi = element_extents(el, n[None], remaining)
            members = np.flatnonzero(valid_mask(lo[:, 0], hi[:, 0], rho, eps) & (cosw(n)[remaining] > 0))
        if len(members) == 0:
            # Nothing dense left: seed from the largest remaining element's own plane.
            seed = remaining[int(np.argmax(el.area[remaining]))]
            n = el.normal[seed] if np.linalg.norm(el.normal[seed]) > 0.5 else \
                fit_plane(el.verts[el.ptr[seed]:el.ptr[seed + 1]])[0]
            lo, hi = element_extents(el, n[None], remaining)
            w_seed = cosw(n)[remaining]
            rho, _ = best_offset(lo[:, 0], hi[:, 0], w_seed, eps)
            if np.isfinite(rho):
                members = np.flatnonzero(valid_mask(lo[:, 0], hi[:, 0], rho, eps) & (w_seed > 0))
            if len(members) == 0:  # the seed fits no plane within eps: its own billboard
                members = np.flatnonzero(remaining == seed)
                one = Elements(el.verts[el.ptr[seed]:el.ptr[seed + 1]], np.array([0, el.ptr[seed + 1] - el.ptr[seed]]),
                               el.area[seed:seed + 1], el.normal[seed:seed + 1],
                               el.centroid[seed:seed + 1], np.zeros(0, np.int64))
                n = element_planes(one)[0][0]
                planes.append((n, remaining[members]))
                if in_grid[seed]:
                    contribute(remaining[members], -1.0)
                remaining = np.delete(remaining, members)
                continue
        n, members = refine_plane(el, remaining, lambda m: cosw(m)[remaining], n, eps, members, refits)
        chosen = remaining[members]
        planes.append((n, chosen))
        contribute(chosen[in_grid[chosen]], -1.0)
        remaining = np.delete(remaining, members)
    return planes


def kmeans_planes(el: Elements, eps: float | None, k_init: int = 1, k_fixed: int | None = None,
                  seed: int = 0, iters: int = 8, max_rounds: int = 200):
    """Huang-style k-means over planes. Returns list of (normal, member elems).

    eps (m): planes are added at out-of-tolerance elements until every element is within eps
    (elements that fit no plane end alone). k_fixed: run plain k-planes with that count instead.
    """
    rng = np.random.default_rng(seed)
    E = el.n
    w = el.area
    wrows = np.repeat(el.area / np.diff(el.ptr), np.diff(el.ptr))
    vel = el.vert_elem()

    own_n, own_rho, own_err = element_planes(el)
    oversize = own_err > (eps if eps is not None else np.inf)

    def seeds(cands, k):
        # Area-weighted random choice, reproducible from the seed.
        p = w[cands] / w[cands].sum()
        k = min(k, len(cands))
        return rng.choice(cands, size=k, replace=False, p=p)

    k0 = k_fixed if k_fixed is not None else k_init
    first = np.sort(seeds(np.arange(E), max(1, min(k0, E))))
    normals, offs = own_n[first].copy(), own_rho[first].copy()

    def errors(normals, offs):
        lo, hi = element_extents(el, normals)
        return np.maximum(hi - offs, offs - lo)

    def refit(assign, normals, offs):
        # Weighted PCA plane per cluster, then the minimax (centred) offset along it.
        va = assign[vel]
        order = np.argsort(va, kind="stable")
        bounds = np.searchsorted(va[order], np.arange(len(normals) + 1))
        for k in range(len(normals)):
            rows = order[bounds[k]:bounds[k + 1]]
            if len(rows) == 0:
                continue
            n, _ = fit_plane(el.verts[rows], wrows[rows])
            proj = el.verts[rows] @ n
            normals[k] = n
            offs[k] = 0.5 * (proj.max() + proj.min())
        return normals, offs

    for _ in range(max_rounds):
        for _ in range(iters):
            err = errors(normals, offs)
            assign = np.argmin(err, axis=1)
            normals, offs = refit(assign, normals, offs)
        err = errors(normals, offs)
        assign = np.argmin(err, axis=1)
        if k_fixed is not None:
            break
        # Elements that fit no plane even alone are left for the end (own billboards).
        bad = np.flatnonzero((err[np.arange(E), assign] > eps) & ~oversize)
        if len(bad) == 0:
            break
        add = np.sort(seeds(bad, max(1, len(normals) // 4)))
        normals = np.concatenate([normals, own_n[add]])
        offs = np.concatenate([offs, own_rho[add]])
    # Drop empty planes; out-of-tolerance leftovers (eps mode) get their own plane.
    out = []
    if eps is not None and k_fixed is None:
        bad = err[np.arange(E), assign] > eps
        assign = np.where(bad, -1, assign)
    for k in range(len(normals)):
        m = np.flatnonzero(assign == k)
        if len(m):
            out.append((normals[k], m))
    for e in np.flatnonzero(assign < 0):
        out.append((own_n[e], np.array([e])))
    return out


def element_planes(el: Elements):
    """Per-element least-squares planes, batched: normals (E,3), offsets (E,), half-thickness (E,).

    The normal is the element's smallest PCA axis, except where the element is flat enough that
    its area-weighted face normal fits equally well (keeps planar cards exactly on their plane).
    """
    vel = el.vert_elem()
    cnt = np.diff(el.ptr).astype(float)
    d = el.verts - el.centroid[vel]
    cov = np.zeros((el.n, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(vel, d[:, i] * d[:, j], minlength=el.n)
    cov /= np.maximum(cnt, 1)[:, None, None]
    _, vec = np.linalg.eigh(cov)
    pca = canonical_sign(vec[:, :, 0])
    normals = np.where((np.linalg.norm(el.normal, axis=1) > 0.5)[:, None], el.normal, pca)
    proj = np.einsum("ij,ij->i", el.verts, normals[vel])
    hi = np.maximum.reduceat(proj, el.ptr[:-1]) if el.n else np.zeros(0)
    lo = np.minimum.reduceat(proj, el.ptr[:-1]) if el.n else np.zeros(0)
    t_own = 0.5 * (hi - lo)
    # PCA may be thinner than the face normal for folded elements: keep the thinner one.
    proj2 = np.einsum("ij,ij->i", el.verts, pca[vel])
    hi2 = np.maximum.reduceat(proj2, el.ptr[:-1]) if el.n else np.zeros(0)
    lo2 = np.minimum.reduceat(proj2, el.ptr[:-1]) if el.n else np.zeros(0)
    t_pca = 0.5 * (hi2 - lo2)
    use_pca = t_pca < t_own - 1e-12
    normals = np.where(use_pca[:, None], pca, normals)
    rho = np.where(use_pca, 0.5 * (hi2 + lo2), 0.5 * (hi + lo))
    return normals, rho, np.minimum(t_own, t_pca)
