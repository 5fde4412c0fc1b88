"""``plantbake bake``: JSON result, progress on stderr, one-line errors with exit code 2."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipeline.job import STAGES

pytest.importorskip("pipeline.cleanup.meshlab")

FAST = ["--quality", "draft", "--samples", "32"]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    from pipeline.examples.generate import write_example

    folder = tmp_path_factory.mktemp("in")
    settings = folder / "settings.json"
    settings.write_text(json.dumps({"bake": {"target_texels": 65536, "mip_levels": 3}}))
    return write_example("grass", folder / "tuft.obj", seed=2, size=1500), settings


def test_bake_json_and_progress(example, tmp_path):
    obj, settings = example
    r = run("bake", obj, "-o", tmp_path / "out", *FAST, "--settings", settings,
            "--effects", "shadowing", "--json")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result["name"] == "tuft" and result["statistics"]["billboards"] > 0
    assert set(result["stages"]) >= {"load", "transfer", "cluster", "bake", "export"}
    assert f"[1/{len(STAGES)}] load" in r.stderr and "transfer done" in r.stderr
    manifest = json.loads((tmp_path / "out" / "tuft" / "manifest.json").read_text())
    plan = manifest["plan"]
    assert plan["shadowing"] and not plan["translucency"] and not plan["interreflection"]
    assert {"translucency", "interreflection", "samples"} <= set(plan["forced"])
    assert manifest["settings"]["bake"]["mip_levels"] == 3
    assert manifest["validation"] == []


def test_bake_text_output_and_name(example, tmp_path):
    obj, settings = example
    r = run("bake", obj, "-o", tmp_path, *FAST, "--settings", settings, "--name", "my tuft",
            "--billboards", "6", "-q")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].endswith("my_tuft.usda") and "billboards" in r.stdout
    assert "[1/8]" not in r.stderr


@pytest.mark.parametrize("content", [b"", b"v 0 0 0\nf 1 2 3\n", b"\x89PNG\r\n\x1a\n garbage"])
def test_bad_input_one_line_exit_2_no_output(tmp_path, content):
    bad = tmp_path / "bad.obj"
    bad.write_bytes(content)
    out = tmp_path / "out"
    r = run("bake", bad, "-o", out, *FAST, "-q")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("plantbake: error:") and "bad.obj" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("args", [["--samples", "0"], ["--epsilon", "-1"], ["--billboards", "0"],
                                  ["--epsilon", "0.1", "--billboards", "3"], ["--effects", "glow"],
                                  ["--quality", "ultra"], ["--max-angle", "2"], ["--bark", "leaves"]])
def test_absurd_flags_exit_2(example, tmp_path, args):
    obj, _ = example
    r = run("bake", obj, "-o", tmp_path / "out", "-q", *args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_help():
    r = run("bake", "--help")
    assert r.returncode == 0 and "--epsilon" in r.stdout and "--contact-sheet" in r.stdout


def test_contact_sheet_shows_the_atlas_levels(example, tmp_path):
    """--contact-sheet writes the atlas per mip level (one row a level) beside the asset."""
    from PIL import Image

    obj, settings = example
    r = run("bake", obj, "-o", tmp_path / "out", *FAST, "--settings", settings, "--contact-sheet")
    assert r.returncode == 0, r.stderr
    sheet = tmp_path / "out" / "tuft" / "contact_sheet.png"
    img = Image.open(sheet)
    manifest = json.loads((tmp_path / "out" / "tuft" / "manifest.json").read_text())
    # one row per mip level (>= 3 levels of 192-px thumbnails), columns colour, alpha, SH bands
    assert img.height >= 3 * 192 and img.width >= 4 * 192
    assert not manifest["warnings"] or all("contact" not in w for w in manifest["warnings"])


def test_bark_and_angle_flags_reach_the_cloud(tmp_path):
    """--bark and --max-angle steer the cluster stage: all bark on billboards leaves no bark mesh
    (the default keeps the trunk as one), and both land in the manifest's settings."""
    from pipeline.examples.generate import write_example

    obj = write_example("broadleaf", tmp_path / "tree.obj", seed=3, size=4000)
    stats = {}
    for name, args in (("default", []), ("flags", ["--bark", "billboard", "--max-angle", "30"])):
        r = run("bake", obj, "-o", tmp_path / name, *FAST, "--json", "-q", *args)
        assert r.returncode == 0, r.stderr
        stats[name] = json.loads(r.stdout)["statistics"]
    assert stats["default"]["bark_triangles"] > 0 and stats["flags"]["bark_triangles"] == 0
    cluster = json.loads((tmp_path / "flags" / "tree" / "manifest.json").read_text())["settings"]["cluster"]
    assert cluster["bark"] == "billboard" and cluster["max_angle"] == 30.0


def test_bake_takes_the_embree_backend(example, tmp_path):
    """``--backend embree`` reaches the transfer stage and the manifest (the way out where the
    OpenCL driver cannot compile for the CPU: docs/transfer.md); an unknown backend is exit 2."""
    obj, settings = example
    r = run("bake", obj, "-o", tmp_path / "out", *FAST, "--settings", settings, "--backend", "embree",
            "--json", "-q")
    assert r.returncode == 0, r.stderr
    manifest = json.loads((tmp_path / "out" / "tuft" / "manifest.json").read_text())
    assert manifest["settings"]["transfer"]["backend"] == "embree"
    bad = run("bake", obj, "-o", tmp_path / "bad", "--backend", "cuda")
    assert bad.returncode == 2 and "backend" in bad.stderr and not (tmp_path / "bad").exists()


def test_bake_writes_the_relief_where_asked(example, tmp_path):
    """``--relief always`` writes each atlas's relief texture (read back into Atlas.relief),
    ``--relief never`` leaves it out, ``auto`` keeps it by the slab's thickness in texels, and
    the stats say which; an unknown value is exit 2."""
    from pipeline.bake.relief import MIN_SLAB_TEXELS
    from pipeline.export.usd_read import read_asset

    obj, settings = example
    kept = {}
    for mode in ("always", "never", "auto"):
        r = run("bake", obj, "-o", tmp_path / mode, *FAST, "--settings", settings, "--relief", mode, "--json", "-q")
        assert r.returncode == 0, r.stderr
        manifest = json.loads((tmp_path / mode / "tuft" / "manifest.json").read_text())
        assert manifest["settings"]["bake"]["relief"] == mode
        files = sorted(p.name for p in (tmp_path / mode / "tuft" / "textures").iterdir())
        baked = read_asset(tmp_path / mode / "tuft" / "tuft.usda").baked
        kept[mode] = baked.atlases[0].relief is not None
        assert any(f.endswith("_relief.exr") for f in files) is kept[mode], files
        assert baked.stats["relief"] is kept[mode]
        assert json.loads(r.stdout)["statistics"]["relief"] is kept[mode]
        assert manifest["statistics"]["relief_decided_by"] in (("bound", "pass") if mode == "auto" else ("setting",))
        if mode == "always":
            slab = baked.stats["relief_slab_texels"]
    assert kept["always"] and not kept["never"]
    assert kept["auto"] is (slab >= MIN_SLAB_TEXELS)
    bad = run("bake", obj, "-o", tmp_path / "bad", "--relief", "sometimes")
    assert bad.returncode == 2 and not (tmp_path / "bad").exists()


def test_bake_sets_the_sun_table_scale(example, tmp_path):
    """``--sun-table-scale 4`` reaches the manifest and puts the table at the colour's level 2
    (read back from the files); a scale that is not a power of two from 2 to 32 is one line naming
    it, exit 2, and no output folder."""
    from pipeline.export.usd_read import read_asset

    obj, settings = example
    r = run("bake", obj, "-o", tmp_path / "t4", *FAST, "--settings", settings, "--sun-table",
            "--sun-table-scale", "4", "--json", "-q")
    assert r.returncode == 0, r.stderr
    manifest = json.loads((tmp_path / "t4" / "tuft" / "manifest.json").read_text())
    assert manifest["settings"]["bake"]["sun_table_scale"] == 4
    atlas = read_asset(tmp_path / "t4" / "tuft" / "tuft.usda").baked.atlases[0]
    assert atlas.sun_visibility is not None
    assert len(atlas.color) - len(atlas.sun_visibility[0]) == 2
    bad = run("bake", obj, "-o", tmp_path / "bad", *FAST, "--settings", settings, "--sun-table-scale", "3")
    assert bad.returncode == 2 and "sun_table_scale" in bad.stderr and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()
