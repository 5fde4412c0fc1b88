"""The benches' plant resolution (bench/library.py): no bench needs a plant library to run."""
from __future__ import annotations

import json
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from bench import library
from bench.cli import bench_group as bench
from pipeline.load.dispatch import load_plant


def test_generated_plant_is_written_once_and_loads(tmp_path):
    p = library.generated_plant("generated:grass:2000", cache=tmp_path)
    assert p.exists() and p.suffix == ".glb"
    mtime = p.stat().st_mtime_ns
    assert library.generated_plant("generated:grass:2000", cache=tmp_path) == p
    assert p.stat().st_mtime_ns == mtime                      # cached, not rewritten
    assert load_plant(p).n_faces > 0


def test_names_resolve_in_the_library_and_missing_ones_are_reported(tmp_path, capsys):
    lib = tmp_path / "lib"
    lib.mkdir()
    real = library.generated_plant("generated:grass:2000", cache=tmp_path)
    (lib / "a.glb").write_bytes(real.read_bytes())
    got = library.plant_paths("a.glb,nope.obj", lib)
    assert got == [("a.glb", lib / "a.glb")]
    assert "skip nope.obj: not found in" in capsys.readouterr().err
    assert library.plant_paths("a.glb", None) == []             # no library: names mean nothing
    assert library.library_plants(lib) == [lib / "a.glb"]
    assert library.library_plants(None) == []


def test_defaults_follow_the_library():
    assert library.default_plants(None, "x.obj", "generated:grass") == "generated:grass"
    assert library.default_plants(object(), "x.obj", "generated:grass") == "x.obj"


def test_bad_specs_are_usage_errors(tmp_path):
    with pytest.raises(click.UsageError, match="unknown generated kind"):
        library.generated_plant("generated:cactus", cache=tmp_path)
    with pytest.raises(click.UsageError, match="plant library folder not found"):
        library.library_dir(str(tmp_path / "missing"))


def test_a_missing_library_is_one_line_exit_2(tmp_path):
    res = CliRunner().invoke(bench, ["cluster", "--library", str(tmp_path / "missing"), "--sizes", ""])
    assert res.exit_code == 2
    assert "plant library folder not found" in res.output


def test_bench_bake_against_another_checkout_compares_stage_by_stage(tmp_path):
    """`bench bake --against DIR`: the same plant baked by both trees (here the same tree twice),
    per-stage seconds side by side; the assets agree where the code does."""
    repo = Path(__file__).resolve().parents[2]
    out = tmp_path / "cmp.json"
    res = CliRunner().invoke(bench, ["bake", "--generated-size", "600", "--generated-kind", "grass",
                                     "--quality", "draft", "--against", str(repo), "--repeats", "1",
                                     "--doc", "", "--json-out", str(out)])
    assert res.exit_code == 0, res.output
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 1
    r = rows[0]
    assert r["billboards"]["this"] == r["billboards"]["against"] > 0
    # (the manifests differ in their timings by a few bytes)
    assert abs(r["asset_bytes"]["this"] - r["asset_bytes"]["against"]) < 1e-3 * r["asset_bytes"]["this"]
    assert r["stages"]["total"]["this_s"] > 0 and r["stages"]["total"]["ratio"] > 0
    # the whole process: its wall time covers the stages, and it used some CPU
    for side in ("this_s", "against_s"):
        assert r["stages"]["process wall"][side] >= r["stages"]["total"][side]
        assert r["stages"]["process cpu"][side] > 0
        assert r["stages"]["transfer"][side.replace("_s", "_cpu_s")] > 0  # per-stage CPU (both trees: this one)
    assert "| transfer |" in res.output
