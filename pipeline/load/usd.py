"""USD reader (usd-core): every visible UsdGeomMesh, world transforms applied, fan
triangulation, ``st`` primvar (any interpolation), material binding (also per GeomSubset) to a
UsdPreviewSurface whose diffuseColor / opacity may come from a UsdUVTexture. The stage's upAxis
and metersPerUnit are reported so ``load_plant`` normalises to Y up, metres. USD texture
coordinates are V up like ``pipeline.model``.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.load.raw import RawMesh, fan_triangulate, read_texture, safe_path
from pipeline.model import Material

# deepest chain of sublayers / references / payloads accepted
MAX_LAYER_DEPTH = 64


def read_usd(path: Path, data: bytes) -> RawMesh:
    """Read a USD file (checks first, see ``check_layer_tree``). USD's own warnings (printed by
    the C++ library on the process's stderr) become the plant's warnings, not extra lines."""
    captured: list[str] = []
    with native_stderr_into(captured):
        raw = _read_usd(path, data)
    raw.warnings += captured
    return raw


@contextlib.contextmanager
def native_stderr_into(lines: list[str]):
    """Redirect file descriptor 2 (where USD's C++ diagnostics go, below Python) into a
    temporary file while the block runs; its non-empty lines are appended to ``lines``."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(1 << 16).decode("utf-8", "replace")
            lines += ["USD: " + ln.strip()[:300] for ln in text.splitlines() if ln.strip()]


def _read_usd(path: Path, data: bytes) -> RawMesh:
    from pxr import Sdf, Tf, Usd, UsdGeom, UsdShade

    if path.suffix.lower() == ".usda" and not data.lstrip().startswith(b"#usda"):
        raise InputError("not a USDA file (no '#usda' header)", path)
    if path.suffix.lower() == ".usdc" and not data.startswith(b"PXR-USDC"):
        raise InputError("not a USDC file (bad magic)", path)
    check_layer_tree(path)
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException:
        raise InputError("cannot open as a USD stage (corrupt, truncated or not USD)", path) from None
    if stage is None:
        raise InputError("cannot open USD stage", path)

    up = UsdGeom.GetStageUpAxis(stage)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    root = path.parent
    positions, faces, uvs, face_mat = [], [], [], []
    materials: list[Material] = []
    side_known: list[bool] = []
    mat_index: dict[str, int] = {}
    warnings: list[str] = []
    offset = 0
    time = Usd.TimeCode.Default()
    xcache = UsdGeom.XformCache(time)

    def material_for(mat_prim, double_sided: bool) -> int:
        key = (str(mat_prim.GetPath()) if mat_prim else "__default__") + f"|{double_sided}"
        if key not in mat_index:
            m = _preview_material(mat_prim, root, path, warnings) if mat_prim else Material(
                name="default", base_color=np.array([0.5, 0.5, 0.5, 1.0], np.float32))
            m.double_sided = bool(double_sided)
            names = {x.name for x in materials}
            if m.name in names:
                m.name = f"{m.name}_{'ds' if double_sided else 'ss'}"
            mat_index[key] = len(materials)
            materials.append(m)
            side_known.append(True)
        return mat_index[key]

    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
            continue
        if img.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = mesh.GetPointsAttr().Get(time)
        counts = mesh.GetFaceVertexCountsAttr().Get(time)
        idx = mesh.GetFaceVertexIndicesAttr().Get(time)
        if pts is None or counts is None or idx is None or len(counts) == 0:
            continue
        pts = np.asarray(pts, np.float64).reshape(-1, 3)
        counts = np.asarray(counts, np.int64)
        idx = np.asarray(idx, np.int64)
        if np.any(counts < 0):
            raise InputError(f"mesh {prim.GetPath()}: negative faceVertexCounts", path)
        if counts.sum() != len(idx):
            raise InputError(f"mesh {prim.GetPath()}: faceVertexCounts do not match faceVertexIndices", path)
        if len(idx) and (idx.min() < 0 or idx.max() >= len(pts)):
            raise InputError(f"mesh {prim.GetPath()}: face index out of range", path)
        keep_poly = counts >= 3
        m4 = np.asarray(xcache.GetLocalToWorldTransform(prim), np.float64)  # row-vector convention
        if not np.all(np.isfinite(m4)):
            raise InputError(f"mesh {prim.GetPath()}: NaN or infinite transform", path)
        with np.errstate(all="ignore"):  # NaN / Inf positions are refused by load_plant
            wp = pts @ m4[:3, :3] + m4[3, :3]
        corner_start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        # drop polygons with < 3 corners (points/lines) by triangulating only the rest
        poly_ids = np.nonzero(keep_poly)[0]
        sel = np.concatenate([np.arange(corner_start[p], corner_start[p] + counts[p]) for p in poly_ids]) \
            if not keep_poly.all() else np.arange(len(idx))
        tri = fan_triangulate(counts[keep_poly])
        tri_corner = sel[tri]  # (T, 3) indices into the mesh's corner list
        tri_poly = np.repeat(poly_ids, counts[keep_poly] - 2)
        f = idx[tri_corner]
        left = mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded
        if left != (np.linalg.det(m4[:3, :3]) < 0):
            f = f[:, ::-1]
            tri_corner = tri_corner[:, ::-1]
        uv = _st(prim, len(pts), len(counts), len(idx), tri_corner, f, tri_poly, warnings)

        ds = bool(mesh.GetDoubleSidedAttr().Get(time) or False)
        binding = UsdShade.MaterialBindingAPI(prim)
        fm = np.full(len(f), material_for(binding.ComputeBoundMaterial()[0].GetPrim() or None, ds), np.int64)
        for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
            sub_mat = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()[0]
            if not sub_mat:
                continue
            members = np.asarray(subset.GetIndicesAttr().Get(time) or [], np.int64)
            fm[np.isin(tri_poly, members)] = material_for(sub_mat.GetPrim(), ds)
        positions.append(wp)
        faces.append(f + offset)
        uvs.append(uv)
        face_mat.append(fm)
        offset += len(wp)

    if not faces:
        raise InputError("empty mesh: USD stage has no UsdGeomMesh with faces", path)
    return RawMesh(
        positions=np.concatenate(positions), faces=np.concatenate(faces), uvs=np.concatenate(uvs),
        face_material=np.concatenate(face_mat), materials=materials, side_known=side_known,
        up_axis=str(up), meters_per_unit=mpu, warnings=warnings,
    )


def check_layer_tree(path: Path) -> None:
    """Open the root layer alone and walk its sublayers / references / payloads / value clips:
    every layer it composes must lie inside the input file's folder tree and be a regular file
    (checked before the stage opens them), and no layer may compose itself (a cycle)."""
    from pxr import Sdf, Tf

    root = path.parent
    done: set[Path] = set()

    def visit(layer_path: Path, chain: list[Path]) -> None:
        if layer_path in chain:
            loop = " -> ".join(p.name for p in chain[chain.index(layer_path):] + [layer_path])
            raise InputError(f"USD layers compose in a cycle ({loop}); refused", path)
        if layer_path in done:
            return
        if len(chain) > MAX_LAYER_DEPTH:
            raise InputError(f"USD layers nest deeper than {MAX_LAYER_DEPTH}; refused", path)
        try:
            layer = Sdf.Layer.FindOrOpen(str(layer_path))
        except Tf.ErrorException:
            raise InputError("cannot open as a USD stage (corrupt, truncated or not USD)"
                             if not chain else f"cannot read USD layer {layer_path.name!r}",
                             path) from None
        if layer is None:
            raise InputError("cannot open as a USD stage (corrupt, truncated or not USD)", path)
        deps = [safe_path(dep, layer_path.parent, root, path, what="USD layer")
                for dep in layer.GetCompositionAssetDependencies() if dep]
        # value clips are not composition arcs (GetCompositionAssetDependencies omits them) but
        # the stage opens them: every clip and clip manifest goes through the same check
        deps += [safe_path(dep, layer_path.parent, root, path, what="USD value clip")
                 for dep in _clip_paths(layer, path)]
        for dep in deps:
            visit(dep, chain + [layer_path])
        done.add(layer_path)

    visit(path.resolve(), [])


def _clip_paths(layer, source: Path) -> list[str]:
    """Asset paths of every value clip set (``clips`` metadata) authored in ``layer``; template
    clips (a file-name pattern, resolved by USD on demand) cannot be checked and are refused."""
    from pxr import Sdf

    found: list[str] = []

    def visit(p):
        if not p.IsPrimPath():
            return
        spec = layer.GetPrimAtPath(p)
        if spec is None or not spec.HasInfo("clips"):
            return
        for clip_set in dict(spec.GetInfo("clips")).values():
            clip_set = dict(clip_set)
            if clip_set.get("templateAssetPath"):
                raise InputError(f"USD template value clips on {p} are not supported; refused", source)
            for a in list(clip_set.get("assetPaths") or []) + [clip_set.get("manifestAssetPath")]:
                ref = getattr(a, "path", a)
                if ref:
                    found.append(str(ref))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return found


def _st(prim, n_points, n_polys, n_corners, tri_corner, f, tri_poly, warnings) -> np.ndarray:
    from pxr import Sdf, UsdGeom

    api = UsdGeom.PrimvarsAPI(prim)
    pv = api.GetPrimvar("st")
    if not pv or not pv.HasValue():
        pv = next((p for p in api.GetPrimvars() if p.GetTypeName() in
                   (Sdf.ValueTypeNames.TexCoord2fArray, Sdf.ValueTypeNames.Float2Array)
                   and p.HasValue()), None)
    if pv is None:
        return np.zeros((len(f), 3, 2), np.float32)
    vals = pv.ComputeFlattened()
    if vals is None:
        return np.zeros((len(f), 3, 2), np.float32)
    vals = np.asarray(vals, np.float32).reshape(-1, 2)
    interp = pv.GetInterpolation()
    if interp == UsdGeom.Tokens.faceVarying and len(vals) == n_corners:
        return vals[tri_corner]
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(vals) == n_points:
        return vals[f]
    if interp == UsdGeom.Tokens.uniform and len(vals) == n_polys:
        return np.repeat(vals[tri_poly][:, None, :], 3, axis=1)
    if interp == UsdGeom.Tokens.constant and len(vals) >= 1:
        return np.broadcast_to(vals[0], (len(f), 3, 2)).copy()
    warnings.append(f"{prim.GetPath()}: texture coordinates with {interp} interpolation and "
                    f"{len(vals)} values do not fit the mesh; ignored")
    return np.zeros((len(f), 3, 2), np.float32)


def _preview_material(mat_prim, root: Path, source: Path, warnings: list[str]) -> Material:
    from pxr import UsdShade

    material = UsdShade.Material(mat_prim)
    m = Material(name=mat_prim.GetName(), base_color=np.array([0.18, 0.18, 0.18, 1.0], np.float32))
    shader = material.ComputeSurfaceSource()[0]
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        warnings.append(f"material {m.name!r}: no UsdPreviewSurface; using grey")
        return m
    color_tex = None
    alpha_tex = None
    diffuse = shader.GetInput("diffuseColor")
    if diffuse:
        src = _texture_source(diffuse)
        if src is not None:
            color_tex = src
        elif diffuse.Get() is not None:
            m.base_color[:3] = np.asarray(diffuse.Get(), np.float32)
    opacity = shader.GetInput("opacity")
    if opacity:
        src = _texture_source(opacity)
        if src is not None:
            alpha_tex = src
        elif opacity.Get() is not None:
            m.base_color[3] = float(opacity.Get())
    threshold = shader.GetInput("opacityThreshold")
    thr = float(threshold.Get()) if threshold and threshold.Get() is not None else 0.0
    texture = None
    for i, tex_shader in enumerate([color_tex, alpha_tex]):
        if tex_shader is None:
            continue
        file_in = tex_shader[0].GetInput("file")
        asset = file_in.Get() if file_in else None
        if asset is None or not asset.path:
            continue
        layer_dir = Path(tex_shader[0].GetPrim().GetStage().GetRootLayer().realPath).parent
        resolved = asset.resolvedPath or asset.path
        if "[" in resolved:  # inside a .usdz package
            warnings.append(f"material {m.name!r}: packaged texture {asset.path!r} not read")
            continue
        p = safe_path(resolved if Path(resolved).is_absolute() else asset.path, layer_dir, root, source)
        img = read_texture(p, source)
        if i == 0:
            texture = img.copy()
            m.texture_path = str(p.relative_to(root.resolve()))
            scale = tex_shader[0].GetInput("scale")
            if scale and scale.Get() is not None:
                m.base_color[:3] = np.asarray(scale.Get(), np.float32)[:3]
            else:
                m.base_color[:3] = 1.0
        else:
            channel = tex_shader[1]
            a = img[..., 3] if channel == "a" else img[..., {"r": 0, "g": 1, "b": 2}.get(channel, 0)]
            if texture is None:
                texture = np.full(img.shape[:2] + (4,), 255, np.uint8)
                m.texture_path = str(p.relative_to(root.resolve()))
            if a.shape != texture.shape[:2]:
                from PIL import Image

                a = np.asarray(Image.fromarray(a).resize((texture.shape[1], texture.shape[0])))
            texture[..., 3] = a
    m.texture = texture
    if alpha_tex is not None or m.base_color[3] < 1.0:
        m.alpha_mode = "MASK" if thr > 0 else "BLEND"
        m.alpha_cutoff = thr if thr > 0 else 0.5
    return m


def _texture_source(shader_input):
    """(UsdUVTexture shader, output name) feeding this input, or None."""
    from pxr import UsdShade

    if not shader_input.HasConnectedSource():
        return None
    src = shader_input.GetConnectedSource()
    if not src:
        return None
    shader = UsdShade.Shader(src[0].GetPrim())
    if shader and shader.GetIdAttr().Get() == "UsdUVTexture":
        return shader, str(src[1])
    return None
