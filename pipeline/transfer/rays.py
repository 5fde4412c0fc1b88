"""The ray rules of the transfer: one definition that every backend and the brute-force oracle follow.

All rays live in the scene's local frame (bounds centre at the origin, half diagonal 1), so every
length here is relative to the plant's size and nothing depends on where the plant stands.

* Origin: a sample point p with the unit normal n of the side a ray leaves starts its rays at
  ``p + RAY_OFFSET * n`` (float64 sum rounded once to float32, on the host; the kernels read the
  origins, they do not form them). The offset is along the normal for every coordinate (not a
  number of float ULPs per coordinate, which would tilt the offset with the position and make the
  result depend on where the point lies in the frame).
* Hits count for ``0 < t < TMAX`` (t along the unit direction, local units).
* Source exclusion: a ray from a *vertex* ignores every face that has a corner at that vertex's
  position (its one-ring, by welded position, so a vertex split at a UV seam or a non-manifold edge
  skips the faces of all its copies); a ray from a point on an edge (the edge points of the extra
  point lattice) ignores the faces of that edge; a ray from a point inside a face (extra points,
  bake texels) ignores that face. A point's rule is ``skip = (face, va, vb, -1)`` (int32, -1 for
  none): face f is ignored when f == face, or when f has a corner at welded vertex va and
  (vb < 0 or a corner at vb). Which neighbour of a shared vertex counts as "the source" is thus no choice:
  the largest-face rule it replaces flipped between two equal triangles of a quad under any
  rounding of the input. Beyond the one-ring the offset ray sees the true geometry: in the limit
  of a small offset, whether it crosses a neighbouring face depends only on the direction.
* Alpha: a hit on an alpha-tested face at barycentrics (u, v) (weights of corners 1 and 2) looks up
  uv = (1-u-v) uv0 + u uv1 + v uv2, wraps it to [0, 1), takes the texel
  (col, row) = (floor(fu w), floor((1 - fv) h)) clamped to the texture (row 0 is the top of the
  image), and the ray passes when byte/255 (float32) < the material's cutoff (float32).
* Closest hit (bounces): the smallest t among opaque hits; an exact tie in t (coincident cards)
  goes to the smaller face id in the oracle; the backends may pick either (counted as a tie).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

TMAX = 1.0e4  # ray length in local units (the plant fits in the unit ball)
RAY_OFFSET = 1.0e-5  # origin offset along the normal, local units (1e-5 of the half diagonal)
WELD_TOLERANCE = 0.25 * RAY_OFFSET  # vertices this close are one position for source exclusion


def offset_origins(local_pos: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(N, 3) local points, (N, 3) unit normals -> (N, 3) float32 ray origins p + RAY_OFFSET n."""
    p = np.asarray(local_pos, np.float32).astype(np.float64)
    n = np.asarray(normal, np.float32).astype(np.float64)
    return (p + RAY_OFFSET * n).astype(np.float32)


def corner_position_ids(local_pos: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Welded ids of the vertices by position: (V,) id per vertex and (F, 3) int32 ids of every
    face corner. Vertices closer than WELD_TOLERANCE (chains of them) share an id, so copies of a
    vertex, split at a UV seam or a non-manifold edge or stored a float ULP apart, all count as
    the one vertex whose one-ring a ray skips (scipy cKDTree pairs + connected components)."""
    p = np.asarray(local_pos, np.float64)
    f = np.asarray(faces, np.int64)
    if len(p) == 0:
        return np.zeros(0, np.int32), np.zeros((len(f), 3), np.int32)
    pairs = cKDTree(p).query_pairs(WELD_TOLERANCE, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(p), len(p)))
    _, vid = connected_components(graph, directed=False)
    vid = vid.astype(np.int32)
    return vid, vid[f].astype(np.int32)


def skipped_faces(corners: np.ndarray, face: np.ndarray, skip: np.ndarray) -> np.ndarray:
    """(n,) bool: hit faces (n,) (-1 none) a ray ignores under its rule skip (n, 4) (above);
    corners (F, 3) welded corner ids."""
    face = np.asarray(face, np.int64)
    skip = np.asarray(skip, np.int64)
    c = np.asarray(corners)[np.maximum(face, 0)]
    has_a = np.any(c == skip[:, 1:2], axis=1) & (skip[:, 1] >= 0)
    has_b = (skip[:, 2] < 0) | np.any(c == skip[:, 2:3], axis=1)
    return (face >= 0) & ((face == skip[:, 0]) | (has_a & has_b))
