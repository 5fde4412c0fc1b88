"""Sample points of the transfer: every vertex, plus barycentric lattice points on large leaf
triangles, with their normals, source-exclusion rules and translucency ratios; and the least
squares fit that turns point values back into vertex values (pipeline/transfer/stage.py's module
docstring says what is estimated at them).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.model import Plant, first_corner
from pipeline.transfer import covered

CARD_NORMAL_MIN_RATIO = 0.985  # |sum a n| / sum a below this: the card is not flat (faces ~10 deg
# apart or more) and each point takes its own face's normal, as the path tracer shades it: the
# flower bushes' curved cards (ratio ~0.87) under a white sky 0.954 -> 0.967 of the path tracer's,
# a folded card's mean light 0.986 -> 0.90 against a brute force of 0.898 (docs/transfer.md)
NORMAL_CANCEL_RATIO = 1e-3  # a vertex's |sum a n| / sum a below this: its faces cancel

if TYPE_CHECKING:  # annotations only: stage imports this module
    from pipeline.transfer.stage import Scene, TransferSettings


def two_sided_faces(plant: Plant, two_sided: bool = True) -> np.ndarray:
    """(F,) bool: faces with a back-side transfer: double-sided *leaf* faces. Bark is opaque
    and its back is inside the branch, so it is one-sided even when flagged double-sided (the
    willow's glTF marks every material doubleSided)."""
    if not two_sided:
        return np.zeros(plant.n_faces, bool)
    return np.asarray(plant.double_sided, bool) & plant.is_leaf_face()


def back_side_faces(plant: Plant, ratio: np.ndarray, two_sided: bool = True) -> np.ndarray:
    """(F,) bool: faces with a back side (back-side transfer, back-hemisphere rays): the
    double-sided leaf faces (``two_sided_faces``) and every face of a translucent material
    (``ratio`` (M, 3) tau / rho per material). The others (bark) are one-sided."""
    fmat = np.asarray(plant.face_material, np.int64)
    return two_sided_faces(plant, two_sided) | np.any(np.asarray(ratio)[fmat] > 0, axis=1)




@dataclass
class SamplePoints:
    """pos (P, 3) world, normal (P, 3) unit, src (P,) the face the point's rays skip (-1 none),
    skip_vertex (P,) the welded vertex whose one-ring they skip (-1 none), ratio (P, 3) tau/rho,
    back (P,) bool cast the -n hemisphere. The first n_vertices rows are the vertices; the rest
    are extra points with ``extra_face`` (E,) and barycentric ``extra_bary`` (E, 3)."""

    pos: np.ndarray
    normal: np.ndarray
    src: np.ndarray
    ratio: np.ndarray
    back: np.ndarray
    n_vertices: int
    extra_face: np.ndarray
    extra_bary: np.ndarray
    used: np.ndarray  # (V,) bool vertex belongs to some face
    skip_vertex: np.ndarray | None = None  # (P, 2) welded vertex pair (pipeline/transfer/rays.py), -1 none
    # covered layout (pipeline/transfer/covered.py): (E,) fit weights, (V,) vertices fitted, not cast
    extra_weight: np.ndarray | None = None
    fitted_only: np.ndarray | None = None
    # (E,) how much of each covered point the camera sees: its shadowed sky light, both sides
    # (covered.seen_weights, set after the direct pass); None: area weights alone
    seen: np.ndarray | None = None
    # (P,) uint64 names of the points for their random frame rotation (sample_keys); None: 0..P-1
    key: np.ndarray | None = None

    def cast_rows(self) -> np.ndarray:
        """Indices of the points that cast rays (all but the ``fitted_only`` vertices)."""
        if self.fitted_only is None:
            return np.arange(len(self.pos))
        return np.nonzero(np.concatenate([~self.fitted_only, np.ones(len(self.pos) - self.n_vertices, bool)]))[0]

    def rows(self, idx: np.ndarray) -> "SamplePoints":
        """The points ``idx`` alone (what the backends see: no vertex rows, no fit layout)."""
        return SamplePoints(self.pos[idx], self.normal[idx], self.src[idx], self.ratio[idx], self.back[idx], 0,
                            np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, bool),
                            None if self.skip_vertex is None else self.skip_vertex[idx],
                            key=None if self.key is None else self.key[idx])

    def skip(self) -> np.ndarray:
        """(P, 4) int32 source exclusion rules of the points' rays (pipeline/transfer/rays.py)."""
        out = np.full((len(self.src), 4), -1, np.int32)
        out[:, 0] = self.src
        if self.skip_vertex is not None:
            out[:, 1:3] = self.skip_vertex
        return out


KEY_RANK_BITS = 20  # an extra point's key holds its rank among its face's points in these bits


def sample_keys(plant: Plant, extra_face: np.ndarray) -> np.ndarray:
    """(V + E,) uint64 names of the sample points, from the faces' places in the loaded mesh
    (``Plant.face_keys``), not from the points' indices: a vertex is named by the first face
    corner that uses it (min over its corners of 3 * source face + corner), an extra point by
    its face and its rank among that face's points (``extra_face`` (E,) face indices, in layout
    order). The low bit keeps the two kinds apart. A weld, a dropped face or a vertex split then
    re-draws the directions of the points it touches alone: with the points' indices, every point
    after the first merged vertex drew other directions (the aspen translated by 1e4 m through a
    9-digit OBJ, whose cleanup welds 35 more vertices, moved by the seed noise: docs/transfer.md).
    Vertices no face uses are named after all corners."""
    fk = plant.face_keys()
    vk = first_corner(plant.faces, plant.n_vertices, fk)
    ef = np.asarray(extra_face, np.int64)
    order = np.argsort(ef, kind="stable")
    first = np.searchsorted(ef[order], ef[order], side="left")
    rank = np.empty(len(ef), np.int64)
    rank[order] = np.arange(len(ef)) - first
    if len(ef) and int(rank.max()) >= 1 << KEY_RANK_BITS:
        raise ValueError(f"sample_keys: a face holds more than 2^{KEY_RANK_BITS} extra points")
    ek = (fk[ef] << KEY_RANK_BITS) + rank
    return np.concatenate([2 * vk.astype(np.uint64), 2 * ek.astype(np.uint64) + 1])


def _scatter_add(faces: np.ndarray, per_face: np.ndarray, v: int) -> np.ndarray:
    """(V, ...) sums of per-face values (F, ...) over each vertex's faces (np.bincount)."""
    idx = faces.ravel()
    flat = np.repeat(per_face.reshape(len(faces), -1), 3, axis=0)
    out = np.stack([np.bincount(idx, flat[:, j], v) for j in range(flat.shape[1])], axis=1)
    return out.reshape((v,) + per_face.shape[1:])


def plant_card_normal_defined(plant: Plant) -> np.ndarray:
    """(F,) bool: the face lies on a leaf card whose area-weighted normal is well defined, i.e.
    |sum_f a_f n_f| >= CARD_NORMAL_MIN_RATIO * sum_f a_f over the card. A card of faces of both
    orientations (the flower bushes have cards of reversed pairs that cleanup does not merge)
    sums to ~0, and the direction of that sum is rounding noise: a 1e-7 rescaling of the input
    turned such points' normals by up to 180 degrees. Nor is a curved card's (the flower bushes'
    leaves, grass blades: their faces lie up to tens of degrees off the mean, and the mean
    hemisphere reaches below the face). Those faces use their own normals."""
    leaf = np.asarray(plant.leaf_id, np.int64)
    on_card = leaf >= 0
    if not on_card.any():
        return on_card
    nid = int(leaf.max()) + 1
    area = plant.face_areas()
    wn = plant.face_normals() * area[:, None]
    card_n = np.stack([np.bincount(leaf[on_card], wn[on_card, k], nid) for k in range(3)], axis=1)
    card_a = np.bincount(leaf[on_card], area[on_card], nid)
    ok = np.linalg.norm(card_n, axis=1) >= CARD_NORMAL_MIN_RATIO * card_a
    return on_card & ok[np.maximum(leaf, 0)]


def vertex_normals(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) unit normals (area-weighted face normals; leaf cards share the card normal) and
    (V,) the largest adjacent face (-1 for unused vertices)."""
    v = plant.n_vertices
    faces = np.asarray(plant.faces, np.int64)
    fn = plant.face_normals()
    area = plant.face_areas()
    wn = fn * area[:, None]
    # leaf cards: area-weighted normal of the whole card (where it is well defined)
    leaf = np.asarray(plant.leaf_id, np.int64)
    on_card = plant_card_normal_defined(plant)
    if on_card.any():
        nid = int(leaf.max()) + 1
        card_n = np.stack([np.bincount(leaf[on_card], wn[on_card, k], nid) for k in range(3)], axis=1)
        ln = np.linalg.norm(card_n, axis=1, keepdims=True)
        card_n = np.divide(card_n, ln, out=np.zeros_like(card_n), where=ln > 0)
        wn = wn.copy()
        wn[on_card] = card_n[leaf[on_card]] * area[on_card, None]
    acc = _scatter_add(faces, wn, v)
    ln = np.linalg.norm(acc, axis=1, keepdims=True)
    adjacent_area = _scatter_add(faces, area[:, None], v)
    # largest adjacent face per vertex
    corner_v = faces.ravel()
    corner_f = np.repeat(np.arange(len(faces)), 3)
    order = np.lexsort((area[corner_f], corner_v))
    best = np.full(v, -1, np.int64)
    best[corner_v[order]] = corner_f[order]  # last (largest area) wins
    fallback = np.where(best[:, None] >= 0, fn[np.maximum(best, 0)], np.array([0.0, 1.0, 0.0]))
    fb_ok = np.linalg.norm(fallback, axis=1, keepdims=True) > 0.5
    fallback = np.where(fb_ok, fallback, np.array([0.0, 1.0, 0.0]))
    # a sum that (nearly) cancels (faces of opposite orientation meeting at the vertex) has a
    # direction set by rounding: the largest adjacent face instead
    strong = ln > np.maximum(NORMAL_CANCEL_RATIO * adjacent_area, 1e-12 * max(float(area.max(initial=0.0)), 1e-300))
    n = np.where(strong, acc / np.where(ln > 0, ln, 1.0), fallback)
    return n, best


def sample_points(plant: Plant, scene: Scene, settings: TransferSettings) -> SamplePoints:
    faces = np.asarray(plant.faces, np.int64)
    fmat = np.asarray(plant.face_material, np.int64)
    v = plant.n_vertices
    vn, best = vertex_normals(plant)
    used = best >= 0
    face_ratio = scene.ratio[fmat]  # (F, 3)
    face_back = back_side_faces(plant, scene.ratio, settings.two_sided)
    # per-vertex ratio: area-weighted over adjacent faces
    w = scene.face_area
    sums = _scatter_add(faces, np.concatenate([face_ratio * w[:, None], w[:, None], face_back[:, None]], axis=1), v)
    rat, wsum, back_v = sums[:, :3], sums[:, 3], sums[:, 4] > 0
    rat = np.divide(rat, wsum[:, None], out=np.zeros_like(rat), where=wsum[:, None] > 0)
    pos = [plant.positions]
    nrm = [vn]
    src = [np.full(v, -1, np.int64)]  # a vertex's rays skip its one-ring, not one face
    skipv = [np.stack([np.where(used, scene.vertex_id, -1), np.full(v, -1)], axis=1)]
    ratio = [rat]
    back = [back_v]
    ef = np.zeros(0, np.int64)
    eb = np.zeros((0, 3))
    ew = fitted = None
    if settings.extra_points and settings.point_layout == "covered":
        lay = covered.covered_layout(plant, scene.face_area, len(extra_point_layout(plant, scene, settings)[0]),
                                     int(settings.covered_density))
        ef, eb, ew, fitted = lay.face, lay.bary, lay.weight, lay.skip
    elif settings.extra_points:
        ef, eb = extra_point_layout(plant, scene, settings)
    if len(ef):
        p = plant.positions[faces[ef]]
        pos.append(np.einsum("ek,ekd->ed", eb, p))
        # card normal: the same normal the card's vertices use (average of corner normals); on
        # a card without a well-defined normal the face's own
        cn = np.einsum("ek,ekd->ed", eb, vn[faces[ef]])
        ln = np.linalg.norm(cn, axis=1, keepdims=True)
        own = ~plant_card_normal_defined(plant)[ef, None] | (ln <= 1e-12)
        cn = np.where(own, scene.face_normal[ef], cn / np.where(ln > 0, ln, 1))
        nrm.append(cn)
        src.append(ef)
        skipv.append(_edge_rule(scene.corners[ef], eb))
        ratio.append(face_ratio[ef])
        back.append(face_back[ef])
    return SamplePoints(np.concatenate(pos), np.concatenate(nrm), np.concatenate(src).astype(np.int64),
                        np.concatenate(ratio), np.concatenate(back), v, ef, eb, used,
                        np.concatenate(skipv).astype(np.int64), ew, fitted, key=sample_keys(plant, ef))


def _edge_rule(corners: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(E, 2) welded vertex pair of the edge each extra point lies on ((-1, -1) inside the face):
    its rays then ignore both faces of that edge (pipeline/transfer/rays.py)."""
    out = np.full((len(bary), 2), -1, np.int64)
    zero = bary <= 0
    on_edge = zero.sum(1) == 1
    k = np.argmax(zero, axis=1)
    for j in range(3):
        m = on_edge & (k == j)
        out[m, 0] = corners[m, (j + 1) % 3]
        out[m, 1] = corners[m, (j + 2) % 3]
    return out


def extra_point_layout(plant: Plant, scene: Scene, settings: TransferSettings):
    """Extra points on large leaf triangles: (E,) face ids and (E, 3) barycentrics."""
    leaf = plant.is_leaf_face()
    area = scene.face_area
    if not leaf.any():
        return np.zeros(0, np.int64), np.zeros((0, 3))
    spacing = settings.extra_spacing * max(plant.bounding_sphere_diameter(), 1e-300)
    cap = max(int(settings.extra_max_ratio * plant.n_vertices), 64)
    for _ in range(20):
        g = np.where(leaf, np.ceil(np.sqrt(area) / spacing), 1).astype(np.int64)
        g = np.clip(g, 1, 4)
        # points of a g-subdivision minus 3 corners: (g+1)(g+2)/2 - 3
        n_extra = np.where(g > 1, (g + 1) * (g + 2) // 2 - 3, 0)
        if n_extra.sum() <= cap:
            break
        spacing *= 1.5
    faces_out, bary_out = [], []
    for gg in (2, 3, 4):
        sel = np.nonzero(g == gg)[0]
        if not len(sel):
            continue
        lat = [(i, j) for i in range(gg + 1) for j in range(gg + 1 - i)]
        lat = [(i, j) for i, j in lat if not ((i == 0 and j == 0) or (i == gg and j == 0) or (i == 0 and j == gg))]
        b = np.array([[1 - (i + j) / gg, i / gg, j / gg] for i, j in lat])
        faces_out.append(np.repeat(sel, len(b)))
        bary_out.append(np.tile(b, (len(sel), 1)))
    if not faces_out:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    return np.concatenate(faces_out), np.concatenate(bary_out)


def fit_vertices(values: np.ndarray, pts: SamplePoints, faces: np.ndarray) -> np.ndarray:
    """Least squares vertex values from vertex + extra point values (module docstring)."""
    nv = pts.n_vertices
    if pts.fitted_only is not None:
        return covered.fit_covered(values, nv, faces, pts.extra_face, pts.extra_bary, pts.extra_weight,
                                   pts.fitted_only, pts.seen)
    if len(pts.extra_face) == 0:
        return values[:nv]
    e = len(pts.extra_face)
    rows = np.repeat(np.arange(e), 3)
    cols = np.asarray(faces, np.int64)[pts.extra_face].ravel()
    wmat = sp.csr_matrix((pts.extra_bary.ravel(), (rows, cols)), shape=(e, nv))
    normal = (sp.identity(nv, format="csr") + wmat.T @ wmat).tocsc()
    flat = values.reshape(len(values), -1).astype(np.float64)
    rhs = flat[:nv] + wmat.T @ flat[nv:]
    sol = spla.splu(normal).solve(rhs)
    return sol.reshape((nv,) + values.shape[1:])
