"""Wavefront OBJ + MTL reader (own parser: trimesh reads ``map_Kd`` only, re-atlases textures
with ``force='mesh'`` and would open any texture path a file names).

Supports v / vt / f (polygons, fan-triangulated; v, v/vt, v//vn, v/vt/vn; negative indices),
usemtl, mtllib, and in the MTL: newmtl, Kd, d, Tr, map_Kd, map_d (with options). ``map_d``
naming the same image as ``map_Kd`` (ez-tree, many plant libraries) means: alpha of that image,
alpha mode MASK, cutoff 0.5. A different ``map_d`` image contributes its alpha channel (or its
luminance when it has none).
"""
from __future__ import annotations

import re
import warnings as warnings_module
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.load.raw import RawMesh, fan_triangulate, read_texture, safe_path
from pipeline.model import Material

# MTL texture-map options and how many arguments each takes
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
                "-imfchan": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}


def _decode(data: bytes, path: Path) -> str:
    if b"\x00" in data[:65536]:
        raise InputError("binary data, not a text OBJ file", path)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _floats(lines: list[str], width: int, path: Path, what: str) -> np.ndarray:
    """Parse 'x y z ...' strings (keyword already stripped) to (N, width) float64."""
    if not lines:
        return np.zeros((0, width))
    try:
        try:
            with warnings_module.catch_warnings():
                warnings_module.simplefilter("ignore")
                flat = np.fromstring(" ".join(lines), dtype=np.float64, sep=" ")
        except ValueError:  # numpy >= 2.3 raises on unparsable text
            flat = np.zeros(0)
        if flat.size == width * len(lines):
            return flat.reshape(-1, width)
        for i, ln in enumerate(lines):  # slow path: find the first bad line, or take columns
            r = ln.split()
            if len(r) < width:
                raise InputError(f"{what} {i + 1} has fewer than {width} numbers (truncated file?)", path)
            try:
                [float(x) for x in r[:width]]
            except ValueError:
                raise InputError(f"{what} {i + 1}: bad number in {ln.strip()[:60]!r}", path) from None
        return np.array([ln.split()[:width] for ln in lines], dtype=np.float64)
    except ValueError as exc:
        raise InputError(f"bad number in {what} data ({exc})", path) from None


def map_filename(rest: str) -> str:
    """The file name of a ``map_*`` statement: what follows the options, spaces kept."""
    tokens = rest.split()
    i = 0
    while i < len(tokens) and tokens[i].startswith("-") and tokens[i].lower() in _MAP_OPTIONS:
        i += 1 + _MAP_OPTIONS[tokens[i].lower()]
    return " ".join(tokens[i:])


def parse_mtl(mtl_path: Path, root: Path, source: Path) -> dict[str, Material]:
    """Materials of one MTL file, textures read and combined into RGBA."""
    text = _decode(mtl_path.read_bytes(), mtl_path)
    specs: dict[str, dict] = {}
    cur = None
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, _, rest = line.partition(" ")
        key = key.lower()
        rest = rest.strip()
        if key == "newmtl":
            cur = specs.setdefault(rest, {})
        elif cur is None:
            continue
        elif key in ("kd", "d", "tr"):
            try:
                cur[key] = [float(x) for x in rest.split()]
            except ValueError:
                raise InputError(f"bad number in {mtl_path.name}: {line[:80]!r}", source) from None
        elif key in ("map_kd", "map_d"):
            cur[key] = map_filename(rest)

    materials: dict[str, Material] = {}
    cache: dict[Path, np.ndarray] = {}

    def texture(ref: str) -> tuple[Path, np.ndarray]:
        p = safe_path(ref, mtl_path.parent, root, source)
        if p not in cache:
            cache[p] = read_texture(p, source)
        return p, cache[p]

    for name, spec in specs.items():
        kd = (spec.get("kd", [1.0, 1.0, 1.0]) + [1.0] * 3)[:3]
        alpha = spec["d"][0] if "d" in spec else (1.0 - spec["tr"][0] if "tr" in spec else 1.0)
        m = Material(name=name, base_color=np.array(kd + [alpha], np.float32))
        tex = None
        if "map_kd" in spec:
            kd_path, tex = texture(spec["map_kd"])
            m.texture_path = str(kd_path.relative_to(root.resolve()))
        if "map_d" in spec:
            d_path, d_img = texture(spec["map_d"])
            if tex is None:
                tex = np.full(d_img.shape[:2] + (4,), 255, np.uint8)
                m.texture_path = str(d_path.relative_to(root.resolve()))
            if d_img is not tex:
                # alpha from the map_d image: its alpha channel when it has one, else luminance
                a = d_img[..., 3] if np.any(d_img[..., 3] < 255) else d_img[..., :3].mean(axis=2).astype(np.uint8)
                if a.shape != tex.shape[:2]:
                    from PIL import Image

                    a = np.asarray(Image.fromarray(a).resize((tex.shape[1], tex.shape[0]), Image.BILINEAR))
                tex = tex.copy()
                tex[..., 3] = a
            m.alpha_mode = "MASK"
            m.alpha_cutoff = 0.5
        m.texture = tex
        materials[name] = m
    return materials


_RE_V = re.compile(r"^v[ \t]+([^\n]*)", re.M)
_RE_VT = re.compile(r"^vt[ \t]+([^\n]*)", re.M)
_RE_VN = re.compile(r"^vn[ \t]+([^\n]*)", re.M)
_RE_F = re.compile(r"^f[ \t]+([^\n]*)", re.M)
_RE_USEMTL = re.compile(r"^usemtl[ \t]*([^\n]*)$", re.M)
_RE_MTLLIB = re.compile(r"^mtllib[ \t]+([^\n]*)", re.M)


def _token_counts(joined: str, n_lines: int) -> np.ndarray:
    """Whitespace-separated tokens per line of a '\\n'-joined block (vectorised)."""
    b = np.frombuffer(joined.encode("latin-1", "replace"), np.uint8)
    nl = b == 10
    sep = nl | (b == 32) | (b == 9) | (b == 13) | (b == 11) | (b == 12)
    start = ~sep
    start[1:] &= sep[:-1]
    starts = np.flatnonzero(start)
    before_nl = np.searchsorted(starts, np.flatnonzero(nl))  # tokens before each line end
    return np.diff(np.concatenate([[0], before_nl, [len(starts)]]))[:n_lines].astype(np.int64)


def _corner_indices(f_lines: list[str], n_corners: int, path: Path):
    """(v, vt) index per corner (raw OBJ numbering, vt 0 = none) of all face corners in order."""
    joined = " ".join(f_lines)
    first = joined.split(None, 1)[0] if joined.strip() else ""
    fields = first.count("/") + 1
    fast = joined.replace("//", "/0/") if "//" in first else joined
    if fields <= 3 and fast.count("/") == (fields - 1) * n_corners:
        try:
            with warnings_module.catch_warnings():
                warnings_module.simplefilter("ignore")
                nums = np.fromstring(fast.replace("/", " "), dtype=np.int64, sep=" ")
        except ValueError:
            nums = np.zeros(0, np.int64)
        if nums.size == fields * n_corners:
            nums = nums.reshape(n_corners, fields)
            vt = nums[:, 1] if fields > 1 else np.zeros(n_corners, np.int64)
            return nums[:, 0], vt
    # general path: mixed corner formats
    try:
        parts = [t.split("/") for t in joined.split()]
        v_idx = np.array([p[0] for p in parts], dtype=np.int64)
        vt_idx = np.array([p[1] if len(p) > 1 and p[1] else 0 for p in parts], dtype=np.int64)
    except (ValueError, IndexError):
        raise InputError("bad face index (corrupt or truncated file?)", path) from None
    return v_idx, vt_idx


def _mtl_files(lib: str, root: Path, source: Path) -> list[Path]:
    """The material libraries of one ``mtllib`` line: several names separated by blanks (the
    OBJ specification), or one name containing blanks when a file of that whole name exists."""
    names = lib.split()
    if len(names) > 1 and not (root / lib.strip()).exists():
        return [safe_path(n, root, root, source, what="material library") for n in names]
    return [safe_path(lib, root, root, source, what="material library")]


def read_obj(path: Path, data: bytes) -> RawMesh:
    text = _decode(data, path)
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    root = path.parent
    v_lines = _RE_V.findall(text)
    vt_lines = _RE_VT.findall(text)
    mtllibs = [m.strip() for m in _RE_MTLLIB.findall(text)]
    # faces per material: split the text at 'usemtl' lines
    pieces = _RE_USEMTL.split(text)
    mat_names: list[str] = []
    mat_index: dict[str, int] = {}
    f_lines: list[str] = []
    f_mat: list[np.ndarray] = []
    for i in range(0, len(pieces), 2):
        current = -1
        if i > 0:
            name = pieces[i - 1].strip()
            if name not in mat_index:
                mat_index[name] = len(mat_names)
                mat_names.append(name)
            current = mat_index[name]
        lines = _RE_F.findall(pieces[i])
        if "#" in pieces[i]:
            lines = [ln.split("#")[0] for ln in lines]
        f_lines += lines
        f_mat.append(np.full(len(lines), current, np.int64))

    if not f_lines:
        if not v_lines:
            raise InputError("no OBJ geometry found (not a mesh file?)", path)
        raise InputError("empty mesh: no faces (empty or truncated file?)", path)

    if any("#" in ln for ln in v_lines):
        v_lines = [ln.split("#")[0] for ln in v_lines]
    verts = _floats(v_lines, 3, path, "vertex")
    texcoords = _floats(vt_lines, 2, path, "texture coordinate") if vt_lines else np.zeros((0, 2))
    # Normals are not used (stages orient by winding), but a file with NaN/Inf normals is corrupt:
    # refuse it rather than read it without a word.
    vn_lines = _RE_VN.findall(text)
    if vn_lines and not np.all(np.isfinite(_floats(vn_lines, 3, path, "normal"))):
        raise InputError("NaN or infinite vertex normals", path)

    counts = _token_counts("\n".join(f_lines), len(f_lines))
    if counts.min() < 3:
        bad = int(np.argmin(counts))
        raise InputError(f"face {bad + 1} has fewer than 3 corners (truncated file?)", path)
    v_idx, vt_idx = _corner_indices(f_lines, int(counts.sum()), path)
    if np.any(v_idx == 0):
        raise InputError("face index 0 is invalid in OBJ (indices start at 1)", path)
    # OBJ indices: positive are 1-based, negative are relative to the vertices read so far
    # (approximated by the total, which is exact for the usual 'all v before their f' layout)
    v_idx = np.where(v_idx > 0, v_idx - 1, len(verts) + v_idx)
    has_vt = vt_idx != 0
    vt_idx = np.where(vt_idx > 0, vt_idx - 1, len(texcoords) + vt_idx)
    if np.any((v_idx < 0) | (v_idx >= len(verts))):
        raise InputError("face refers to a vertex that does not exist (truncated or corrupt file?)", path)
    if np.any(has_vt & ((vt_idx < 0) | (vt_idx >= len(texcoords)))):
        raise InputError("face refers to a texture coordinate that does not exist (truncated or corrupt file?)", path)
    n_tokens = len(v_idx)
    if n_tokens != counts.sum():
        raise InputError("malformed face lines", path)
    f_mat = np.concatenate(f_mat)

    tri = fan_triangulate(counts)  # (T, 3) corner indices
    faces = v_idx[tri]
    corner_uv = np.zeros((n_tokens, 2), np.float32)
    corner_uv[has_vt] = texcoords[vt_idx[has_vt]]
    uvs = corner_uv[tri]
    poly_mat = f_mat[np.repeat(np.arange(len(f_lines)), counts - 2)]

    # materials
    known: dict[str, Material] = {}
    warnings: list[str] = []
    for lib in mtllibs:
        for mtl_path in _mtl_files(lib, root, path):
            known.update(parse_mtl(mtl_path, root, path))
    materials: list[Material] = []
    for name in mat_names:
        if name in known:
            materials.append(known[name])
        else:
            if mtllibs:
                warnings.append(f"material {name!r} is not defined in the MTL; using a plain grey")
            materials.append(Material(name=name, base_color=np.array([0.5, 0.5, 0.5, 1.0], np.float32)))
    if np.any(poly_mat < 0):
        materials.append(Material(name="default", base_color=np.array([0.5, 0.5, 0.5, 1.0], np.float32)))
        poly_mat = np.where(poly_mat < 0, len(materials) - 1, poly_mat)
    return RawMesh(
        positions=verts,
        faces=faces,
        uvs=uvs,
        face_material=poly_mat,
        materials=materials,
        side_known=[False] * len(materials),
        warnings=warnings,
    )


def obj_rows(fmt: str, rows) -> str:
    """OBJ text of one block of records: ``fmt`` one line's %-format with its newline (e.g.
    ``"v %.9g %.9g %.9g\n"``), ``rows`` (N, k) numbers. One %-format of the whole block: the text
    np.savetxt writes, ~3x faster (it formats row by row: 3.1 s of the willow's bark hand-off)."""
    a = np.asarray(rows)
    return (fmt * len(a)) % tuple(a.ravel().tolist())
