"""Binary glTF 2.0 (GLB) writer for the example plants and the test fixtures.

Why not trimesh's exporter (a dependency): it stores ``baseColorFactor`` as 8-bit RGBA (a bark
colour of 0.3 comes back 0.298), and it cannot write the non-finite accessor values that the
hostile-input fixtures need to reach the loader (its bounds and JSON turn them into invalid
files that fail before the mesh reader). The format is small: one primitive per material, a
POSITION / optional NORMAL / optional TEXCOORD_0 accessor each, embedded PNG textures.
"""
from __future__ import annotations

import io
import json
import struct
from typing import Any, Protocol, Sequence

import numpy as np
from PIL import Image

# glTF enums
FLOAT, UNSIGNED_INT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TRIANGLES = 4
LINEAR, LINEAR_MIPMAP_LINEAR, REPEAT = 9729, 9987, 10497


class GlbMaterial(Protocol):
    """What the writer reads of a material (``pipeline.model.Material`` has all of it)."""

    name: str
    base_color: Any        # (4,) linear RGBA factor
    texture: Any           # (H, W, 4) uint8 straight-alpha sRGB or None
    alpha_mode: str        # OPAQUE | MASK | BLEND
    alpha_cutoff: float
    double_sided: bool


def png_bytes(texture: np.ndarray) -> bytes:
    """(H, W, 4) uint8 RGBA -> PNG file bytes."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(texture, np.uint8), "RGBA").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """keys (N, k) integer rows -> (index of one row per unique value, inverse (N,)); lexsort
    based, fast for millions of rows."""
    order = np.lexsort(keys.T[::-1])
    sk = keys[order]
    new = np.ones(len(sk), bool)
    new[1:] = np.any(sk[1:] != sk[:-1], axis=1)
    group = np.cumsum(new) - 1
    inverse = np.empty(len(keys), np.int64)
    inverse[order] = group
    return order[new], inverse


def float_bits(a: np.ndarray) -> np.ndarray:
    """(N, k) float32 -> (N, k) int64 exact bit patterns (so equal rows are exactly equal)."""
    return np.ascontiguousarray(a, np.float32).view(np.uint32).astype(np.int64)


def glb_bytes(positions: np.ndarray, faces: np.ndarray, face_material: np.ndarray,
              materials: Sequence[GlbMaterial], uvs: np.ndarray | None = None,
              normals: np.ndarray | None = None, weld: bool = True, name: str = "plant",
              generator: str = "plantbake", origin: np.ndarray | None = None) -> bytes:
    """A GLB file of a triangle mesh.

    positions (V, 3) and normals (V, 3) or None in the file's frame; faces (F, 3) vertex indices;
    uvs (F, 3, 2) per corner with V up (written flipped to glTF's top-left origin) or None;
    face_material (F,) index into ``materials``. ``weld``: corners sharing a vertex and its exact
    UV become one glTF vertex; else three vertices per face. Accessor min/max skip non-finite
    values, so a NaN or Inf still reaches the reader of the mesh data. ``origin`` (3,) or None:
    the node's translation (a JSON double); the float32 positions are written relative to it, so
    a plant far from the file's origin keeps float32's precision relative to its own size (at 1e4 m
    the positions themselves would be a 1e-3 m grid).
    """
    blobs: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []

    def add_view(data: bytes, target: int | None = None) -> int:
        view: dict[str, Any] = {"buffer": 0, "byteOffset": sum(len(b) for b in blobs), "byteLength": len(data)}
        blobs.append(data + b"\x00" * (-len(data) % 4))
        if target:
            view["target"] = target
        views.append(view)
        return len(views) - 1

    def add_accessor(arr: np.ndarray, ctype: int, typ: str, target: int, minmax: bool = False) -> int:
        acc: dict[str, Any] = {"bufferView": add_view(arr.tobytes(), target), "componentType": ctype,
                               "count": int(len(arr)), "type": typ}
        if minmax:
            fin = np.where(np.isfinite(arr), arr, 0.0)
            acc["min"] = [float(x) for x in fin.min(0)]
            acc["max"] = [float(x) for x in fin.max(0)]
        accessors.append(acc)
        return len(accessors) - 1

    positions = np.asarray(positions, np.float64)
    node: dict[str, Any] = {"mesh": 0, "name": name}
    if origin is not None:
        origin = np.asarray(origin, np.float64).reshape(3)
        positions = positions - origin
        node["translation"] = [float(x) for x in origin]
    faces = np.asarray(faces, np.int64)
    face_material = np.asarray(face_material)
    images, textures, gl_materials, primitives = [], [], [], []
    for mi, m in enumerate(materials):
        pbr: dict[str, Any] = {"baseColorFactor": [float(x) for x in np.asarray(m.base_color).reshape(4)],
                               "metallicFactor": 0.0, "roughnessFactor": 1.0}
        if m.texture is not None:
            images.append({"bufferView": add_view(png_bytes(m.texture)), "mimeType": "image/png", "name": m.name})
            textures.append({"source": len(images) - 1, "sampler": 0})
            pbr["baseColorTexture"] = {"index": len(textures) - 1}
        mat: dict[str, Any] = {"name": m.name, "pbrMetallicRoughness": pbr,
                               "doubleSided": bool(m.double_sided), "alphaMode": m.alpha_mode}
        if m.alpha_mode == "MASK":
            mat["alphaCutoff"] = float(m.alpha_cutoff)
        gl_materials.append(mat)
        sel = np.flatnonzero(face_material == mi)
        if len(sel) == 0:
            continue
        corner_v = faces[sel].reshape(-1)
        corner_uv = None if uvs is None else np.asarray(uvs)[sel].reshape(-1, 2).astype(np.float32)
        if weld:
            keys = corner_v[:, None] if corner_uv is None else \
                np.concatenate([corner_v[:, None], float_bits(corner_uv)], axis=1)
            first, index = unique_rows(keys)
        else:
            first, index = np.arange(len(corner_v)), np.arange(len(corner_v))
        attrs = {"POSITION": add_accessor(positions[corner_v[first]].astype(np.float32), FLOAT, "VEC3",
                                          ARRAY_BUFFER, minmax=True)}
        if normals is not None:
            attrs["NORMAL"] = add_accessor(np.asarray(normals)[corner_v[first]].astype(np.float32), FLOAT,
                                           "VEC3", ARRAY_BUFFER)
        if corner_uv is not None:
            uv = corner_uv[first].copy()
            uv[:, 1] = 1.0 - uv[:, 1]
            attrs["TEXCOORD_0"] = add_accessor(uv, FLOAT, "VEC2", ARRAY_BUFFER)
        idx = add_accessor(index.astype(np.uint32), UNSIGNED_INT, "SCALAR", ELEMENT_ARRAY_BUFFER)
        primitives.append({"attributes": attrs, "indices": idx, "material": mi, "mode": TRIANGLES})
    binary = b"".join(blobs)
    doc: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": generator},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [node],
        "meshes": [{"name": name, "primitives": primitives}], "materials": gl_materials,
        "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(binary)}],
    }
    if images:
        doc["images"], doc["textures"] = images, textures
        doc["samplers"] = [{"magFilter": LINEAR, "minFilter": LINEAR_MIPMAP_LINEAR, "wrapS": REPEAT, "wrapT": REPEAT}]
    js = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
    js += b" " * (-len(js) % 4)
    out = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(js) + 8 + len(binary))
    out += struct.pack("<I4s", len(js), b"JSON") + js
    out += struct.pack("<I4s", len(binary), b"BIN\x00") + binary
    return out
