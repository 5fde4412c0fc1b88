"""Leaf cards as the cluster stage sees them: which faces form one card (``leaf_groups``) and
which curved cards are split into their triangles before the plane search (``split_curved_cards``).
"""
from __future__ import annotations

import numpy as np

from pipeline.model import Plant


def leaf_groups(plant: Plant) -> np.ndarray:
    """(F,) int64 card id per face (>= 0) or -1 for bark.

    Uses plant.leaf_id; when it has no card at all but leaf-role faces exist (cleanup not run),
    connected components of leaf faces over shared vertex positions are used instead.
    """
    lid = np.asarray(plant.leaf_id, np.int64)
    if np.any(lid >= 0):
        return lid
    leaf = plant.is_leaf_face()
    if not leaf.any():
        return lid
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    idx = np.flatnonzero(leaf)
    _, vid = np.unique(plant.positions, axis=0, return_inverse=True)
    fv = vid.ravel()[plant.faces[idx]]
    nv = int(fv.max()) + 1
    rows = np.repeat(np.arange(len(idx)), 3)
    g = coo_matrix((np.ones(len(rows)), (rows, len(idx) + fv.ravel())), shape=(len(idx) + nv,) * 2)
    _, comp = connected_components(g, directed=False)
    out = np.full(plant.n_faces, -1, np.int64)
    out[idx] = comp[: len(idx)]
    return out


def split_curved_cards(plant: Plant, groups: np.ndarray, max_spread_deg: float) -> np.ndarray:
    """(F,) card ids with every card whose faces' normals stray more than ``max_spread_deg``
    (degrees) from the card's area-weighted mean plane split into one element per triangle (new
    ids after the largest); flat cards and bark (-1) unchanged.

    Why: the angle bound (ClusterSettings.max_angle) is decided per element from its mean
    normal, so a curved card (a leaf clump folded over 45-90 degrees, the flower bushes' 20-face
    cards) is flattened onto one plane and its parts seen edge-on there vanish from the
    billboards (coverage 0.892 of the path tracer's, 0.952 split); split, each triangle meets
    the bound on a plane of its own orientation (the greedy regroups the coplanar ones). A plane
    is unoriented: a face and its flipped twin count as parallel.
    """
    g = np.asarray(groups, np.int64)
    leaf = np.flatnonzero(g >= 0)
    if not len(leaf):
        return g
    n = plant.face_normals()[leaf]  # (L, 3) unit, zero rows for degenerate faces
    area = plant.face_areas()[leaf]
    ids, inv = np.unique(g[leaf], return_inverse=True)
    # mean plane: the dominant eigenvector of the area-weighted normal scatter per card (sign-free)
    scatter = np.zeros((len(ids), 3, 3))
    np.add.at(scatter, inv, area[:, None, None] * n[:, :, None] * n[:, None, :])
    mean = np.linalg.eigh(scatter)[1][:, :, -1]  # (G, 3), unit
    cosang = np.abs(np.einsum("ij,ij->i", n, mean[inv]))
    worst = np.full(len(ids), 1.0)
    np.minimum.at(worst, inv, np.where(area > 0, cosang, 1.0))
    curved = worst < np.cos(np.radians(max_spread_deg))
    if not curved.any():
        return g
    out = g.copy()
    split = leaf[curved[inv]]
    out[split] = int(g.max()) + 1 + np.arange(len(split))
    return out
