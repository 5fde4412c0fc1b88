"""Small USD writing helpers shared by the asset and forest writers: numpy -> Vt arrays, custom
attributes, a complete UsdPreviewSurface, a triangle Mesh with faceVarying st, per-material
GeomSubsets and transfer primvars, PNG previews, stage metadata (Y up, metres)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from pxr import Gf, Sdf, Tf, UsdGeom, UsdShade, Vt

from pipeline import __version__
from pipeline.export import schema
from pipeline.errors import PlantbakeError


def save_layer(layer, path: Path) -> None:
    """``layer.Save()`` with USD's write failures as one-line errors: "disk full" (transient)
    when the disk or quota ran out, else the reason, naming ``path``."""
    try:
        ok = layer.Save()
    except Tf.ErrorException as exc:
        text = str(exc)
        if "No space left" in text or "quota exceeded" in text.lower():
            raise PlantbakeError("disk full", path, transient=True) from None
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        raise PlantbakeError(f"cannot write USD layer ({(lines or ['unknown error'])[0][:200]})", path) from None
    if not ok:
        raise PlantbakeError("cannot write USD layer", path)


def vec3f(a: np.ndarray):
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, np.float32).reshape(-1, 3))


def vec2f(a: np.ndarray):
    return Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(a, np.float32).reshape(-1, 2))


def ints(a: np.ndarray):
    return Vt.IntArray.FromNumpy(np.ascontiguousarray(a, np.int32).reshape(-1))


def halves(a: np.ndarray):
    return Vt.HalfArray.FromNumpy(np.ascontiguousarray(a, np.float16).reshape(-1))


def doubles(a: np.ndarray):
    return Vt.DoubleArray.FromNumpy(np.ascontiguousarray(a, np.float64).reshape(-1))


def set_custom(prim, name: str, type_name, value) -> None:
    attr = prim.CreateAttribute(name, type_name, custom=True)
    attr.Set(value)


def write_png(rgba: np.ndarray, path: Path) -> None:
    """(H, W, 4|3) uint8 or float in [0,1] -> PNG, straight alpha, row 0 at the top."""
    a = np.asarray(rgba)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(np.nan_to_num(a) * 255.0), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    mode = "RGBA" if a.shape[2] == 4 else "RGB"
    Image.fromarray(np.ascontiguousarray(a[:, :, :4]), mode).save(path, optimize=False)


def preview_surface(stage, mat_path: str, *, color_file: str | None, base_color: np.ndarray,
                     opacity_from_texture: bool, cutoff: float | None, wrap: str = "repeat"):
    """A complete UsdPreviewSurface material; returns the UsdShade.Material."""
    material = UsdShade.Material.Define(stage, mat_path)
    surface = UsdShade.Shader.Define(stage, f"{mat_path}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    bc = np.asarray(base_color, np.float64).reshape(-1)
    if color_file is not None:
        reader = UsdShade.Shader.Define(stage, f"{mat_path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        reader_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        tex = UsdShade.Shader.Define(stage, f"{mat_path}/ColorTexture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(color_file))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader_out)
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
        # base_color factor is linear; scale multiplies the decoded (linear) texture
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*[float(x) for x in bc[:4]]))
        rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
        if opacity_from_texture:
            a = tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
            surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(a)
    else:
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(
            Gf.Vec3f(*[float(x) for x in bc[:3]]))
        if bc.size > 3 and bc[3] < 1.0:
            surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(bc[3]))
    if cutoff is not None:
        surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(float(cutoff))
    out = surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(out)
    return material


def triangle_mesh(stage, path: str, positions, faces, uvs, face_material, materials_usd, *,
          double_sided: bool, coeffs: np.ndarray | None, bounce: np.ndarray | None = None):
    """A triangle Mesh with faceVarying st, per-material GeomSubsets and transfer primvars."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    positions = np.asarray(positions)
    faces = np.asarray(faces, np.int32).reshape(-1, 3)
    mesh.CreatePointsAttr(vec3f(positions))
    mesh.CreateFaceVertexCountsAttr(ints(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(ints(faces))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(bool(double_sided))
    if len(positions):
        lo, hi = positions.min(0), positions.max(0)
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    pv = UsdGeom.PrimvarsAPI(mesh)
    st = pv.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(vec2f(np.asarray(uvs, np.float32).reshape(-1, 2)))
    transfer_primvars(mesh.GetPrim(), coeffs, bounce)
    face_material = np.asarray(face_material, np.int32).reshape(-1)
    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    used = np.unique(face_material) if len(face_material) else np.zeros(0, np.int32)
    if len(used) == 1:
        binding.Bind(materials_usd[int(used[0])])
    else:
        for m in used:
            idx = np.nonzero(face_material == m)[0]
            subset = binding.CreateMaterialBindSubset(
                f"mat{int(m)}", ints(idx), UsdGeom.Tokens.face)
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(materials_usd[int(m)])
        if len(used):
            binding.SetMaterialBindSubsetsFamilyType(UsdGeom.Tokens.partition)
    set_custom(mesh.GetPrim(), schema.FACE_MATERIAL, Sdf.ValueTypeNames.IntArray, ints(face_material))
    # points are float32; the exact float64 positions travel beside them for the round trip
    set_custom(mesh.GetPrim(), schema.POSITIONS, Sdf.ValueTypeNames.DoubleArray, doubles(positions))
    return mesh


def transfer_primvars(prim, coeffs: np.ndarray | None, bounce: np.ndarray | None = None) -> None:
    """coeffs (V, S, K, C) -> primvars:plantbake:transferFront / Back, vertex, elementSize K*C;
    bounce (V, S, K, B) (Transfer.bounce) -> primvars:plantbake:bounceFront / Back, K*B; both
    half floats, like the atlases' SH (RGBA16F): a relative rounding of 2**-11, against a Monte
    Carlo noise of 1-3 % at the default samples, and the shared willow's 180k vertices are 19 MB
    of transfer instead of 39 (its default asset 150.0 MB, 1.13x the issue-16 base; at error bound
    0.01 1.37x instead of 1.51x; docs/benchmarks.md)."""
    if coeffs is None:
        return
    if bounce is not None:
        b = np.asarray(bounce, np.float32)
        pvb = UsdGeom.PrimvarsAPI(prim)
        for side, label in zip(range(b.shape[1]), ("bounceFront", "bounceBack")):
            pvb.CreatePrimvar(schema.attr(label), Sdf.ValueTypeNames.HalfArray, UsdGeom.Tokens.vertex,
                              b.shape[2] * b.shape[3]).Set(halves(b[:, side]))
        set_custom(prim, schema.TRANSFER_BOUNCE_SHAPE, Sdf.ValueTypeNames.IntArray, ints(np.array(b.shape)))
    coeffs = np.asarray(coeffs, np.float32)
    v, s, k, c = coeffs.shape
    pv = UsdGeom.PrimvarsAPI(prim)
    for side, label in zip(range(s), ("transferFront", "transferBack")):
        p = pv.CreatePrimvar(schema.attr(label), Sdf.ValueTypeNames.HalfArray,
                             UsdGeom.Tokens.vertex, k * c)
        p.Set(halves(coeffs[:, side]))
    set_custom(prim, schema.TRANSFER_SHAPE, Sdf.ValueTypeNames.IntArray, ints(np.array([v, s, k, c])))
    set_custom(prim, schema.TRANSFER_CHANNEL_ORDER, Sdf.ValueTypeNames.String,
            "per vertex: channel k-major, index k*C + c; C = bands^2, SH index l*l+l+m")




def stage_metadata(stage, name: str) -> None:
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetMetadata("comment", f"plantbake {__version__} asset '{name}'")


def unique_ident(raw: str, used: set[str], prefix: str) -> str:
    ident = prefix + Tf.MakeValidIdentifier(raw)
    base, n = ident, 1
    while ident in used:
        ident = f"{base}_{n}"
        n += 1
    used.add(ident)
    return ident


def input_name(key: str) -> str:
    """texture_io key ('sh_front', 'color') -> material input name (camelCase, 'shFront')."""
    parts = [p for p in str(key).replace("-", "_").split("_") if p]
    camel = parts[0] + "".join(p[:1].upper() + p[1:] for p in parts[1:]) if parts else "file"
    return Tf.MakeValidIdentifier(camel)
