"""PLY reader (trimesh). One material named after the file; UVs from per-vertex texture
coordinates when present; a ``comment TextureFile`` image is read through the folder check."""
from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.load.raw import RawMesh, read_texture, safe_path
from pipeline.model import Material


def read_ply(path: Path, data: bytes) -> RawMesh:
    import trimesh

    if not data.startswith(b"ply"):
        raise InputError("not a PLY file (no 'ply' magic)", path)
    end = data.find(b"end_header")
    if end < 0:
        raise InputError("corrupt PLY: no end_header", path)
    header = data[:end].decode("latin-1")
    if "element face" not in header:
        raise InputError("PLY has no faces (a point cloud is not a mesh)", path)
    texture_ref = None
    for line in header.splitlines():
        parts = line.split(None, 2)
        if len(parts) == 3 and parts[0] == "comment" and parts[1].lower() == "texturefile":
            texture_ref = parts[2].strip()
    # the texture comment is ours to read (through the folder check): trimesh would try to open
    # it itself, without a resolver, and log a traceback on stderr
    head = re.sub(rb"(?im)^comment[ \t]+texturefile\b[^\n]*\n", b"", data[:end])
    mesh = trimesh.load(io.BytesIO(head + data[end:]), file_type="ply", process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError("empty mesh: PLY has no triangles", path)
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    uv_v = getattr(mesh.visual, "uv", None)
    uvs = (np.asarray(uv_v, np.float32)[f] if uv_v is not None and len(uv_v) == len(v)
           else np.zeros((len(f), 3, 2), np.float32))
    m = Material(name=path.stem, base_color=np.array([0.5, 0.5, 0.5, 1.0], np.float32))
    if texture_ref:
        tp = safe_path(texture_ref, path.parent, path.parent, path)
        m.texture = read_texture(tp, path)
        m.texture_path = str(tp.relative_to(path.parent.resolve()))
        m.base_color = np.ones(4, np.float32)
    return RawMesh(positions=v, faces=f, uvs=uvs, face_material=np.zeros(len(f), np.int64),
                   materials=[m], side_known=[False])
