"""Loaders: OBJ+MTL, glTF/GLB, PLY, USD on generated and hand-made files, and on ../shared/plants."""
from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest
from PIL import Image

from pipeline.errors import SettingsError
from pipeline.examples.generate import write_plant
from pipeline.load.dispatch import LoadSettings, load_plant
from pipeline.model import (DEFAULT_BARK_ALBEDO, DEFAULT_LEAF_REFLECTANCE, DEFAULT_LEAF_TRANSMITTANCE,
                            Material, Plant)

# ---------------------------------------------------------------------------------------------
# helpers


def texel_texture(w=8, h=4) -> np.ndarray:
    """Every texel a distinct colour: R = column * 30, G = row * 60; alpha 0 in the top-left."""
    t = np.zeros((h, w, 4), np.uint8)
    t[..., 0] = (np.arange(w) * 30)[None, :]
    t[..., 1] = (np.arange(h) * 60)[:, None]
    t[..., 2] = 200
    t[..., 3] = 255
    t[: h // 2, : w // 2, 3] = 0
    return t


def sample(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texel at uv in the model's convention (V up, row 0 = top)."""
    h, w = texture.shape[:2]
    col = np.clip(np.floor(uv[..., 0] * w).astype(int), 0, w - 1)
    row = np.clip(np.floor((1.0 - uv[..., 1]) * h).astype(int), 0, h - 1)
    return texture[row, col]


def texel_plant() -> tuple[Plant, list[tuple[int, int]]]:
    """One small triangle per chosen texel, its three corner UVs inside that texel."""
    tex = texel_texture()
    h, w = tex.shape[:2]
    texels = [(0, 0), (1, 6), (3, 7), (2, 3)]  # (row, col)
    pos, faces, uvs = [], [], []
    for i, (r, c) in enumerate(texels):
        pos += [[i, 0, 0], [i + 1, 0, 0], [i, 1, 0]]
        faces.append([3 * i, 3 * i + 1, 3 * i + 2])
        u0, v0 = (c + 0.3) / w, 1.0 - (r + 0.7) / h  # lower-left part of the texel
        uvs.append([[u0, v0], [u0 + 0.3 / w, v0], [u0, v0 + 0.3 / h]])
    m = Material(name="leafy", texture=tex, alpha_mode="MASK", double_sided=True, role="leaf")
    plant = Plant("texels", np.array(pos, float), np.array(faces, np.int32), np.array(uvs, np.float32),
                  np.zeros(len(faces), np.int32), [m])
    return plant, texels


def glb_texcoords(path) -> np.ndarray:
    """Raw TEXCOORD_0 (glTF convention: v = 0 is the top row) of the first primitive."""
    data = path.read_bytes()
    jlen = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + jlen])
    binary = data[20 + jlen + 8:]
    prim = doc["meshes"][0]["primitives"][0]
    acc = doc["accessors"][prim["attributes"]["TEXCOORD_0"]]
    view = doc["bufferViews"][acc["bufferView"]]
    uv = np.frombuffer(binary, np.float32, acc["count"] * 2, view["byteOffset"]).reshape(-1, 2)
    idx_acc = doc["accessors"][prim["indices"]]
    iview = doc["bufferViews"][idx_acc["bufferView"]]
    idx = np.frombuffer(binary, np.uint32, idx_acc["count"], iview["byteOffset"])
    return uv[idx].reshape(-1, 3, 2)


# ---------------------------------------------------------------------------------------------
# texture coordinates hit the right texel in every format


@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_uv_lookup_hits_the_right_texel(tmp_path, suffix):
    plant, texels = texel_plant()
    path = write_plant(plant, tmp_path / f"t{suffix}")
    p = load_plant(path)
    tex = p.materials[0].texture
    assert tex.shape == (4, 8, 4)
    for f, (r, c) in enumerate(texels):
        got = sample(tex, p.uvs[f])
        assert np.all(got == texel_texture()[r, c]), (f, r, c)


def test_glb_uses_gltf_top_left_uv_convention(tmp_path):
    """The GLB we write is correct glTF: its raw v indexes rows from the top of the image."""
    plant, texels = texel_plant()
    path = write_plant(plant, tmp_path / "t.glb")
    raw = glb_texcoords(path)
    tex = texel_texture()
    h, w = tex.shape[:2]
    for f, (r, c) in enumerate(texels):
        rows = np.floor(raw[f, :, 1] * h).astype(int)
        cols = np.floor(raw[f, :, 0] * w).astype(int)
        assert np.all(rows == r) and np.all(cols == c)


def test_willow_texture_rows_match_the_png(shared_plants):
    """The willow GLB embeds aspen_color.png: the decoded texture must equal the PNG read from
    disk row for row (row 0 = top), and its leaf UVs stay inside the image."""
    willow, png = shared_plants / "sapling_weeping_willow.glb", shared_plants / "aspen_color.png"
    if not (willow.exists() and png.exists()):
        pytest.skip("willow or aspen_color.png absent")
    p = load_plant(willow)
    leaf = next(i for i, m in enumerate(p.materials) if m.role == "leaf")
    expected = np.asarray(Image.open(png).convert("RGBA"))
    assert np.array_equal(p.materials[leaf].texture, expected)
    uv = p.uvs[p.face_material == leaf]
    assert uv.min() >= 0.0 and uv.max() <= 1.0


# ---------------------------------------------------------------------------------------------
# OBJ + MTL


def _write_quad_obj(folder, mtl_body: str, name="plant.obj", usemtl="leaves"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "plant.mtl").write_text(mtl_body)
    (folder / name).write_text(
        "mtllib plant.mtl\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        f"usemtl {usemtl}\nf 1/1 2/2 3/3 4/4\n"
    )
    return folder / name


def _palette_png(path, transparent_index=0):
    img = Image.new("P", (16, 16), 1)
    img.putpalette([0, 0, 0, 30, 160, 40] + [0] * 762)
    px = img.load()
    for y in range(16):
        for x in range(16):
            if (x - 8) ** 2 + (y - 8) ** 2 > 40:
                px[x, y] = transparent_index
    img.save(path, transparency=transparent_index)


def test_obj_palette_png_with_trns_and_map_d(tmp_path):
    _palette_png(tmp_path / "leaf.png")
    path = _write_quad_obj(tmp_path, "newmtl leaves\nKd 1 1 1\nmap_Kd leaf.png\nmap_d leaf.png\n")
    p = load_plant(path)
    assert p.n_faces == 2  # the quad is fan-triangulated
    m = p.materials[0]
    assert m.texture.shape == (16, 16, 4) and m.texture.dtype == np.uint8
    assert m.texture[0, 0, 3] == 0 and m.texture[8, 8, 3] == 255
    assert tuple(m.texture[8, 8, :3]) == (30, 160, 40)
    assert m.alpha_mode == "MASK" and m.alpha_cutoff == 0.5
    assert m.role == "leaf" and m.double_sided
    assert np.allclose(m.reflectance, DEFAULT_LEAF_REFLECTANCE)
    assert np.allclose(m.transmittance, DEFAULT_LEAF_TRANSMITTANCE)
    assert p.source_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_obj_separate_map_d_gives_alpha(tmp_path):
    Image.new("RGB", (8, 8), (20, 140, 30)).save(tmp_path / "col.png")
    mask = np.zeros((8, 8), np.uint8)
    mask[2:6, 2:6] = 255
    Image.fromarray(mask, "L").save(tmp_path / "mask.png")
    path = _write_quad_obj(tmp_path, "newmtl thing\nmap_Kd col.png\nmap_d -clamp on mask.png\n", usemtl="thing")
    m = load_plant(path).materials[0]
    assert np.array_equal(m.texture[..., 3], mask)
    assert tuple(m.texture[4, 4, :3]) == (20, 140, 30)
    assert m.alpha_mode == "MASK" and m.role == "leaf"  # alpha-tested -> leaf, whatever the name


def test_obj_kd_only_is_bark(tmp_path):
    path = _write_quad_obj(tmp_path, "newmtl trunk\nKd 0.35 0.27 0.2\n", usemtl="trunk")
    m = load_plant(path).materials[0]
    assert m.role == "bark" and m.alpha_mode == "OPAQUE" and m.texture is None
    assert np.allclose(m.base_color, [0.35, 0.27, 0.2, 1.0])
    assert np.allclose(m.reflectance, DEFAULT_BARK_ALBEDO) and not m.translucent


def test_obj_name_says_leaf(tmp_path):
    path = _write_quad_obj(tmp_path, "newmtl Pine_Needles\nKd 0.1 0.3 0.1\n", usemtl="Pine_Needles")
    assert load_plant(path).materials[0].role == "leaf"


def test_material_overrides(tmp_path):
    _palette_png(tmp_path / "leaf.png")
    body = "newmtl leaves\nmap_Kd leaf.png\nmap_d leaf.png\nnewmtl bark\nKd 0.3 0.2 0.1\n"
    (tmp_path / "plant.mtl").write_text(body)
    (tmp_path / "two.obj").write_text(
        "mtllib plant.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\n"
        "usemtl leaves\nf 1/1 2/2 3/3\nusemtl bark\nf 1/1 3/3 4/2\n")
    s = LoadSettings(material_overrides={"leaf": {"reflectance": [0.1, 0.2, 0.1], "transmittance": 0.05},
                                         "bark": {"albedo": [0.3, 0.3, 0.3]}})
    p = load_plant(tmp_path / "two.obj", s)
    by = {m.name: m for m in p.materials}
    assert np.allclose(by["leaves"].reflectance, [0.1, 0.2, 0.1]) and np.allclose(by["leaves"].transmittance, 0.05)
    assert np.allclose(by["bark"].reflectance, 0.3) and not by["bark"].translucent
    s2 = LoadSettings(material_overrides={"bark": {"role": "leaf"}, "leaves": {"double_sided": False}})
    by = {m.name: m for m in load_plant(tmp_path / "two.obj", s2).materials}
    assert by["bark"].role == "leaf" and by["bark"].translucent
    assert not by["leaves"].double_sided
    with pytest.raises(SettingsError):
        LoadSettings(material_overrides={"leaf": {"colour": 1}})
    with pytest.raises(SettingsError):
        load_plant(tmp_path / "two.obj", LoadSettings(material_overrides={"leaf": {"reflectance": [2, 0, 0]}}))


def test_obj_negative_indices_and_polygons(tmp_path):
    (tmp_path / "neg.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0.5 1.5 0\nf -5 -4 -3 -1 -2\n")
    p = load_plant(tmp_path / "neg.obj")
    assert p.n_faces == 3
    assert np.isclose(p.face_areas().sum(), 1.0 + 0.25)


# ---------------------------------------------------------------------------------------------
# glTF, PLY, USD


def test_gltf_materials_and_node_transform(tmp_path):
    import trimesh

    tex = Image.fromarray(texel_texture())
    mat = trimesh.visual.material.PBRMaterial(name="leaf_card", baseColorTexture=tex, alphaMode="MASK",
                                              alphaCutoff=0.3, doubleSided=True,
                                              baseColorFactor=[0.5, 1.0, 1.0, 1.0])
    mesh = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=[[0, 0], [1, 0], [0, 1]], material=mat))
    scene = trimesh.Scene()
    scene.add_geometry(mesh, transform=trimesh.transformations.translation_matrix([0, 2, 0]))
    scene.export(tmp_path / "s.glb")
    p = load_plant(tmp_path / "s.glb")
    m = p.materials[0]
    assert m.alpha_mode == "MASK" and m.alpha_cutoff == pytest.approx(0.3) and m.double_sided
    assert m.role == "leaf" and m.texture.shape == (4, 8, 4)
    assert m.base_color[0] == pytest.approx(0.5, abs=1 / 255)
    assert p.bounds()[0, 1] == pytest.approx(2.0)


def test_ply(tmp_path):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=1)
    mesh.export(tmp_path / "ball.ply")
    p = load_plant(tmp_path / "ball.ply")
    assert p.n_faces == len(mesh.faces) and p.materials[0].role == "bark"
    assert np.isclose(p.face_areas().sum(), mesh.area)


def _write_usd(path, up="Z", mpu=0.01, texture="leaf.png", threshold=0.5):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    root = UsdGeom.Xform.Define(stage, "/Plant")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Plant/Card")
    # a 100 x 200 unit quad standing up along +Z (the stage's up axis)
    mesh.CreatePointsAttr(Vt.Vec3fArray([(0, 0, 0), (100, 0, 0), (100, 0, 200), (0, 0, 200)]))
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateDoubleSidedAttr(True)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                   UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    mat = UsdShade.Material.Define(stage, "/Plant/Looks/Leaf")
    shader = UsdShade.Shader.Define(stage, "/Plant/Looks/Leaf/PBR")
    shader.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/Plant/Looks/Leaf/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.ConnectableAPI(), "rgb")
    shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "a")
    shader.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(threshold)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    stage.GetRootLayer().Save()
    return path


def test_usd_z_up_centimetres_preview_surface(tmp_path):
    _palette_png(tmp_path / "leaf.png")
    p = load_plant(_write_usd(tmp_path / "card.usda"))
    lo, hi = p.bounds()
    assert np.allclose(hi - lo, [1.0, 2.0, 0.0])  # Z-up 200 units high -> 2 m along +Y
    assert p.source_up_axis == "Z" and p.source_meters_per_unit == pytest.approx(0.01)
    m = p.materials[0]
    assert m.alpha_mode == "MASK" and m.alpha_cutoff == pytest.approx(0.5) and m.double_sided
    assert m.role == "leaf" and m.texture[0, 0, 3] == 0 and m.texture[8, 8, 3] == 255
    assert p.n_faces == 2 and np.all(p.face_normals()[:, 2] < -0.99) | np.all(p.face_normals()[:, 2] > 0.99)
    assert np.allclose(np.sort(p.uvs.reshape(-1, 2), axis=0)[[0, -1]], [[0, 0], [1, 1]])


# ---------------------------------------------------------------------------------------------
# real plant files

PLANTS = {  # file: (triangles, leaf triangles) from ../shared/plants/PLANTS.md
    "oak_medium.obj": (13806, 10640),
    "pine_medium.obj": (19872, 9840),
    "aspen_small.obj": (3616, 1120),
    "bush_1.obj": (13872, 4992),
    "flower_bushes.glb": (580, None),
    "sapling_weeping_willow.glb": (154852, 63220),
}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_shared_plants_load(shared_plants, name):
    path = shared_plants / name
    if not path.exists():
        pytest.skip(f"{name} absent")
    p = load_plant(path)
    tris, leaves = PLANTS[name]
    assert p.n_faces == tris
    if leaves is not None:
        assert int(p.is_leaf_face().sum()) == leaves
    assert np.all(np.isfinite(p.positions)) and p.uvs.shape == (tris, 3, 2)
    assert p.bounds()[1, 1] > p.bounds()[0, 1]
    for m in p.materials:
        if m.role == "leaf":
            assert m.texture is not None and m.alpha_mode in ("MASK", "BLEND")
            assert m.texture.dtype == np.uint8 and m.texture.shape[2] == 4
            assert (m.texture[..., 3] < 128).any()  # palette/RGBA transparency survived
    assert p.source_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_every_shared_file_loads(shared_plants):
    """Whatever is in the folder (also files added later) loads or fails cleanly."""
    from pipeline.load.dispatch import SUPPORTED_SUFFIXES

    files = [f for f in sorted(shared_plants.iterdir()) if f.suffix.lower() in SUPPORTED_SUFFIXES]
    assert files
    for f in files:
        assert load_plant(f).n_faces > 0
