"""Bark handling for billboard clouds: which bark to keep as a mesh, and its quadric decimation.

Classification: billboarding flattens a branch onto a plane, which moves its surface by up to the
branch radius, so a branch whose radius exceeds the tolerance eps cannot be billboarded within the
bound, and one thick enough to be seen as a solid (trunk, large limbs) looks flat when it is.
The local radius of each bark triangle is estimated from the mesh itself: across an edge shared
with a neighbour, curvature ~ (angle between the two normals) / (distance between centroids across the edge);
a tube of radius r with n sides gives (2 pi / n) / (2 pi r / n) = 1 / r. The face radius is 1 over
its largest neighbour curvature (flat / isolated faces: infinite). ``auto`` keeps faces with
radius > min(eps, bark_radius * diameter) as a mesh (a billboarded trunk looks flat even when it
fits the bound) and billboards the thin twigs.

Decimation: pymeshlab quadric edge collapse, texture-aware variant when the bark has UVs (per
corner UVs passed as wedge texcoords, so seams survive), preserving normals and boundaries.
"""
from __future__ import annotations

import numpy as np

from pipeline.load.obj import obj_rows
from pipeline.model import BarkMesh, Plant


def weld(positions: np.ndarray, faces: np.ndarray):
    """Merge vertices with identical positions: (unique positions (V',3), faces (F,3) into them)."""
    uniq, inv = np.unique(positions, axis=0, return_inverse=True)
    return uniq, inv.ravel()[faces]


def face_radius(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) local radius of curvature estimate in metres (inf where flat or isolated)."""
    f = len(faces)
    if f == 0:
        return np.zeros(0)
    pos, wf = weld(positions, np.asarray(faces, np.int64))
    tri = pos[wf]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm = np.divide(nrm, ln, out=np.zeros_like(nrm), where=ln > 0)
    cen = tri.mean(1)
    # Face adjacency through shared undirected edges.
    e = np.sort(np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(f), 3)
    key = e[:, 0] * (len(pos) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], fid[order]
    same = np.flatnonzero(ks[1:] == ks[:-1])
    a, b = fs[same], fs[same + 1]
    es = e[order][same]
    curv = np.zeros(f)
    if len(a):
        cosang = np.clip(np.einsum("ij,ij->i", nrm[a], nrm[b]), -1, 1)
        # Centroid distance across the shared edge (its component along the edge is not a
        # bending arc: long thin tube triangles would otherwise look too flat).
        edir = pos[es[:, 1]] - pos[es[:, 0]]
        edir /= np.maximum(np.linalg.norm(edir, axis=1, keepdims=True), 1e-300)
        dc = cen[a] - cen[b]
        dc -= np.einsum("ij,ij->i", dc, edir)[:, None] * edir
        dist = np.linalg.norm(dc, axis=1)
        k = np.arccos(cosang) / np.maximum(dist, 1e-12)
        np.maximum.at(curv, a, k)
        np.maximum.at(curv, b, k)
    with np.errstate(divide="ignore"):
        # x1.5: centroids sit a third of the way across each triangle, so the measured arc is
        # about 2/3 of the true one (checked on tubes of 6-24 sides).
        return np.where(curv > 0, 1.5 / np.maximum(curv, 1e-300), np.inf)


def simplify_bark(plant: Plant, bark: np.ndarray, budget: int) -> BarkMesh:
    """Quadric-decimate the bark faces ``bark`` (indices into plant.faces) to <= budget triangles."""
    import pymeshlab

    bark = np.asarray(bark, np.int64)
    uvs = plant.uvs[bark].astype(np.float64)
    mats = plant.face_material[bark]
    # Canonical mesh (determinism whatever the input order): welded vertices sorted by position,
    # each face rotated to start at its smallest vertex, faces sorted by their vertex triples.
    pos, wf = weld(plant.positions[np.unique(plant.faces[bark])], np.searchsorted(
        np.unique(plant.faces[bark]), plant.faces[bark]).astype(np.int64))
    rot = np.argmin(wf, axis=1)
    idx = (rot[:, None] + np.arange(3)) % 3
    wf = np.take_along_axis(wf, idx, 1)
    uvs = np.take_along_axis(uvs, idx[:, :, None], 1)
    order = np.lexsort((wf[:, 2], wf[:, 1], wf[:, 0]))
    wf, uvs, mats = wf[order], uvs[order], mats[order]
    if len(bark) <= budget or len(bark) == 0:
        return BarkMesh(positions=pos, faces=wf.astype(np.int32), uvs=uvs.astype(np.float32),
                        face_material=mats.astype(np.int32))
    has_uv = bool(np.any(uvs != 0))
    opts = dict(targetfacenum=int(budget), preservenormal=True, preserveboundary=True,
                optimalplacement=True, planarquadric=True)
    ms = pymeshlab.MeshSet()
    if has_uv:
        # The texture-aware collapse needs wedge texcoords *with a texture index*, which
        # pymeshlab.Mesh(...) cannot set: go through a temporary OBJ with a dummy map_Kd.
        _load_via_obj(ms, pos, wf, uvs)
        ms.meshing_decimation_quadric_edge_collapse_with_texture(**opts)
        if ms.current_mesh().face_number() > budget:
            # UV seams can stop the texture-aware collapse early: finish without it (the
            # surviving wedges keep their UVs).
            ms.meshing_decimation_quadric_edge_collapse(**{**opts, "preserveboundary": False})
    else:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pos, face_matrix=wf.astype(np.int32),
                                   f_scalar_array=mats.astype(np.float64),
                                   w_tex_coords_matrix=uvs.reshape(-1, 2)))
        ms.meshing_decimation_quadric_edge_collapse(**opts)
    ms.meshing_remove_unreferenced_vertices()
    out = ms.current_mesh()
    faces = out.face_matrix().astype(np.int32)
    positions = out.vertex_matrix().astype(np.float64)
    if has_uv or len(np.unique(mats)) == 1:
        # Material of each kept face: the one of the nearest original face (centroids).
        from scipy.spatial import cKDTree

        _, near = cKDTree(pos[wf].mean(1)).query(positions[faces].mean(1))
        fmat = mats[near]
    else:
        fmat = np.rint(out.face_scalar_array()).astype(np.int32)
    out_uv = (out.wedge_tex_coord_matrix().reshape(-1, 3, 2) if out.has_wedge_tex_coord()
              else np.zeros((len(faces), 3, 2)))
    return BarkMesh(positions=positions, faces=faces, uvs=out_uv.astype(np.float32),
                    face_material=fmat.astype(np.int32))


def _load_via_obj(ms, pos, faces, uvs) -> None:
    import tempfile
    from pathlib import Path

    from PIL import Image

    f = len(faces)
    with tempfile.TemporaryDirectory(prefix="plantbake_bark_") as tmp:
        tmp = Path(tmp)
        (tmp / "m.mtl").write_text("newmtl bark\nKd 1 1 1\nmap_Kd m.png\n")
        Image.new("RGB", (2, 2)).save(tmp / "m.png")
        with open(tmp / "m.obj", "w") as fh:
            fh.write("mtllib m.mtl\nusemtl bark\n")
            idx = np.stack([faces + 1, np.arange(3 * f).reshape(f, 3) + 1], 2).reshape(f, 6)
            fh.write(obj_rows("v %.9g %.9g %.9g\n", pos) + obj_rows("vt %.9g %.9g\n", uvs.reshape(-1, 2))
                     + obj_rows("f %d/%d %d/%d %d/%d\n", idx))
        ms.load_new_mesh(str(tmp / "m.obj"))
