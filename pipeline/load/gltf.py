"""glTF 2.0 / GLB reader on top of trimesh (never ``force='mesh'``: that re-atlases textures).

The JSON is checked first: GLB header and length (truncation), then ``gltf_checks`` (every
external ``uri`` confined to the input file's folder tree, sizes, decodable images). Node transforms are
applied; mirrored transforms flip the winding. trimesh already flips glTF's V (top-left origin)
into the V-up convention of ``pipeline.model``: uv (u, v) samples image row (1 - v) * H.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.load.gltf_checks import check_document
from pipeline.load.raw import RawMesh, pil_to_rgba
from pipeline.model import Material


def gltf_json(path: Path, data: bytes) -> dict:
    """The glTF JSON document of a .gltf or .glb file (validating the GLB container)."""
    if path.suffix.lower() == ".glb" or data[:4] == b"glTF":
        if len(data) < 20 or data[:4] != b"glTF":
            raise InputError("not a GLB file (bad magic)", path)
        version, length = struct.unpack_from("<II", data, 4)
        if version != 2:
            raise InputError(f"unsupported glTF version {version}", path)
        if length > len(data):
            raise InputError(f"truncated GLB: header says {length} bytes, file has {len(data)}", path)
        chunk_len, chunk_type = struct.unpack_from("<II", data, 12)
        if chunk_type != 0x4E4F534A or 20 + chunk_len > len(data):
            raise InputError("corrupt GLB: bad JSON chunk", path)
        raw = data[20:20 + chunk_len]
        off = 20 + chunk_len
        if off + 8 <= length:
            bin_len, _ = struct.unpack_from("<II", data, off)
            if off + 8 + bin_len > len(data):
                raise InputError("truncated GLB: binary chunk is cut short", path)
    else:
        raw = data
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"corrupt glTF JSON ({exc})", path) from None
    if not isinstance(doc, dict) or "asset" not in doc:
        raise InputError("not a glTF document (no 'asset')", path)
    return doc


def read_gltf(path: Path, data: bytes) -> RawMesh:
    import trimesh

    doc = gltf_json(path, data)
    check_document(doc, data, path)  # uris confined, sizes, images decodable: before trimesh
    if not doc.get("meshes"):
        raise InputError("glTF file contains no meshes", path)

    file_type = "glb" if data[:4] == b"glTF" else "gltf"
    import io

    resolver = trimesh.resolvers.FilePathResolver(str(path))
    scene = trimesh.load(io.BytesIO(data), file_type=file_type, process=False, resolver=resolver)
    if isinstance(scene, trimesh.Trimesh):
        scene = trimesh.Scene(scene)

    positions, faces, uvs, face_material = [], [], [], []
    materials: list[Material] = []
    mat_key: dict[tuple, int] = {}
    warnings: list[str] = []
    offset = 0
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = np.asarray(geom.vertices, np.float64)
        normals = geom._cache.cache.get("vertex_normals")  # as read from NORMAL, if present
        if normals is not None and not np.all(np.isfinite(normals)):
            raise InputError("NaN or infinite vertex normals (NORMAL accessor)", path)
        with np.errstate(all="ignore"):  # NaN / Inf positions are refused by load_plant
            v = v @ transform[:3, :3].T + transform[:3, 3]
        f = np.asarray(geom.faces, np.int64)
        if np.linalg.det(transform[:3, :3]) < 0:
            f = f[:, ::-1]
        uv_v = getattr(geom.visual, "uv", None)
        if uv_v is not None and len(uv_v) == len(v):
            uv = np.asarray(uv_v, np.float32)[f]
        else:
            uv = np.zeros((len(f), 3, 2), np.float32)
        mi = _material_index(geom, materials, mat_key, warnings)
        positions.append(v)
        faces.append(f + offset)
        uvs.append(uv)
        face_material.append(np.full(len(f), mi, np.int64))
        offset += len(v)
    if not faces:
        raise InputError("empty mesh: glTF file has no triangles", path)
    return RawMesh(
        positions=np.concatenate(positions),
        faces=np.concatenate(faces),
        uvs=np.concatenate(uvs),
        face_material=np.concatenate(face_material),
        materials=materials,
        side_known=[True] * len(materials),
        warnings=warnings,
    )


def _material_index(geom, materials: list[Material], mat_key: dict, warnings: list[str]) -> int:
    visual = geom.visual
    mat = getattr(visual, "material", None)
    if mat is None:
        key = ("__default__",)
        if key not in mat_key:
            mat_key[key] = len(materials)
            materials.append(Material(name="default", base_color=np.array([0.5, 0.5, 0.5, 1], np.float32)))
        return mat_key[key]
    key = (id(mat),)
    if key in mat_key:
        return mat_key[key]
    name = getattr(mat, "name", None) or f"material_{len(materials)}"
    tex_img = getattr(mat, "baseColorTexture", None)
    if tex_img is None and hasattr(mat, "image"):  # SimpleMaterial
        tex_img = mat.image
    texture = pil_to_rgba(tex_img) if tex_img is not None else None
    factor = getattr(mat, "baseColorFactor", None)
    if factor is None:
        factor = getattr(mat, "diffuse", None)
    if factor is None:
        base = np.ones(4, np.float32)
    else:
        base = np.asarray(factor, np.float64).ravel()
        if base.dtype.kind in "ui" or base.max() > 1.0:  # trimesh stores factors as uint8
            base = base / 255.0
        base = np.concatenate([base, [1.0] * (4 - base.size)])[:4].astype(np.float32)
    mode = (getattr(mat, "alphaMode", None) or "OPAQUE").upper()
    if mode not in ("OPAQUE", "MASK", "BLEND"):
        warnings.append(f"material {name!r}: unknown alphaMode {mode!r}, treated as OPAQUE")
        mode = "OPAQUE"
    cutoff = getattr(mat, "alphaCutoff", None)
    m = Material(
        name=str(name),
        base_color=base,
        texture=texture,
        alpha_mode=mode,
        alpha_cutoff=0.5 if cutoff is None else float(cutoff),
        double_sided=bool(getattr(mat, "doubleSided", False)),
    )
    # the same name twice (trimesh copies a material per primitive): keep names unique
    names = {x.name for x in materials}
    if m.name in names:
        same = next(i for i, x in enumerate(materials) if x.name == m.name)
        other = materials[same]
        if (other.alpha_mode == m.alpha_mode and other.double_sided == m.double_sided
                and np.allclose(other.base_color, m.base_color)
                and ((other.texture is None and m.texture is None)
                     or (other.texture is not None and m.texture is not None
                         and other.texture.shape == m.texture.shape
                         and np.array_equal(other.texture, m.texture)))):
            mat_key[key] = same
            return same
        k = 2
        while f"{m.name}_{k}" in names:
            k += 1
        m.name = f"{m.name}_{k}"
    mat_key[key] = len(materials)
    materials.append(m)
    return mat_key[key]
