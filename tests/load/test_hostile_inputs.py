"""Hostile plant files (issue 18, items 1, 6, 7, 8, 18, 22, 23, 24): each bad file is refused by
``plantbake inspect`` with exit 2 and one stderr line naming the file and the problem, nothing
is written, and every path the loader resolved for reading (``pipeline.paths.recording``, the
one resolver all reads go through) lies inside the input file's folder. The legal ones
(several MTL libraries, a PLY texture comment) load without a word on stderr."""
from __future__ import annotations

import base64
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from hostile import (USD_TRIANGLE, assert_one_line_error, png_bytes, png_header_claiming, run_cli,
                     tree, write_glb, write_usda)
from pipeline import paths
from pipeline.errors import InputError
from pipeline.load.dispatch import load_plant

CLIP = '''(
    clips = {{
        dictionary default = {{
            asset[] assetPaths = [@{ref}@]
            string primPath = "/p"
            double2[] active = [(0, 0)]
            double2[] times = [(0, 0)]
        }}
    }}
)'''


def build(root: Path) -> dict[str, tuple[Path, str]]:
    """case -> (input file, word the error line must contain); each in its own folder, with a
    secret file beside the folder that must never be opened."""
    cases: dict[str, tuple[Path, str]] = {}
    (root / "secret.usda").write_text("#usda 1.0\n")
    (root / "secret.png").write_bytes(png_bytes())

    def folder(name: str) -> Path:
        d = root / name / "in"
        d.mkdir(parents=True)
        return d

    # 1: value clips outside the folder, and a FIFO as a clip (would block a reader forever)
    d = folder("usd_clip_outside")
    cases["usd_clip_outside"] = (write_usda(d / "p.usda", prim_meta=CLIP.format(ref="../../secret.usda")), "outside")
    d = folder("usd_clip_fifo")
    os.mkfifo(d / "clip.usda")
    cases["usd_clip_fifo"] = (write_usda(d / "p.usda", prim_meta=CLIP.format(ref="clip.usda")), "not a regular file")
    d = folder("usd_sublayer_fifo")
    os.mkfifo(d / "sub.usda")
    cases["usd_sublayer_fifo"] = (write_usda(d / "p.usda", header="    subLayers = [@sub.usda@]\n"),
                                  "not a regular file")
    # 6: negative glTF accessor count
    d = folder("gltf_negative_count")
    cases["gltf_negative_count"] = (write_glb(d / "n.glb", patch=lambda doc: doc["accessors"][0].update(count=-5)),
                                    "count")
    # 7: negative USD faceVertexCounts that still sum to the index count
    d = folder("usd_negative_counts")
    body = ("    point3f[] points = [(0,0,0), (1,0,0), (0,1,0), (1,1,0)]\n"
            "    int[] faceVertexCounts = [-3, 9]\n    int[] faceVertexIndices = [0, 1, 2, 1, 3, 2]\n")
    cases["usd_negative_counts"] = (write_usda(d / "n.usda", body), "negative faceVertexCounts")
    # 8: unreadable glTF textures
    good = png_bytes()
    d = folder("gltf_corrupt_png")
    cases["gltf_corrupt_png"] = (write_glb(d / "c.glb", image=good[:40] + b"\xff" * (len(good) - 40)), "texture")
    d = folder("gltf_zeroed_png")
    cases["gltf_zeroed_png"] = (write_glb(d / "z.glb", image=b"\0" * len(good)), "texture")
    d = folder("gltf_png_bomb_header")
    cases["gltf_png_bomb_header"] = (write_glb(d / "b.glb", image=png_header_claiming(100000, 100000)), "texture")
    d = folder("gltf_garbage_data_uri")
    junk = base64.b64encode(os.urandom(200_000)).decode()
    cases["gltf_garbage_data_uri"] = (write_glb(d / "g.glb", image_uri="data:image/png;base64," + junk), "texture")
    d = folder("gltf_data_uri_path")
    cases["gltf_data_uri_path"] = (write_glb(d / "p.glb", image_uri="data:x/../../../../etc/passwd"), "data: URI")
    d = folder("gltf_image_uri_outside")
    cases["gltf_image_uri_outside"] = (write_glb(d / "o.glb", image_uri="../../secret.png"), "outside")
    # 22: bad numbers give the right single line, no RuntimeWarning beside it
    d = folder("glb_inf_position")
    cases["glb_inf_position"] = (write_glb(d / "i.glb", positions=[[0, 0, 0], [1, 0, 0], [float("inf"), 1, 0]]),
                                 "infinite")
    d = folder("obj_1e308")
    (d / "h.obj").write_text("v 0 0 0\nv 1e308 0 0\nv 0 1e308 0\nf 1 2 3\n")
    cases["obj_1e308"] = (d / "h.obj", "coordinates reach 1e+308")
    d = folder("usd_nan_scale")
    body = '    float3 xformOp:scale = (nan, 1, 1)\n    uniform token[] xformOpOrder = ["xformOp:scale"]\n' + USD_TRIANGLE
    cases["usd_nan_scale"] = (write_usda(d / "s.usda", body), "NaN or infinite transform")
    d = folder("usd_sublayer_cycle")
    write_usda(d / "b.usda", header="    subLayers = [@a.usda@]\n")
    cases["usd_sublayer_cycle"] = (write_usda(d / "a.usda", header="    subLayers = [@b.usda@]\n"), "cycle")
    d = folder("usd_missing_payload")
    cases["usd_missing_payload"] = (write_usda(d / "m.usda", prim_meta="(payload = @gone.usda@)"), "gone.usda")
    # 23: metersPerUnit = 0
    d = folder("usd_meters_per_unit_0")
    cases["usd_meters_per_unit_0"] = (write_usda(d / "u.usda", header="    metersPerUnit = 0\n"), "metersPerUnit")
    return cases


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile_in")
    built = build(root)
    before = {n: tree(root / n) for n in built}

    def run(item):
        name, (path, _) = item
        r = run_cli(["inspect", path, "--no-cleanup"], cwd=path.parent, timeout=60)
        return name, (r, tree(root / name))

    with ThreadPoolExecutor(max_workers=3) as pool:
        results = dict(pool.map(run, built.items()))
    return root, built, before, results


CASES = ["usd_clip_outside", "usd_clip_fifo", "usd_sublayer_fifo", "gltf_negative_count",
         "usd_negative_counts", "gltf_corrupt_png", "gltf_zeroed_png", "gltf_png_bomb_header",
         "gltf_garbage_data_uri", "gltf_data_uri_path", "gltf_image_uri_outside", "glb_inf_position",
         "obj_1e308", "usd_nan_scale", "usd_sublayer_cycle", "usd_missing_payload", "usd_meters_per_unit_0"]


@pytest.mark.parametrize("name", CASES)
def test_hostile_input_refused_in_one_line(cases, name):
    root, built, before, results = cases
    path, word = built[name]
    r, after = results[name]
    assert_one_line_error(r, path.name, word)
    assert r.stdout == ""
    assert after == before[name]  # nothing written (and no FIFO opened: the command returned)


@pytest.mark.parametrize("name", CASES)
def test_hostile_input_resolves_nothing_outside(cases, name):
    """In process: the refusal is an InputError, and every path the resolver allowed lies inside
    the input's folder (the secret files beside it are never resolved, so never opened)."""
    root, built, _, _ = cases
    path, _ = built[name]
    with paths.recording() as resolved:
        with pytest.raises(InputError):
            load_plant(path)
    assert all(paths.inside(p, path.parent) for p in resolved), resolved


def test_several_mtllib_files_on_one_line(tmp_path):
    """24: ``mtllib a.mtl b.mtl`` (legal OBJ) reads both libraries."""
    (tmp_path / "a.mtl").write_text("newmtl bark\nKd 0.3 0.2 0.1\n")
    (tmp_path / "b.mtl").write_text("newmtl leaf\nKd 0.1 0.6 0.1\n")
    p = tmp_path / "two.obj"
    p.write_text("mtllib a.mtl b.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
                 "usemtl bark\nf 1 2 3\nusemtl leaf\nf 2 4 3\n")
    with paths.recording() as resolved:
        plant = load_plant(p)
    assert {m.name: round(float(m.base_color[1]), 3) for m in plant.materials} == {"bark": 0.2, "leaf": 0.6}
    assert sorted(x.name for x in resolved) == ["a.mtl", "b.mtl"]
    assert plant.warnings == []
    r = run_cli(["inspect", p, "--no-cleanup"], cwd=tmp_path)
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_mtllib_name_with_a_blank_still_read(tmp_path):
    (tmp_path / "my leaves.mtl").write_text("newmtl leaf\nKd 0.1 0.6 0.1\n")
    p = tmp_path / "one.obj"
    p.write_text("mtllib my leaves.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl leaf\nf 1 2 3\n")
    assert [m.name for m in load_plant(p).materials] == ["leaf"]


def test_ply_texture_comment_reads_texture_and_prints_nothing(tmp_path):
    """18: a PLY with ``comment TextureFile`` loads its texture through the folder check; no
    trimesh traceback (or anything else) on stderr."""
    (tmp_path / "leaf.png").write_bytes(png_bytes(rgba=(10, 200, 10, 255)))
    p = tmp_path / "t.ply"
    p.write_text("ply\nformat ascii 1.0\ncomment TextureFile leaf.png\nelement vertex 3\n"
                 "property float x\nproperty float y\nproperty float z\nproperty float s\nproperty float t\n"
                 "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                 "0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n")
    with paths.recording() as resolved:
        plant = load_plant(p)
    assert plant.materials[0].texture.shape == (8, 8, 4)
    assert resolved == [(tmp_path / "leaf.png").resolve()]
    r = run_cli(["inspect", p, "--no-cleanup"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""


def test_ply_texture_comment_outside_refused(tmp_path):
    (tmp_path / "secret.png").write_bytes(png_bytes())
    d = tmp_path / "in"
    d.mkdir()
    p = d / "t.ply"
    p.write_text("ply\nformat ascii 1.0\ncomment TextureFile ../secret.png\nelement vertex 3\n"
                 "property float x\nproperty float y\nproperty float z\nelement face 1\n"
                 "property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    r = run_cli(["inspect", p], cwd=d)
    assert_one_line_error(r, "t.ply", "outside")


def test_usd_warnings_become_plant_warnings(tmp_path):
    """22: USD's own ``Warning:`` lines (an unresolved internal reference here) go into the
    plant's warnings, not onto stderr beside the command's output."""
    p = write_usda(tmp_path / "w.usda", prim_meta="(references = </nothere>)")
    r = run_cli(["inspect", p, "--no-cleanup"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert "Unresolved reference prim path" in r.stdout


def test_good_glb_texture_still_read(tmp_path):
    """The checks do not refuse a well-formed textured GLB (embedded and data: URI images)."""
    for i, kw in enumerate([{"image": png_bytes()},
                            {"image_uri": "data:image/png;base64," + base64.b64encode(png_bytes()).decode()}]):
        plant = load_plant(write_glb(tmp_path / f"ok{i}.glb", **kw))
        assert plant.materials[0].texture is not None and plant.materials[0].texture.shape == (8, 8, 4)
