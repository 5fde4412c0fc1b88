"""Cleanup stage: ``cleanup_plant(plant, settings) -> Plant`` with the same surface.

Operations, in order, each reported with counts before/after in ``plant.cleanup_report``:

1. ``remove_unreferenced_vertices`` (pymeshlab).
2. ``merge_duplicate_vertices`` (pymeshlab ``meshing_merge_close_vertices`` within
   ``weld_threshold``: ``weld_relative`` of the bounding-sphere diameter or ``weld_tolerance``
   metres, whichever is larger; ``meshing_remove_duplicate_vertices`` where both are 0). UVs
   travel as *wedge* texture coordinates (one per face corner), so welding positions never
   destroys a UV seam.
3. ``remove_zero_area_faces`` (numpy): faces with a repeated vertex or area below
   ``zero_area_rel * diagonal^2``.
4. ``merge_double_sided_twins`` and ``remove_duplicate_faces`` (numpy): a face and its reversed
   copy (same vertices and material) become one face flagged ``double_sided``; an exact copy
   (same orientation) is dropped. Done by hand because pymeshlab's
   ``meshing_remove_duplicate_faces`` treats the reversed twin as a duplicate and deletes one
   side of every double-sided card without telling which.
5. ``repair_non_manifold_edges`` (numpy): on an edge with more than two faces, the first two
   stay joined and every further face gets its own copies of the edge's two vertices. Positions
   do not move, no face is removed. (pymeshlab's 'Split Vertices' method blew up in memory on
   the 155k-triangle willow, and 'Remove Faces' removes surface.)
6. ``repair_non_manifold_vertices`` (pymeshlab, vertex displacement 0: splits, moves nothing).
7. The vertices are numbered in the order the faces first use them (``first_use_order``), so the
   numbering follows the file's face order, not pymeshlab's.

Afterwards ``leaf_id`` is filled: connected components of leaf faces that share a welded vertex
and a material (one id per leaf card), -1 for bark. Invariant checked and reported: total area
equals input area minus removed zero-area, duplicate and twin faces within 1e-6 relative;
every kept face keeps its exact per-corner UVs.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from pipeline.errors import InputError, SettingsError
from pipeline.model import Plant, first_corner


# Vertices closer than this fraction of the plant's diameter are one vertex. A float32 file
# cannot tell them apart (float32 keeps ~1.2e-7 of a coordinate), so whether they were welded
# depended on how the file was rounded: the flower bushes' glTF has 14 vertices within 1e-8 of
# its diameter of another one, and its rewrites cleaned to 501, 508 or 513 vertices by format and
# move (every later point then compared with another one, relative RMS ~4e-2); with this weld
# each of them cleans to 501. The aspen, oak, pine and bush have no pair closer than 1e-5 of
# their diameter, so nothing changes there; the willow loses 30 of 179,618 vertices and 12
# sliver faces of two corners closer than 1e-7 (docs/transfer.md "Conditioning through files").
WELD_RELATIVE = 1e-7


@dataclass
class CleanupSettings:
    """weld_tolerance: metres; weld_relative: of the bounding-sphere diameter; vertices closer
    than the larger of the two are merged (both 0: exactly coincident vertices only).
    zero_area_rel: faces with area <= zero_area_rel * (bounding-box diagonal)^2 are removed.
    merge_twins: merge a card and its reversed copy into one double-sided face.
    repair_non_manifold: split non-manifold edges and vertices (positions never move)."""

    weld_tolerance: float = 0.0
    weld_relative: float = WELD_RELATIVE
    zero_area_rel: float = 1e-14
    merge_twins: bool = True
    repair_non_manifold: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.weld_tolerance) and self.weld_tolerance >= 0):
            raise SettingsError(f"weld_tolerance must be >= 0 metres, not {self.weld_tolerance!r}")
        if not (np.isfinite(self.weld_relative) and 0 <= self.weld_relative < 1e-3):
            raise SettingsError(f"weld_relative must be in [0, 1e-3) of the diameter, not {self.weld_relative!r}")
        if not (np.isfinite(self.zero_area_rel) and 0 <= self.zero_area_rel < 1e-3):
            raise SettingsError(f"zero_area_rel must be in [0, 1e-3), not {self.zero_area_rel!r}")

    def weld_threshold(self, plant: Plant) -> float:
        """Metres: the larger of ``weld_tolerance`` and ``weld_relative`` of the plant's diameter."""
        return max(float(self.weld_tolerance), float(self.weld_relative) * plant.bounding_sphere_diameter())


def first_use_order(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3), (F, 3) -> the same mesh with its vertices numbered in the order the faces' corners
    first use them. pymeshlab's weld numbers them its own way, which can change with rounding:
    the willow's glTF scaled by 1e-3 cleaned to the same faces with another vertex order, so
    per-vertex results no longer lined up. The faces' order is the loaded one, so this order
    is too. Vertices no face uses keep their relative order after the used ones."""
    f = np.asarray(faces, np.int64)
    v = len(positions)
    order = np.argsort(first_corner(f, v), kind="stable")  # unused ones last, in their order
    new_index = np.empty(v, np.int64)
    new_index[order] = np.arange(v)
    return np.asarray(positions)[order], new_index[f].astype(np.asarray(faces).dtype)


def _areas(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = positions[faces]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def _mesh(positions, faces, uvs, face_ids):
    import pymeshlab

    return pymeshlab.Mesh(
        vertex_matrix=np.ascontiguousarray(positions, np.float64),
        face_matrix=np.ascontiguousarray(faces, np.int32),
        w_tex_coords_matrix=np.ascontiguousarray(uvs.reshape(-1, 2), np.float64),
        f_scalar_array=np.ascontiguousarray(face_ids, np.float64),
    )


def _topology(ms) -> dict:
    t = ms.get_topological_measures()
    return {"non_manifold_edges": int(t["non_two_manifold_edges"]),
            "non_manifold_vertices": int(t["non_two_manifold_vertices"]),
            "boundary_edges": int(t["boundary_edges"]),
            "components": int(t["connected_components_number"])}


def find_twins(faces: np.ndarray, face_material: np.ndarray):
    """Classify faces by vertex set + material.

    Returns (drop (F,) bool: exact duplicates and the removed side of each twin pair,
    twin_keep (F,) bool: faces that absorbed a reversed twin, pairs (P, 2) int: kept, dropped,
    duplicates int)."""
    f = np.asarray(faces, np.int64)
    n = len(f)
    r = np.argmin(f, axis=1)
    rows = np.arange(n)
    a = f[rows, r]
    b = f[rows, (r + 1) % 3]
    c = f[rows, (r + 2) % 3]
    orient = (b < c).astype(np.int64)
    lo, hi = np.minimum(b, c), np.maximum(b, c)
    mat = np.asarray(face_material, np.int64)
    order = np.lexsort((rows, orient, hi, lo, a, mat))
    ka, kl, kh, km, ko = a[order], lo[order], hi[order], mat[order], orient[order]
    new_group = np.ones(n, bool)
    new_group[1:] = (ka[1:] != ka[:-1]) | (kl[1:] != kl[:-1]) | (kh[1:] != kh[:-1]) | (km[1:] != km[:-1])
    new_sub = new_group.copy()
    new_sub[1:] |= ko[1:] != ko[:-1]
    drop = np.zeros(n, bool)
    drop[order[~new_sub]] = True  # exact duplicates (same orientation) after the first
    duplicates = int(np.count_nonzero(~new_sub))
    twin_keep = np.zeros(n, bool)
    pairs = np.zeros((0, 2), np.int64)
    # groups with two orientation sub-groups: representatives at sub-group starts
    group = np.cumsum(new_group) - 1
    sub_starts = np.flatnonzero(new_sub)
    sub_group = group[sub_starts]
    two = np.flatnonzero(np.diff(sub_group) == 0)  # sub_starts[two], sub_starts[two+1] same group
    if len(two):
        r1 = order[sub_starts[two]]
        r2 = order[sub_starts[two + 1]]
        keep = np.minimum(r1, r2)
        gone = np.maximum(r1, r2)
        drop[gone] = True
        twin_keep[keep] = True
        pairs = np.stack([keep, gone], axis=1)
    return drop, twin_keep, pairs, duplicates


def split_non_manifold_edges(positions: np.ndarray, faces: np.ndarray):
    """Give every face beyond the second on an edge its own copies of that edge's vertices.
    Returns (positions, faces, n_non_manifold_edges, n_faces_detached)."""
    f = np.asarray(faces, np.int64)
    n = len(f)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # (3F, 2), edge k of face i at k*F+i
    ekey = np.sort(e, axis=1)
    order = np.lexsort((np.tile(np.arange(n), 3), ekey[:, 1], ekey[:, 0]))
    sk = ekey[order]
    new = np.ones(len(sk), bool)
    new[1:] = np.any(sk[1:] != sk[:-1], axis=1)
    start = np.flatnonzero(new)
    count = np.diff(np.concatenate([start, [len(sk)]]))
    bad_groups = np.flatnonzero(count > 2)
    if len(bad_groups) == 0:
        return positions, faces, 0, 0
    rank = np.arange(len(sk)) - np.repeat(start, count)
    extra = order[(rank >= 2) & np.repeat(count > 2, count)]  # edge-corner entries to detach
    face_of = extra % n
    k = extra // n
    detach_faces = np.unique(face_of)
    # every detached face gets private copies of the vertices on its non-manifold edge(s)
    corner_sel = np.zeros((n, 3), bool)
    corner_sel[face_of, k] = True
    corner_sel[face_of, (k + 1) % 3] = True
    fi, ci = np.nonzero(corner_sel)
    new_v = f[fi, ci]
    f = f.copy()
    f[fi, ci] = len(positions) + np.arange(len(fi))
    positions = np.concatenate([positions, positions[new_v]])
    return positions, f.astype(np.int32), int(len(bad_groups)), int(len(detach_faces))


def leaf_components(faces: np.ndarray, face_material: np.ndarray, is_leaf: np.ndarray,
                    n_vertices: int) -> np.ndarray:
    """(F,) int32 leaf-card id: connected components of leaf faces sharing a vertex and a
    material; -1 for bark. Ids are numbered in order of the first face of each card."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    leaf_faces = np.flatnonzero(is_leaf)
    out = np.full(len(faces), -1, np.int32)
    if len(leaf_faces) == 0:
        return out
    n_mat = int(face_material.max()) + 1
    fl = np.asarray(faces, np.int64)[leaf_faces]
    # graph nodes: leaf faces, then one node per (vertex, material); isolated nodes are harmless
    node = fl * n_mat + np.asarray(face_material, np.int64)[leaf_faces, None]
    nf = len(leaf_faces)
    rows = np.repeat(np.arange(nf), 3)
    cols = nf + node.ravel()
    size = nf + n_vertices * n_mat
    g = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(size, size))
    _, labels = connected_components(g, directed=False)
    lab = labels[:nf]
    # renumber in order of first appearance, deterministic
    _, first = np.unique(lab, return_index=True)
    rank = np.empty(labels.max() + 1, np.int64)
    rank[lab[np.sort(first)]] = np.arange(len(first))
    out[leaf_faces] = rank[lab].astype(np.int32)
    return out


def cleanup_plant(plant: Plant, settings: CleanupSettings | None = None) -> Plant:
    """Weld, drop degenerate and duplicate faces, merge double-sided twins, repair
    non-manifold edges/vertices, fill ``leaf_id`` (see module docstring). Returns a new Plant."""
    import pymeshlab

    settings = settings or CleanupSettings()
    t_start = time.perf_counter()
    seconds: dict[str, float] = {}
    ops: dict[str, dict] = {}
    F0, V0 = plant.n_faces, plant.n_vertices
    if F0 == 0:
        raise InputError("empty mesh: nothing to clean up", plant.source)
    # a Plant built in code never went through the loader's checks
    if not np.all(np.isfinite(plant.positions)):
        raise InputError("NaN or infinite vertex coordinates", plant.source)
    if not np.all(np.isfinite(plant.uvs)):
        raise InputError("NaN or infinite texture coordinates", plant.source)
    area_in = _areas(plant.positions, plant.faces)
    total_in = float(area_in.sum())

    # faces with a repeated vertex index never reach pymeshlab (it drops them silently)
    f_in = plant.faces
    repeated0 = (f_in[:, 0] == f_in[:, 1]) | (f_in[:, 1] == f_in[:, 2]) | (f_in[:, 0] == f_in[:, 2])
    valid = np.flatnonzero(~repeated0)
    if len(valid) == 0:
        raise InputError("empty mesh: every face is degenerate", plant.source)

    # 1-2. pymeshlab: unreferenced + duplicate vertices, UVs as wedge coordinates
    t = time.perf_counter()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(_mesh(plant.positions, f_in[valid], plant.uvs[valid], valid))
    ms.meshing_remove_unreferenced_vertices()
    v1 = ms.current_mesh().vertex_number()
    ops["remove_unreferenced_vertices"] = {"tool": "pymeshlab", "vertices_before": V0, "vertices_after": v1}
    weld = settings.weld_threshold(plant)
    if weld > 0:
        ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(weld))
        how = f"pymeshlab meshing_merge_close_vertices ({weld:.3g} m)"
    else:
        ms.meshing_remove_duplicate_vertices()
        how = "pymeshlab meshing_remove_duplicate_vertices (exact)"
    m = ms.current_mesh()
    pos = m.vertex_matrix()
    ids = np.rint(m.face_scalar_array()).astype(np.int64)  # original face index of each face
    faces = np.full((F0, 3), -1, np.int64)  # welded faces by original index (-1: dropped)
    faces[ids] = m.face_matrix()
    ops["merge_duplicate_vertices"] = {"tool": how + ", wedge UVs", "vertices_before": v1,
                                       "vertices_after": int(m.vertex_number())}
    if not np.allclose(pos[faces[ids]], plant.positions[f_in[ids]], rtol=0, atol=weld + 1e-12):
        raise RuntimeError("pymeshlab reordered face corners while welding vertices")
    seconds["pymeshlab_weld"] = time.perf_counter() - t

    # 3. zero-area faces (numpy; the threshold is reported). Faces pymeshlab dropped while
    # welding had two corners merged: zero area too.
    t = time.perf_counter()
    diag = float(np.linalg.norm(np.ptp(pos, axis=0)))
    threshold = settings.zero_area_rel * diag * diag
    survived = np.zeros(F0, bool)
    survived[ids] = True
    fw = np.where(survived[:, None], faces, 0)
    repeated = ~survived | (fw[:, 0] == fw[:, 1]) | (fw[:, 1] == fw[:, 2]) | (fw[:, 0] == fw[:, 2])
    zero = repeated | (area_in <= threshold)
    ops["remove_zero_area_faces"] = {
        "tool": "numpy", "faces_before": F0, "faces_after": int(F0 - zero.sum()),
        "repeated_vertex": int(repeated.sum()), "area_threshold_m2": threshold,
        "area_removed_m2": float(area_in[zero].sum()),
    }
    keep = ~zero

    # 4. twins and exact duplicates among the rest
    sub = np.flatnonzero(keep)
    fm = plant.face_material
    double_sided = plant.double_sided.copy()
    drop, _, pairs, n_dup = find_twins(faces[sub], fm[sub])
    if not settings.merge_twins and len(pairs):
        drop[pairs[:, 1]] = False  # keep both sides of every twin pair
        pairs = np.zeros((0, 2), np.int64)
    pair_orig = sub[pairs] if len(pairs) else np.zeros((0, 2), np.int64)
    uv_mismatch = 0
    if len(pair_orig):
        # compare UVs corner by corner, matched by vertex (the twin lists them reversed)
        fk, fd = faces[pair_orig[:, 0]], faces[pair_orig[:, 1]]
        uk, ud = plant.uvs[pair_orig[:, 0]], plant.uvs[pair_orig[:, 1]]
        match = fk[:, :, None] == fd[:, None, :]  # (P, 3, 3)
        j = np.argmax(match, axis=2)
        ud_matched = np.take_along_axis(ud, j[:, :, None], axis=1)
        uv_mismatch = int(np.count_nonzero(np.abs(ud_matched - uk).max(axis=(1, 2)) > 1e-6))
        double_sided[pair_orig[:, 0]] = True
    dup_mask = np.zeros(F0, bool)
    dup_mask[sub[drop]] = True
    dup_mask[pair_orig[:, 1]] = False
    twin_gone = np.zeros(F0, bool)
    twin_gone[pair_orig[:, 1]] = True
    f_before = int(keep.sum())
    keep &= ~dup_mask
    ops["remove_duplicate_faces"] = {
        "tool": "numpy", "faces_before": f_before, "faces_after": int(keep.sum()),
        "area_removed_m2": float(area_in[dup_mask].sum()),
    }
    f_before = int(keep.sum())
    keep &= ~twin_gone
    ops["merge_double_sided_twins"] = {
        "tool": "numpy", "faces_before": f_before, "faces_after": int(keep.sum()),
        "pairs_merged": int(len(pair_orig)), "pairs_with_different_uvs": uv_mismatch,
        "area_removed_m2": float(area_in[twin_gone].sum()),
    }
    seconds["faces_numpy"] = time.perf_counter() - t

    kept = np.flatnonzero(keep)
    if len(kept) == 0:
        raise InputError("empty mesh: every face is degenerate", plant.source)
    faces_k = faces[kept]

    # leaf ids on the welded mesh (before non-manifold splitting separates anything)
    leaf = plant.is_leaf_face()[kept]
    leaf_id = leaf_components(faces_k, fm[kept], leaf, len(pos))
    ops["remove_unreferenced_vertices"]["vertices_unreferenced_after_face_removal"] = int(
        len(pos) - np.count_nonzero(np.bincount(faces_k.ravel(), minlength=len(pos))))

    # 5. non-manifold edges (numpy), 6. non-manifold vertices (pymeshlab)
    t = time.perf_counter()
    used = np.zeros(len(pos), bool)
    used[faces_k.ravel()] = True
    remap = np.cumsum(used) - 1
    pos_k, faces_k = pos[used], remap[faces_k]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(_mesh(pos_k, faces_k, plant.uvs[kept], kept))
    topo_before = _topology(ms)
    if settings.repair_non_manifold:
        m = ms.current_mesh()
        p2, f2, n_edges, n_detached = split_non_manifold_edges(m.vertex_matrix(), m.face_matrix())
        ops["repair_non_manifold_edges"] = {
            "tool": "numpy (split vertices; no face removed)",
            "non_manifold_edges_before": topo_before["non_manifold_edges"],  # pymeshlab's count
            "edges_split": n_edges, "faces_detached": n_detached, "vertices_before": int(m.vertex_number()),
            "vertices_after": int(len(p2)),
        }
        if n_edges:
            ms = pymeshlab.MeshSet()
            ms.add_mesh(_mesh(p2, f2, plant.uvs[kept], kept))
        vb = ms.current_mesh().vertex_number()
        ms.meshing_repair_non_manifold_vertices(vertdispratio=0.0)
        topo_after = _topology(ms)
        ops["repair_non_manifold_edges"]["non_manifold_edges_after"] = topo_after["non_manifold_edges"]
        ops["repair_non_manifold_vertices"] = {
            "tool": "pymeshlab meshing_repair_non_manifold_vertices (no displacement)",
            "non_manifold_vertices_before": topo_before["non_manifold_vertices"],
            "non_manifold_vertices_after": topo_after["non_manifold_vertices"],
            "vertices_before": int(vb), "vertices_after": int(ms.current_mesh().vertex_number()),
        }
    else:
        topo_after = topo_before
    m = ms.current_mesh()
    out_pos = m.vertex_matrix()
    out_faces = m.face_matrix()
    out_ids = np.rint(m.face_scalar_array()).astype(np.int64)
    if not np.array_equal(out_ids, kept):
        raise RuntimeError("pymeshlab reordered or dropped faces during non-manifold repair")
    if not np.array_equal(out_pos[out_faces], pos_k[faces_k]):
        raise RuntimeError("pymeshlab moved vertices or rotated face corners")
    seconds["non_manifold"] = time.perf_counter() - t
    out_pos, out_faces = first_use_order(out_pos, out_faces)

    out_area = _areas(out_pos, out_faces)
    expected = total_in - float(area_in[~keep].sum())
    rel = abs(float(out_area.sum()) - expected) / max(expected, 1e-300)
    seconds["total"] = time.perf_counter() - t_start
    report = {
        "input": {"faces": F0, "vertices": V0, "area_m2": total_in},
        "operations": ops,
        "topology_before_repair": topo_before,
        "topology_after": topo_after,
        "output": {
            "faces": int(len(out_faces)), "vertices": int(len(out_pos)), "area_m2": float(out_area.sum()),
            "double_sided_faces": int(double_sided[kept].sum()),
            "leaf_faces": int(leaf.sum()),
            "leaf_cards": int(leaf_id.max() + 1) if leaf.any() else 0,
        },
        "area_check": {"expected_m2": expected, "relative_error": rel, "ok": bool(rel <= 1e-6)},
        "uvs_preserved": True,
        "seconds": {k: round(v, 4) for k, v in seconds.items()},
    }
    warnings = list(plant.warnings)
    if rel > 1e-6:
        warnings.append(f"cleanup changed the surface area by {rel:.2e} (relative)")
    return replace(
        plant,
        positions=np.ascontiguousarray(out_pos, np.float64),
        faces=np.ascontiguousarray(out_faces, np.int32),
        uvs=plant.uvs[kept].copy(),
        face_material=plant.face_material[kept].copy(),
        double_sided=double_sided[kept].copy(),
        leaf_id=leaf_id,
        source_face=plant.face_keys()[kept].copy(),
        cleanup_report=report,
        warnings=warnings,
    )
