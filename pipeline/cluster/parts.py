"""Separate plants in one asset: the error bound relative to each one's own size.

An asset may hold several plants apart from each other (the shared "Flower Bushes" holds three
bushes at 0.45, 0.39 and 0.21 of the asset's diameter). The cluster's tolerance is a fraction of
the diameter, so with the whole asset's diameter each bush was flattened with 2.2-4.8x the bound
a plant of its own size gets, and its billboards lost 5 % of the coverage (0.95 of the original
LoD's, 0.89-1.02 per view; with the bound at half the size, 0.98: docs/accuracy/ground-truth.md,
"Separate plants in one asset"). So the cloud is searched part by part, each part with
``epsilon * part diameter``; a single plant is one part and its cloud is unchanged.

A *part* is a set of faces joined through space: faces whose vertices fall in the same or
neighbouring cells of a grid with cells of ``PART_LINK`` of the diameter, or that share a
vertex; the parts of at least ``PART_JOIN`` of the diameter count as one. Leaves float off
their twigs by far less than that, so each of the nine reference plants is one part (the leaf
cards of the ez-tree plants, the willow, the generated grass patch).

Why not trimesh's connected components: they follow shared vertices, and a leaf card shares none
with its twig; the link has to be a distance.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import scipy.ndimage as ndi
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from pipeline.cluster import planes as pl

# Cell size of the grid that joins faces into parts, as a fraction of the diameter: faces further
# apart than about one cell (5-10 %) are separate plants. Every reference plant is one part at
# this size and at 0.02 (their largest gap is under 2 % of the diameter).
PART_LINK = 0.05
# Parts at least this fraction of the asset's diameter are searched together, as one: their own
# bound would be at most 2x finer, and together they keep the planes they share (the hard case of
# leaf rows and a bark strip in one plane, parts of 0.68, 0.68 and 0.84: one billboard, not 2).
PART_JOIN = 0.5


def face_parts(positions: np.ndarray, faces: np.ndarray, diameter: float,
               link: float = PART_LINK, join: float = PART_JOIN) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Part label of every face, each part's diameter and bounds centre.

    positions: (V, 3) m. faces: (F, 3) vertex indices. diameter: the plant's (m). Parts of at
    least ``join`` (``PART_JOIN``) of the diameter are one part together.
    Returns (labels (F,) int64 in 0..P-1, ordered by each part's first face; diameters (P,) m,
    the bounding-box diagonal of each part's vertices; centres (P, 3), of those boxes)."""
    x = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    if len(f) == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3))
    cell = max(float(link) * float(diameter), 1e-300)
    used = np.unique(f)
    vox = np.floor((x[used] - x[used].min(0)) / cell).astype(np.int64)
    grid = np.zeros(tuple(vox.max(0) + 1), bool)
    grid[tuple(vox.T)] = True
    lab, n = ndi.label(grid, structure=np.ones((3, 3, 3), bool))
    vlab = np.full(len(x), -1, np.int64)
    vlab[used] = lab[tuple(vox.T)] - 1
    # cells joined by a face whose vertices lie further apart than a cell (long bark faces)
    fl = vlab[f]
    a = np.concatenate([fl[:, 0], fl[:, 1]])
    b = np.concatenate([fl[:, 1], fl[:, 2]])
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    raw = comp[fl[:, 0]]
    # relabel in order of first face (deterministic, independent of the grid's origin)
    ids, first = np.unique(raw, return_index=True)
    remap = np.empty(int(ids.max()) + 1, np.int64)
    remap[ids[np.argsort(first)]] = np.arange(len(ids))
    labels = remap[raw]
    diam, _ = _boxes(x, f, labels)
    big = np.flatnonzero(diam >= float(join) * float(diameter))
    if len(big) > 1:  # the large parts as one (label of the first), then relabelled in order
        labels = np.where(np.isin(labels, big), big[0], labels)
        _, labels = np.unique(labels, return_inverse=True)
    diam, centre = _boxes(x, f, labels)
    return labels.astype(np.int64), diam, centre


def _boxes(x, f, labels):
    """(P,) bounding-box diagonal and (P, 3) box centre of each part's vertices, in one pass over
    the face corners (a soup of scattered triangles has thousands of parts)."""
    n = int(labels.max()) + 1
    corner = np.repeat(labels, 3)
    pts = x[f.ravel()]
    lo, hi = np.full((n, 3), np.inf), np.full((n, 3), -np.inf)
    np.minimum.at(lo, corner, pts)
    np.maximum.at(hi, corner, pts)
    return np.linalg.norm(hi - lo, axis=1), 0.5 * (lo + hi)


def subset(el: pl.Elements, idx: np.ndarray) -> pl.Elements:
    """The elements ``idx`` of ``el`` as their own Elements (canonical order kept; no face_elem)."""
    idx = np.asarray(idx, np.int64)
    counts = np.diff(el.ptr)[idx]
    rows = pl._gather_rows(el.ptr, idx, counts)
    ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return pl.Elements(el.verts[rows], ptr, el.area[idx], el.normal[idx], el.centroid[idx],
                       np.zeros(0, np.int64))


def element_parts(el: pl.Elements, bb_faces: np.ndarray, face_labels: np.ndarray) -> np.ndarray:
    """(E,) part of each element: the part of its first face (an element's faces are one card,
    which lies in one part)."""
    part = np.full(el.n, -1, np.int64)
    fe = np.asarray(el.face_elem, np.int64)
    part[fe[::-1]] = face_labels[bb_faces][::-1]
    return part


def greedy_by_part(el: pl.Elements, part: np.ndarray, eps_part: np.ndarray, diam: np.ndarray,
                   centre: np.ndarray, **kw) -> list:
    """pl.greedy_planes over each part alone, as the part baked alone would be searched (its own
    bounding sphere, its own tolerance); planes in part order.

    part: (E,) part of each element. eps_part, diam: (P,) tolerance and diameter of each part (m);
    centre: (P, 3) its bounds centre. kw: greedy_planes' other arguments.
    Returns [(normal, element indices of ``el``)]."""
    out = []
    for p in np.unique(part):
        idx = np.flatnonzero(part == p)
        sub = subset(el, idx)  # searched centred on the part, as cluster_plant centres a plant
        sub = dataclasses.replace(sub, verts=sub.verts - centre[p], centroid=sub.centroid - centre[p])
        found = pl.greedy_planes(sub, float(eps_part[p]), np.zeros(3), 0.5 * float(diam[p]), **kw)
        out += [(n, idx[m]) for n, m in found]
    return out
