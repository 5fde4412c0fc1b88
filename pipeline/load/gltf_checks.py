"""Checks of a glTF document before trimesh reads it (trimesh accepts negative counts, drops
unreadable images without a word and stats whatever a ``data:`` URI that is not one names).

* every external ``uri`` (buffer, image) resolves inside the input file's folder tree to a
  regular file (``pipeline.paths.confine``); a ``data:`` URI must be a well-formed base64 one;
* accessors, buffer views and buffers have the sizes the glTF 2.0 schema requires (count >= 1,
  offsets >= 0, lengths >= 1, every accessor inside its buffer view, every view inside its
  buffer) and every index a mesh primitive uses points at an existing accessor;
* every image a texture uses decodes (``raw.decode_texture``: corrupt, zeroed or oversized
  images are refused as the OBJ and USD readers refuse them).
"""
from __future__ import annotations

import base64
import binascii
import io
import re
import struct
from pathlib import Path
from urllib.parse import unquote

from pipeline.errors import InputError
from pipeline.load.raw import decode_texture, safe_path

_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_TYPE_SIZE = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_DATA_URI = re.compile(r"^data:[\w.+-]+/[\w.+-]+(;[\w.+-]+=[\w.+-]+)*;base64,", re.ASCII)


def check_document(doc: dict, data: bytes, path: Path) -> None:
    """Raise ``InputError`` naming ``path`` for the first problem (module docstring)."""
    buffers = [_buffer_bytes(b, i, data, path) for i, b in enumerate(_list(doc, "buffers", path))]
    views = _list(doc, "bufferViews", path)
    for i, v in enumerate(views):
        b = _index(v.get("buffer"), len(buffers), f"bufferView {i}: buffer", path)
        off = _int(v.get("byteOffset", 0), 0, f"bufferView {i}: byteOffset", path)
        length = _int(v.get("byteLength"), 1, f"bufferView {i}: byteLength", path)
        if "byteStride" in v:
            _int(v["byteStride"], 4, f"bufferView {i}: byteStride", path)
        if off + length > len(buffers[b]):
            raise InputError(f"bufferView {i} ends at byte {off + length}, past its buffer "
                             f"({len(buffers[b])} bytes)", path)
    accessors = _list(doc, "accessors", path)
    for i, a in enumerate(accessors):
        count = _int(a.get("count"), 1, f"accessor {i}: count", path)
        off = _int(a.get("byteOffset", 0), 0, f"accessor {i}: byteOffset", path)
        comp = _COMPONENT_BYTES.get(a.get("componentType"))
        size = _TYPE_SIZE.get(a.get("type"))
        if comp is None or size is None:
            raise InputError(f"accessor {i}: bad componentType / type", path)
        if "bufferView" in a:
            v = views[_index(a["bufferView"], len(views), f"accessor {i}: bufferView", path)]
            stride = int(v.get("byteStride", comp * size))
            end = off + (count - 1) * stride + comp * size
            if end > int(v["byteLength"]):
                raise InputError(f"accessor {i} ({count} elements) runs past its bufferView", path)
    for mi, mesh in enumerate(_list(doc, "meshes", path)):
        for prim in mesh.get("primitives", []) if isinstance(mesh, dict) else []:
            refs = list((prim.get("attributes") or {}).values()) if isinstance(prim, dict) else []
            if isinstance(prim, dict) and "indices" in prim:
                refs.append(prim["indices"])
            for r in refs:
                _index(r, len(accessors), f"mesh {mi}: accessor", path)
    images = _list(doc, "images", path)
    used = sorted({t.get("source") for t in _list(doc, "textures", path) if t.get("source") is not None})
    for k in used:
        img = images[_index(k, len(images), "texture source", path)]
        raw = _image_bytes(img, k, buffers, views, path)
        decode_texture(io.BytesIO(raw), str(img.get("uri") or img.get("name") or f"image {k}")[:80], path)


def glb_bin_chunk(data: bytes) -> bytes | None:
    """The binary chunk of a GLB container (the container was validated by ``gltf_json``)."""
    if data[:4] != b"glTF":
        return None
    json_len = struct.unpack_from("<I", data, 12)[0]
    off = 20 + json_len
    if off + 8 > len(data):
        return None
    bin_len = struct.unpack_from("<I", data, off)[0]
    return data[off + 8:off + 8 + bin_len]


def _list(doc: dict, key: str, path: Path) -> list[dict]:
    items = doc.get(key, []) or []
    if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
        raise InputError(f"glTF '{key}' must be a list of objects", path)
    return items


def _int(v, lo: int, what: str, path: Path) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise InputError(f"{what} must be an integer >= {lo}, got {v!r}", path)
    return v


def _index(v, n: int, what: str, path: Path) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < n:
        raise InputError(f"{what} index {v!r} out of range (0..{n - 1})", path)
    return v


def _data_uri(uri: str, what: str, path: Path) -> bytes:
    m = _DATA_URI.match(uri)
    if not m:
        raise InputError(f"{what}: malformed data: URI {uri[:40]!r} (only base64 data URIs are read)", path)
    try:
        return base64.b64decode(uri[m.end():], validate=True)
    except (binascii.Error, ValueError):
        raise InputError(f"{what}: corrupt base64 in its data: URI", path) from None


def _external(uri: str, what: str, path: Path) -> bytes:
    p = safe_path(unquote(uri), path.parent, path.parent, path, what=what)
    with open(p, "rb") as fh:
        return fh.read()


def _buffer_bytes(b: dict, i: int, data: bytes, path: Path) -> bytes:
    _int(b.get("byteLength"), 1, f"buffer {i}: byteLength", path)
    uri = b.get("uri")
    if uri is None:
        chunk = glb_bin_chunk(data) if i == 0 else None
        if chunk is None:
            raise InputError(f"buffer {i} has no uri and there is no GLB binary chunk", path)
        out = chunk
    elif not isinstance(uri, str):
        raise InputError(f"buffer {i}: uri must be a string", path)
    elif uri.startswith("data:"):
        out = _data_uri(uri, f"buffer {i}", path)
    else:
        out = _external(uri, "buffer", path)
    if len(out) < int(b["byteLength"]):
        raise InputError(f"buffer {i} holds {len(out)} bytes, byteLength says {b['byteLength']} "
                         "(truncated?)", path)
    return out


def _image_bytes(img: dict, k: int, buffers: list[bytes], views: list[dict], path: Path) -> bytes:
    uri = img.get("uri")
    if isinstance(uri, str):
        return _data_uri(uri, f"image {k}", path) if uri.startswith("data:") else _external(uri, "texture", path)
    if "bufferView" in img:
        v = views[_index(img["bufferView"], len(views), f"image {k}: bufferView", path)]
        off = int(v.get("byteOffset", 0))
        return buffers[v["buffer"]][off:off + int(v["byteLength"])]
    raise InputError(f"image {k} has neither a uri nor a bufferView", path)
