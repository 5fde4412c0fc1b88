"""Where the transfer is sampled on leaf cards: inside the part of each card that is leaf.

Per-vertex transfer is interpolated over each face (the bake's SH atlases and the renderer's
original level of detail both do so with the face's barycentrics). On an alpha-cut leaf card the
corners lie *outside* the leaf, in the transparent part of the card, often out in the open at the
crown's edge or against the twig: values sampled there and interpolated over the card are biased
for the part the camera actually sees (a generated broadleaf came out 26 % too bright on covered
pixels). Here the sample points of a leaf face are placed where its texture passes the alpha test,
and the vertex values are *fitted* to them, so that what the bake interpolates matches the
transfer of the covered surface, area-weighted:

    min_x  sum_e w_e |sum_k b_ek x_{f_e,k} - t_e|^2  +  sum_v u_v |x_v - t_v|^2
           + LAMBDA sum_{v skipped} |x_v - mean of t_e on v's faces|^2

e: covered points (face f_e, barycentrics b_e, weight w_e = the covered area it stands for,
normalised to mean 1, times how much of it the camera sees: ``seen_weights``); v: vertices. A
vertex all of whose faces are leaf faces with covered points is *not* sampled at all (u_v = 0; the LAMBDA term keeps the system well posed where a face's
points are nearly collinear): its rays go to the covered points instead, so the ray count stays
that of the per-vertex layout (``budget`` = as many points as vertices skipped, plus the old
large-card allowance). Every other vertex (bark, leaf/bark junctions, fully transparent cards)
is sampled as before (u_v = 1).

Candidates per leaf face: the centroids of a CANDIDATE_GRID-fold subdivision (equal areas); the
covered ones (``Material.opaque_at`` at their UVs, the alpha test the rays and the bake use) are
kept, k_f of them (k_f proportional to the covered area, 1..MAX_PER_FACE) taken evenly along the
lattice order so they spread over the leaf. Points that turn out enclosed (almost no light on
either side: a needle card's base inside its branch, measured on a generated conifer) get weight 0
in the fit: nobody sees them, and their darkness would spread over the visible part of the face.

**Weighted by what is seen.** A camera outside the plant sees a point of a leaf from direction w
with the weight |n.w| vis(w) (projected area, not hidden); over all directions that is the
point's cosine-weighted visibility on that side, the DC of the light it gets from a constant sky
through the plant (``a``, ``b`` of the direct pass). The points that get the most sky are also
the ones most seen, so a card whose transfer varies across it (a needle twig: open tips, a dark
axis where the crossing card cuts it) is seen brighter than its area mean. The fit weights each
point by that visibility (``seen_weights``: front plus back, one weight for both sides,
normalised to mean 1), so the interpolated value is the transfer of the leaf as the camera sees
it. Under a constant sky, the shared pine's original LoD against the path tracer: 0.843 ->
0.923; the aspen's overshoots (daylight 1.006 -> 1.044): docs/accuracy/ground-truth.md, "The default cloud, the cut-out colour at a distance, and
the transfer as seen". An unoccluded card (one value) is unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.model import Plant

CANDIDATE_GRID = 8  # 64 equal-area candidate points per leaf face (4, the layout before, left
# small leaves on large cards to their fitted corners: the shared aspen 14 % too bright, docs/transfer.md)
MAX_PER_FACE = 16
LAMBDA = 1.0  # pull of a skipped vertex toward its faces' point mean, as much as one point: with
# 1-2 points per face (willow) and few samples a weaker pull lets noise swing the fit negative
ENCLOSED = 0.02  # a point with less than this fraction of the median light is inside geometry


@dataclass
class CoveredLayout:
    """face (E,) int64, bary (E, 3) float64 barycentrics, weight (E,) float64 (mean 1);
    skip (V,) bool vertices that cast no rays (their value is fitted from the points)."""

    face: np.ndarray
    bary: np.ndarray
    weight: np.ndarray
    skip: np.ndarray


def _candidates(g: int) -> np.ndarray:
    """(g*g, 3) barycentric centroids of the g-fold subdivision of a triangle, lattice order."""
    out = []
    for i in range(g):
        for j in range(g - i):
            out.append(((i + 1 / 3) / g, (j + 1 / 3) / g))  # upright sub-triangle
            if i + j < g - 1:
                out.append(((i + 2 / 3) / g, (j + 2 / 3) / g))  # inverted one
    b12 = np.asarray(out, np.float64)
    return np.column_stack([1 - b12.sum(1), b12])


def covered_layout(plant: Plant, face_area: np.ndarray, extra_budget: int = 0, density: int = 1) -> CoveredLayout:
    """Covered sample points on the alpha-tested leaf faces of ``plant`` (module docstring).

    face_area: (F,) face areas (any unit). extra_budget: points allowed beyond ``density`` per
    vertex skipped. Faces that are not alpha-tested leaves get none.
    """
    nv, nf = plant.n_vertices, plant.n_faces
    faces = np.asarray(plant.faces, np.int64)
    fmat = np.asarray(plant.face_material, np.int64)
    leaf = plant.is_leaf_face()
    cand = _candidates(CANDIDATE_GRID)
    nc = len(cand)
    covered = np.zeros((nf, nc), bool)
    for mi, m in enumerate(plant.materials):
        sel = np.nonzero(leaf & (fmat == mi))[0]
        if not len(sel):
            continue
        if not m.alpha_tested:  # an opaque leaf is covered everywhere
            covered[sel] = True
            continue
        uv = np.einsum("ck,fkd->fcd", cand, np.asarray(plant.uvs, np.float64)[sel]).reshape(-1, 2)
        covered[sel] = m.opaque_at(uv).reshape(len(sel), nc)
    n_cov = covered.sum(1)
    has = n_cov > 0
    # vertices whose every face is a leaf face with covered candidates cast no rays
    bad = np.zeros(nv, bool)
    np.logical_or.at(bad, faces[~has].ravel(), True)
    used = np.zeros(nv, bool)
    used[faces.ravel()] = True
    skip = used & ~bad
    if not has.any():
        return CoveredLayout(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), skip)
    area = np.asarray(face_area, np.float64) * n_cov / nc  # covered area per face
    budget = int(density) * int(skip.sum()) + int(extra_budget)
    share = area[has] / max(float(area[has].sum()), 1e-300)
    k = np.clip(np.rint(budget * share), 1, MAX_PER_FACE).astype(np.int64)
    k = np.minimum(k, n_cov[has])
    fid = np.nonzero(has)[0]
    out_f, out_b, out_w = [], [], []
    for kk in np.unique(k):
        for nn in np.unique(n_cov[fid[k == kk]]):
            grp = fid[(k == kk) & (n_cov[fid] == nn)]
            # the covered candidates of each face in lattice order, kk of them evenly spaced
            ranks = ((np.arange(kk) + 0.5) * nn / kk).astype(np.int64)
            order = np.argsort(~covered[grp], axis=1, kind="stable")[:, :nn]  # covered first
            pick = order[:, ranks]  # (G, kk) candidate index
            out_f.append(np.repeat(grp, kk))
            out_b.append(cand[pick.ravel()])
            out_w.append(np.repeat(area[grp] / kk, kk))
    w = np.concatenate(out_w)
    w = w / max(float(w.mean()), 1e-300)
    return CoveredLayout(np.concatenate(out_f), np.concatenate(out_b), w, skip)


def seen_weights(a_dc: np.ndarray, b_dc: np.ndarray, back: np.ndarray) -> np.ndarray:
    """(E,) how much of each covered point a camera outside the plant sees (module docstring): its
    cosine-weighted visibility, the DC of the front (``a_dc``, (E,)) plus, where the point has a
    back side (``back``), the back (``b_dc``) light of the direct pass, normalised to mean 1. One
    weight for both sides: every side is then the same linear fit, so a render-time remix of
    the two sides' transfer (renderer/material_override.py) stays exact."""
    w = np.maximum(np.asarray(a_dc, np.float64), 0.0) + np.where(back, np.maximum(b_dc, 0.0), 0.0)
    return w / max(float(w.mean()), 1e-300)


def note_seen(pts, a_dc: np.ndarray, b_dc: np.ndarray, back: np.ndarray) -> None:
    """Set ``pts.seen`` from the direct pass's DC of the points that cast rays (a_dc, b_dc,
    back: (Pc,), the covered points last); nothing for a layout without covered points."""
    e = len(pts.pos) - pts.n_vertices
    if pts.fitted_only is None or e == 0:
        return
    pts.seen = seen_weights(a_dc[-e:], b_dc[-e:], np.asarray(back, bool)[-e:])


def fit_covered(values: np.ndarray, n_vertices: int, faces: np.ndarray, extra_face: np.ndarray,
                extra_bary: np.ndarray, extra_weight: np.ndarray, skip: np.ndarray,
                seen: np.ndarray | None = None) -> np.ndarray:
    """Vertex values (V, ...) from the sample values ``values`` (V + E, ...) by the weighted least
    squares of the module docstring; rows of skipped vertices in ``values`` are ignored.
    seen: (E,) the points' visibility weights (``seen_weights``); None: area weights alone. The
    weights do not depend on ``values``, so the fit is one linear map (fit(a) - fit(b) =
    fit(a - b), the same for every side and coefficient)."""
    nv, e = n_vertices, len(extra_face)
    if e == 0:  # no covered point, so no vertex was skipped (covered_layout)
        return values[:nv]
    if seen is not None:
        extra_weight = extra_weight * seen
    flat = values.reshape(len(values), -1).astype(np.float64)
    # points buried inside other geometry (a needle card's base inside its branch: no ray gets
    # out, so no light either side) are never seen: they would only darken the visible rest
    light = np.abs(flat[nv:]).sum(1)
    extra_weight = np.where(light > ENCLOSED * np.median(light), extra_weight, 0.0)
    rows = np.repeat(np.arange(e), 3)
    cols = np.asarray(faces, np.int64)[extra_face].ravel()
    wmat = sp.csr_matrix((np.asarray(extra_bary, np.float64).ravel(), (rows, cols)), shape=(e, nv))
    we = sp.diags(np.asarray(extra_weight, np.float64))
    # the mean of the points on each skipped vertex's faces (area weights), its prior
    inc = sp.csr_matrix((np.repeat(np.asarray(extra_weight, np.float64), 3), (cols, rows)), shape=(nv, e))
    deg = np.asarray(inc.sum(1)).ravel()
    prior = (inc @ flat[nv:]) / np.maximum(deg, 1e-300)[:, None]
    u = np.where(skip, 0.0, 1.0)
    lam = np.where(skip, LAMBDA, 0.0)
    normal = (sp.diags(u + lam) + wmat.T @ we @ wmat).tocsc()
    rhs = u[:, None] * flat[:nv] + lam[:, None] * prior + wmat.T @ (we @ flat[nv:])
    sol = spla.splu(normal).solve(rhs)
    return sol.reshape((nv,) + values.shape[1:])
