"""The foundation commands through the real CLI: doctor, example, inspect (+ --help)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from pipeline.load.dispatch import load_plant

CLI = [shutil.which("plantbake")] if shutil.which("plantbake") else [sys.executable, "-m", "pipeline.cli"]


def run(*args, timeout=300):
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("cmd", ["doctor", "example", "inspect"])
def test_help(cmd):
    r = run(cmd, "--help")
    assert r.returncode == 0 and "Usage" in r.stdout and "--json" in r.stdout


def test_doctor_json():
    r = run("doctor", "--json")
    info = json.loads(r.stdout)
    if info["opencl"]["error"]:  # a machine without OpenCL: exit 1 with a clear line
        assert r.returncode == 1 and "OpenCL" in r.stderr
        return
    assert r.returncode == 0
    dev = info["opencl"]["devices"][0]
    assert dev["name"] and dev["version"].startswith("OpenCL") and dev["compute_units"] >= 1
    assert info["packages"]["numpy"] and info["packages"]["pymeshlab"]
    assert info["egl"]["info"] is None or info["egl"]["info"]["renderer"]


def test_doctor_fails_without_opencl(tmp_path):
    """With PoCL's devices hidden, doctor must exit 1 with a clear last line."""
    import os

    env = dict(os.environ, POCL_DEVICES="none_such")
    r = subprocess.run(CLI + ["doctor"], capture_output=True, text=True, env=env, timeout=300)
    if r.returncode == 0:
        pytest.skip("could not hide the OpenCL device on this machine")
    assert r.returncode == 1
    assert "OpenCL" in r.stderr.strip().splitlines()[-1]
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_example_then_inspect(tmp_path, suffix):
    out = tmp_path / f"tree{suffix}"
    r = run("example", "broadleaf", "-o", str(out), "--seed", "5", "--size", "3000", "--json")
    assert r.returncode == 0, r.stderr
    made = json.loads(r.stdout)
    assert made["triangles"] == load_plant(out).n_faces
    assert abs(made["triangles"] - 3000) < 60 and 6 <= made["height_m"] <= 10.5
    if suffix == ".obj":
        assert {p.suffix for p in tmp_path.iterdir()} == {".obj", ".mtl", ".png"}
    r = run("inspect", str(out), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["triangles"] == made["triangles"]
    roles = {m["name"]: m for m in info["materials"]}
    leaf = roles["leaf"]
    assert leaf["role"] == "leaf" and leaf["alpha_mode"] == "MASK" and leaf["double_sided"]
    assert leaf["texture_size"] == [256, 256] and leaf["alpha_cutoff"] == 0.5
    assert roles["bark"]["role"] == "bark" and roles["bark"]["texture_size"] is None
    assert info["units"]["frame"] == "Y up, metres"
    assert info["bounds_m"]["min"][1] == pytest.approx(0.0, abs=1e-6)
    c = info["cleanup"]
    assert c["area_check"]["ok"] and c["output"]["leaf_cards"] == info["leaf_triangles"] // 2
    assert set(c["operations"]) >= {"merge_duplicate_vertices", "remove_zero_area_faces",
                                    "remove_duplicate_faces", "merge_double_sided_twins",
                                    "repair_non_manifold_edges", "repair_non_manifold_vertices"}
    # the plain-text view says the same things
    r = run("inspect", str(out))
    assert r.returncode == 0 and "MASK" in r.stdout and "cleanup" in r.stdout


def test_example_is_deterministic(tmp_path):
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    assert run("example", "grass", "-o", str(a), "--seed", "2", "--size", "1000").returncode == 0
    assert run("example", "grass", "-o", str(b), "--seed", "2", "--size", "1000").returncode == 0
    assert a.read_bytes() == b.read_bytes()


def test_unknown_kind_is_a_usage_error(tmp_path):
    r = run("example", "cactus", "-o", str(tmp_path / "c.glb"))
    assert r.returncode == 2 and "cactus" in r.stderr and not any(tmp_path.iterdir())
