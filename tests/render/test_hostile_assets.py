"""Hostile assets and outputs of ``render`` / ``compare`` / ``forest`` (issue 18, items 2, 15, 17,
26, 27): files an asset names are read only from inside its folder (checked on the paths the
one resolver, ``pipeline.paths.confine``, hands out), a corrupt manifest, an absurd environment
EXR, a non-plantbake or incomplete asset in a forest, output paths the OS refuses -- one stderr
line, exit 2, nothing written."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from hostile import CLI, assert_one_line_error, in_small_filesystem, run_cli, tree, write_usda
from pipeline import paths
from pipeline.errors import InputError
from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.export.usd_read import read_asset
from pipeline.model import EffectPlan
from renderer.sky_sh import write_exr
from renderer.synthetic import bush


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile_assets")
    usda = export_asset(*bush(16, seed=10), EffectPlan(), ExportSettings(name="b"), root / "good" / "b")
    return root, usda


def _copy(asset, name: str) -> Path:
    root, usda = asset
    d = root / name / "b"
    shutil.copytree(usda.parent, d)
    return d / usda.name


def _set_atlas_input(usda: Path, value: str) -> None:
    from pxr import Sdf, Usd, UsdShade

    layer = Sdf.Layer.FindOrOpen(str(usda.with_name("b_payload.usdc")))
    stage = Usd.Stage.Open(layer)
    UsdShade.Material(stage.GetPrimAtPath("/b/Materials/Atlas0")).GetInput("plantbake:shFront").Set(
        Sdf.AssetPath(value))
    layer.Save()


@pytest.mark.parametrize("where", ["relative", "absolute"])
def test_atlas_texture_outside_the_asset_folder_refused(asset, where):
    """2: an atlas path rewritten to leave the folder is refused by read_asset, render and
    compare before anything outside is opened."""
    root, good = asset
    usda = _copy(asset, f"outside_{where}")
    outside = root / f"outside_{where}" / "x"
    outside.mkdir()
    shutil.copy(good.parent / "textures" / "atlas0_sh_front.exr", outside / "atlas.exr")
    _set_atlas_input(usda, "../x/atlas.exr" if where == "relative" else str(outside / "atlas.exr"))
    with paths.recording() as resolved:
        with pytest.raises(InputError, match="outside the asset folder"):
            read_asset(usda)
    assert resolved and all(paths.inside(p, usda.parent) for p in resolved), resolved
    for cmd in (["render", usda, "-o", root / f"r_{where}.png", "--size", "32x32", "-q"],
                ["compare", usda, "--views", "1", "--times", "12:00", "--size", "32x32",
                 "-o", root / f"c_{where}.png", "-q"]):
        r = run_cli(cmd, cwd=root)
        assert_one_line_error(r, "b.usda", "outside the asset folder")
        assert not Path(cmd[3] if cmd[0] == "render" else cmd[-2]).exists()


def test_payload_outside_the_asset_folder_refused(asset, tmp_path):
    root, good = asset
    usda = _copy(asset, "payload_outside")
    shutil.move(str(usda.with_name("b_payload.usdc")), usda.parent.parent / "b_payload.usdc")
    text = usda.read_text().replace("@./b_payload.usdc@", "@../b_payload.usdc@")
    assert "../b_payload.usdc" in text
    usda.write_text(text)
    r = run_cli(["render", usda, "-o", tmp_path / "r.png", "--size", "32x32", "-q"], cwd=tmp_path)
    assert_one_line_error(r, "b.usda", "outside")
    assert tree(tmp_path) == []


def test_every_resolved_file_of_a_good_asset_is_inside_it(asset):
    root, good = asset
    with paths.recording() as resolved:
        read_asset(good)
    assert resolved and all(paths.inside(p, good.parent) for p in resolved)


@pytest.mark.parametrize("content", [b"{not json", b"[1, 2]", b"\xff\xfe\x00garbage"])
def test_corrupt_manifest_one_line(asset, tmp_path, content):
    """17: render and compare name the manifest and say it is corrupt."""
    usda = _copy(asset, f"manifest_{abs(hash(content))}")
    (usda.parent / "manifest.json").write_bytes(content)
    for cmd in (["render", usda, "-o", tmp_path / "r.png", "--size", "32x32", "-q"],
                ["compare", usda, "--views", "1", "--times", "12:00", "--size", "32x32",
                 "-o", tmp_path / "c.png", "-q"]):
        r = run_cli(cmd, cwd=tmp_path)
        assert_one_line_error(r, "manifest.json", "corrupt manifest.json")
    assert tree(tmp_path) == []


def test_environment_with_float32_overflow_values_refused(asset, tmp_path):
    """27: an environment EXR with 3e38 texels (float32 overflows on the first product) is
    refused with the value and the limit, no RuntimeWarning, no image."""
    root, good = asset
    env = np.ones((32, 64, 3), np.float32)
    env[3, 4] = 3e38
    write_exr(tmp_path / "sky.exr", env)
    r = run_cli(["render", good, "-o", tmp_path / "r.png", "--environment", tmp_path / "sky.exr",
                 "--size", "32x32", "-q"], cwd=tmp_path)
    assert_one_line_error(r, "sky.exr", "radiance up to 3e+38")
    assert tree(tmp_path) == ["sky.exr"]


def test_render_second_output_failing_leaves_no_first_output(asset, tmp_path):
    """15: ``render -o ok.png --linear badpath/x.exr`` (badpath a regular file): one line, and
    no ok.png (outputs are staged and renamed together, folders made before rendering)."""
    root, good = asset
    (tmp_path / "badpath").write_text("a file")
    r = run_cli(["render", good, "-o", tmp_path / "ok.png", "--linear", tmp_path / "badpath" / "x.exr",
                 "--size", "32x32", "-q"], cwd=tmp_path)
    assert_one_line_error(r, "badpath", "a file stands where a folder is needed")
    assert tree(tmp_path) == ["badpath"]
    r = run_cli(["render", good, "-o", tmp_path / "ok.png", "--linear", tmp_path / "lin" / "x.exr",
                 "--size", "32x32", "-q"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert tree(tmp_path) == ["badpath", "lin", "lin/x.exr", "ok.png"]  # no staged leftovers


def test_render_output_under_proc(asset, tmp_path):
    root, good = asset
    r = run_cli(["render", good, "-o", "/proc/plantbake-test/r.png", "--size", "32x32", "-q"], cwd=tmp_path)
    assert_one_line_error(r, "/proc/plantbake-test", "cannot write output")


def test_forest_refuses_a_non_plantbake_usd(asset, tmp_path):
    """26: a USD without the plantbake assetInfo is not an asset."""
    other = write_usda(tmp_path / "other.usda")
    r = run_cli(["forest", other, "-o", tmp_path / "f.usda", "--count", "3"], cwd=tmp_path)
    assert_one_line_error(r, "other.usda", "not a plantbake asset")
    assert tree(tmp_path) == ["other.usda"]


def test_forest_refuses_an_asset_missing_a_texture(asset, tmp_path):
    usda = _copy(asset, "missing_texture")
    (usda.parent / "textures" / "atlas0_sh_front.exr").unlink()
    r = run_cli(["forest", usda, "-o", tmp_path / "f.usda", "--count", "3"], cwd=tmp_path)
    assert_one_line_error(r, "b.usda", "atlas0_sh_front.exr")
    assert "missing" in r.stderr
    assert tree(tmp_path) == []
    r = run_cli(["forest", asset[1], "-o", tmp_path / "f.usda", "--count", "3"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr


def test_render_to_a_full_disk_one_line_nothing_left(asset, tmp_path):
    """5 / 15 for render: a 16 KiB tmpfs cannot hold the PNG and the linear EXR: "disk full",
    exit 2, no file (staged ones removed), no hang in the EXR writer."""
    root, good = asset
    r = in_small_filesystem("16k", f'{" ".join(CLI)} render {good} -o "$FS/r.png" --linear "$FS/x.exr" '
                            f'--size 256x256 -q 2>"$FS/../err.txt"; echo "rc=$?"; find "$FS" -mindepth 1',
                            cwd=tmp_path, timeout=180)
    err = (tmp_path / "err.txt").read_text()
    assert r.stdout.split() == ["rc=2"], (r.stdout, r.stderr, err)
    assert len(err.strip().splitlines()) == 1 and "disk full" in err and "Traceback" not in err, err
