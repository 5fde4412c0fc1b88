"""Every bad-input case through the real CLI: exit 2, one line on stderr naming the file, no
traceback, nothing written. The cases run in parallel subprocesses (one fixture) to stay fast."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.errors import InputError
from pipeline.examples.generate import write_example
from pipeline.load.dispatch import load_plant

CLI = [shutil.which("plantbake")] if shutil.which("plantbake") else [sys.executable, "-m", "pipeline.cli"]


def _quad_obj(folder: Path, name: str, mtl: str | None = None, verts="v 0 0 0\nv 1 0 0\nv 1 1 0\n") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    head = ""
    if mtl is not None:
        (folder / f"{Path(name).stem}.mtl").write_text(mtl)
        head = f"mtllib {Path(name).stem}.mtl\nusemtl leaves\n"
    p = folder / name
    p.write_text(head + verts + "vt 0 0\nvt 1 0\nvt 1 1\nf 1/1 2/2 3/3\n")
    return p


def build_cases(root: Path) -> dict[str, list[str]]:
    """name -> argv (after 'plantbake'); each input lives in its own folder."""
    good = root / "good"
    good.mkdir()
    glb = write_example("shrub", good / "shrub.glb", size=600)
    obj = write_example("shrub", good / "shrub.obj", size=600)
    cases: dict[str, Path] = {}

    def folder(name):
        d = root / name
        d.mkdir()
        return d

    d = folder("truncated_glb")
    (d / "t.glb").write_bytes(glb.read_bytes()[: glb.stat().st_size // 2])
    cases["truncated_glb"] = d / "t.glb"

    d = folder("truncated_obj_vertices")
    text = obj.read_text()
    (d / "t.obj").write_text(text[: text.index("\nv ", 200) + 40])  # cut inside the vertex block
    cases["truncated_obj_vertices"] = d / "t.obj"

    d = folder("truncated_obj_face")
    cut = text.index("\nf ", text.index("usemtl")) + 8  # 'f 1/1 2' : a face with two corners
    (d / "t.obj").write_text(text[:cut])
    shutil.copy(good / "shrub.mtl", d / "shrub.mtl")
    shutil.copy(next(good.glob("*.png")), d)
    cases["truncated_obj_face"] = d / "t.obj"

    d = folder("corrupt_glb")
    (d / "c.glb").write_bytes(np.random.default_rng(0).bytes(5000))
    cases["corrupt_glb"] = d / "c.glb"

    d = folder("corrupt_glb_json")
    data = bytearray(glb.read_bytes())
    data[20:60] = b"{{{{ this is not json at all !!!!!!!!!!!"
    (d / "c.glb").write_bytes(bytes(data))
    cases["corrupt_glb_json"] = d / "c.glb"

    d = folder("corrupt_obj_binary")
    (d / "c.obj").write_bytes(b"\x00\x01\x02garbage" * 100)
    cases["corrupt_obj_binary"] = d / "c.obj"

    d = folder("corrupt_obj_numbers")
    (d / "c.obj").write_text("v 0 0 0\nv 1 zero 0\nv 1 1 0\nf 1 2 3\n")
    cases["corrupt_obj_numbers"] = d / "c.obj"

    d = folder("corrupt_usda")
    (d / "c.usda").write_text("#usda 1.0\n(\n  upAxis = \ndef Mesh \"x\" { int[] faceVertexCounts = [3 \n")
    cases["corrupt_usda"] = d / "c.usda"

    d = folder("corrupt_ply")
    (d / "c.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\n"
                              b"property float y\nproperty float z\nelement face 50\n"
                              b"property list uchar int vertex_indices\nend_header\n" + b"\x01" * 64)
    cases["corrupt_ply"] = d / "c.ply"

    d = folder("png_as_obj")
    Image.new("RGB", (8, 8)).save(d / "image.png")
    os.rename(d / "image.png", d / "image.obj")
    cases["png_as_obj"] = d / "image.obj"

    d = folder("text_as_obj")
    (d / "notes.obj").write_text("Dear diary,\ntoday I planted a tree.\n")
    cases["text_as_obj"] = d / "notes.obj"

    d = folder("gltf_without_meshes")
    (d / "n.gltf").write_text(json.dumps({"asset": {"version": "2.0"}, "scenes": [{"nodes": []}]}))
    cases["gltf_without_meshes"] = d / "n.gltf"

    d = folder("point_cloud_ply")
    (d / "p.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                             "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    cases["point_cloud_ply"] = d / "p.ply"

    d = folder("empty_file")
    (d / "e.glb").write_bytes(b"")
    cases["empty_file"] = d / "e.glb"

    d = folder("empty_mesh")
    (d / "e.obj").write_text("# nothing but vertices\nv 0 0 0\nv 1 0 0\n")
    cases["empty_mesh"] = d / "e.obj"

    cases["nan_coordinates"] = _quad_obj(folder("nan_coordinates"), "n.obj", verts="v 0 0 0\nv nan 0 0\nv 1 1 0\n")
    cases["inf_coordinates"] = _quad_obj(folder("inf_coordinates"), "i.obj", verts="v 0 0 0\nv 1 inf 0\nv 1 1 0\n")
    cases["missing_texture"] = _quad_obj(folder("missing_texture"), "m.obj",
                                         "newmtl leaves\nmap_Kd no_such_leaf.png\nmap_d no_such_leaf.png\n")
    d = folder("texture_outside")
    Image.new("RGBA", (4, 4)).save(root / "secret.png")
    cases["texture_outside"] = _quad_obj(d / "plant", "o.obj", "newmtl leaves\nmap_Kd ../../secret.png\n")
    cases["texture_absolute"] = _quad_obj(folder("texture_absolute"), "a.obj",
                                          f"newmtl leaves\nmap_Kd {root / 'secret.png'}\n")
    d = folder("gltf_uri_outside")
    doc = json.loads(json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": "../secret.bin", "byteLength": 36}],
                                 "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]}))
    (root / "secret.bin").write_bytes(b"\x00" * 36)
    (d / "u.gltf").write_text(json.dumps(doc))
    cases["gltf_uri_outside"] = d / "u.gltf"

    d = folder("usd_reference_outside")
    (root / "other.usda").write_text('#usda 1.0\n(\n    defaultPrim = "M"\n)\ndef Mesh "M"\n{\n'
                                     '    point3f[] points = [(0,0,0), (1,0,0), (0,1,0)]\n'
                                     '    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 2]\n}\n')
    (d / "r.usda").write_text('#usda 1.0\ndef "R" ( references = @../other.usda@ ) {}\n')
    cases["usd_reference_outside"] = d / "r.usda"

    d = folder("unsupported_format")
    (d / "tree.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    cases["unsupported_format"] = d / "tree.fbx"
    cases["missing_input"] = root / "missing_input" / "nope.obj"
    (root / "missing_input").mkdir()

    argv = {name: ["inspect", str(p)] for name, p in cases.items()}
    # bad parameters of the example command: nothing may be written
    (root / "example_size").mkdir()
    argv["example_size"] = ["example", "grass", "-o", str(root / "example_size" / "g.glb"), "--size", "5"]
    (root / "example_suffix").mkdir()
    argv["example_suffix"] = ["example", "grass", "-o", str(root / "example_suffix" / "g.fbx")]
    (root / "example_seed").mkdir()
    argv["example_seed"] = ["example", "grass", "-o", str(root / "example_seed" / "g.obj"), "--seed", "-3"]
    return argv


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    argv = build_cases(root)
    before = {name: sorted(p.name for p in (root / name).rglob("*")) for name in argv}

    def run(item):
        name, args = item
        r = subprocess.run(CLI + args, capture_output=True, text=True, timeout=300, cwd=root / name)
        after = sorted(p.name for p in (root / name).rglob("*"))
        return name, (args, r, before[name], after)

    with ThreadPoolExecutor(max_workers=4) as pool:
        return dict(pool.map(run, argv.items()))


CASES = ["truncated_glb", "truncated_obj_vertices", "truncated_obj_face", "corrupt_glb", "corrupt_glb_json",
         "corrupt_obj_binary", "corrupt_obj_numbers", "corrupt_usda", "corrupt_ply", "png_as_obj", "text_as_obj",
         "gltf_without_meshes", "point_cloud_ply", "empty_file", "empty_mesh", "nan_coordinates",
         "inf_coordinates", "missing_texture", "texture_outside", "texture_absolute", "gltf_uri_outside",
         "usd_reference_outside", "unsupported_format", "missing_input", "example_size", "example_suffix", "example_seed"]

EXPECT = {  # a word the message must contain (what the problem is)
    "truncated_glb": "truncated", "corrupt_glb": "GLB", "corrupt_glb_json": "JSON",
    "corrupt_obj_binary": "binary", "png_as_obj": "binary", "text_as_obj": "no OBJ geometry",
    "gltf_without_meshes": "no meshes", "point_cloud_ply": "point cloud", "empty_file": "empty",
    "empty_mesh": "empty mesh", "nan_coordinates": "NaN", "inf_coordinates": "infinite",
    "missing_texture": "no_such_leaf.png", "texture_outside": "outside", "texture_absolute": "outside",
    "gltf_uri_outside": "outside", "usd_reference_outside": "outside", "unsupported_format": "unsupported", "missing_input": "no such file",
    "example_size": "--size", "example_suffix": ".fbx", "example_seed": "--seed",
}


@pytest.mark.parametrize("name", CASES)
def test_bad_input_one_line_exit_2(results, name):
    args, r, before, after = results[name]
    err = r.stderr.strip()
    assert r.returncode == 2, (name, r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    assert len(err.splitlines()) == 1, err
    target = Path(args[1] if args[0] == "inspect" else args[3])
    assert target.name in err or target.parent.name in err, err
    if name in EXPECT:
        assert EXPECT[name].lower() in err.lower(), err
    assert after == before  # nothing written
    assert r.stdout == ""


def test_refused_texture_is_never_opened(tmp_path, monkeypatch):
    """The path check happens before any read: make the outside file unreadable garbage and
    make sure the error is the refusal, not a decode error."""
    (tmp_path / "outside.png").write_bytes(b"not a png")
    p = _quad_obj(tmp_path / "in", "x.obj", "newmtl leaves\nmap_Kd ../outside.png\n")
    with pytest.raises(InputError, match="outside"):
        load_plant(p)


def test_symlink_out_of_the_tree_is_refused(tmp_path):
    Image.new("RGBA", (4, 4)).save(tmp_path / "real.png")
    d = tmp_path / "in"
    p = _quad_obj(d, "x.obj", "newmtl leaves\nmap_Kd leaf.png\n")
    (d / "leaf.png").symlink_to(tmp_path / "real.png")
    with pytest.raises(InputError, match="outside"):
        load_plant(p)
