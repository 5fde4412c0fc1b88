"""Hostile output conditions of ``plantbake bake`` (issue 18, items 5, 15, 16, 19, 20, 21 and the
relocatable input record): a disk that really fills up (a small tmpfs), output paths the OS
refuses, absurd settings, signals during export, a file where the asset folder goes. Each ends
with exit 2 (or 128 + signal) and one stderr line, never hangs, and leaves nothing under OUTDIR."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from hostile import CLI, ENV, assert_one_line_error, in_small_filesystem, run_cli, tree
from pipeline import signals
from pipeline.examples.generate import write_example
from pipeline.job import bake_asset

FAST = {"quality": "draft", "force": {"samples": 8}, "bake": {"target_texels": 4096, "mip_levels": 2}}


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile_out")
    inp = write_example("grass", d / "g.obj", size=300)
    settings = d / "fast.json"
    settings.write_text(json.dumps(FAST))
    return d, inp, settings


@pytest.fixture(scope="module")
def baked(plant):
    """One normal bake: the reference asset (its size sizes the full-disk cases)."""
    d, inp, settings = plant
    out = d / "ref"
    r = run_cli(["bake", inp, "-o", out, "--settings", settings, "-q"], cwd=d)
    assert r.returncode == 0, r.stderr
    size = sum(p.stat().st_size for p in (out / "g").rglob("*") if p.is_file())
    return out / "g", size


# ------------------------------------------------------------------ 5: a full disk


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.0, 0.5, 0.97])
def test_disk_full_one_line_nothing_left_no_hang(plant, baked, fraction):
    """A tmpfs smaller than the asset (64 KiB, half, 97 %: the first PNG, the EXR atlases, the
    USD layers / manifest fail): "disk full", exit 2, nothing under OUTDIR, within the timeout
    (the OpenEXR writer used to deadlock here)."""
    d, inp, settings = plant
    size = max(65536, int(baked[1] * fraction))
    r = in_small_filesystem(str(size), f'{" ".join(CLI)} bake {inp} -o "$FS/out" --settings {settings} -q 2>"$FS/../err.txt";'
                            f' echo "rc=$?"; find "$FS" -mindepth 1', cwd=d, timeout=180)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split()
    assert lines[0] == "rc=2", (r.stdout, (d / "err.txt").read_text())
    assert lines[1:] == []  # nothing left in the filesystem: no asset, no .tmp-*, no OUTDIR
    err = (d / "err.txt").read_text()
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "disk full" in err and "out" in err, err


# ------------------------------------------------------------------ 15: output paths the OS refuses


@pytest.mark.parametrize("cmd", ["bake", "transfer"])
def test_output_under_a_regular_file(plant, tmp_path, cmd):
    d, inp, settings = plant
    (tmp_path / "afile").write_text("x")
    args = (["bake", inp, "-o", tmp_path / "afile" / "out", "--settings", settings, "-q"] if cmd == "bake" else
            ["transfer", inp, "-o", tmp_path / "afile" / "t.npz", "--samples", "4"])
    r = run_cli(args, cwd=tmp_path)
    assert_one_line_error(r, "afile", "a file stands where a folder is needed")
    assert tree(tmp_path) == ["afile"] and (tmp_path / "afile").read_text() == "x"


def test_output_under_proc(plant):
    d, inp, settings = plant
    r = run_cli(["bake", inp, "-o", "/proc/plantbake-test/out", "--settings", settings, "-q"], cwd=d)
    assert_one_line_error(r, "/proc/plantbake-test", "cannot write output")


def test_output_on_a_read_only_mount(plant):
    d, inp, settings = plant
    r = in_small_filesystem("1m", f'mount -o remount,ro "$FS" && {" ".join(CLI)} bake {inp} -o "$FS/out" '
                            f'--settings {settings} -q; echo "rc=$?"; find "$FS" -mindepth 1', cwd=d)
    assert "rc=2" in r.stdout and r.stdout.split()[1:] == [], r.stdout
    assert "Read-only file system" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_long_legal_input_name(plant, tmp_path):
    """A 250-character file name is legal, but <name>_payload.usdc and the temporary folder would
    not fit in 255 bytes: refused up front, naming the file, nothing written."""
    d, inp, settings = plant
    long_inp = tmp_path / ("p" * 250 + ".obj")
    long_inp.write_text(inp.read_text())
    for f in inp.parent.glob("*.mtl"):
        (tmp_path / f.name).write_text(f.read_text())
    for f in inp.parent.glob("*.png"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    out = tmp_path / "out"
    r = run_cli(["bake", long_inp, "-o", out, "--settings", settings], cwd=tmp_path)
    assert_one_line_error(r, "ppppp", "--name")
    assert not out.exists()


# ------------------------------------------------------------------ 16: settings with wrong types


@pytest.mark.parametrize("settings_json,words", [
    ({"bake": {"mip_levels": 2.5}}, "bake.mip_levels must be an integer"),
    ({"bake": {"supersample": 1.5}}, "bake.supersample must be an integer"),
    ({"load": {"material_overrides": {"leaf": {"reflectance": "green"}}}}, "reflectance"),
    ({"cluster": {"bark": "sometimes"}}, "cluster.bark must be one of"),
    ({"transfer": {"samples": "64"}}, "transfer.samples must be an integer"),
    ({"contact_sheet": "yes"}, "contact_sheet"),
    ({"load": {"material_overrides": {"bark": {"double_sided": "no"}}}}, "double_sided"),
])
def test_settings_validated_before_any_stage(plant, tmp_path, settings_json, words):
    """No -q: had any stage started, its progress line would make a second stderr line."""
    d, inp, _ = plant
    s = tmp_path / "bad.json"
    s.write_text(json.dumps(settings_json))
    out = tmp_path / "out"
    r = run_cli(["bake", inp, "-o", out, "--settings", s], cwd=tmp_path)
    assert_one_line_error(r, "bad.json", words)
    assert not out.exists()


# ------------------------------------------------------------------ 19, 20: signals during export


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_signal_during_export_leaves_nothing(plant, tmp_path, sig):
    """A real signal as soon as the export stage starts: exit 128 + signal, the last stderr line
    says so, no asset and no .tmp-* folder."""
    d, inp, settings = plant
    out = tmp_path / "out"
    p = subprocess.Popen(CLI + ["bake", str(inp), "-o", str(out), "--settings", str(settings)],
                         stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=ENV, cwd=tmp_path)
    seen = []
    for line in p.stderr:
        seen.append(line)
        if "export ..." in line:
            p.send_signal(sig)
            break
    rest = p.stderr.read()
    rc = p.wait(timeout=120)
    assert rc == 128 + sig, (rc, seen, rest)
    assert f"interrupted ({signal.Signals(sig).name})" in rest and "Traceback" not in rest, rest
    assert not out.exists() or tree(out) == [], tree(out)


def test_swallowed_interrupt_still_ends_the_bake(plant, tmp_path):
    """20: a library that catches the KeyboardInterrupt (as USD's plugin loading once did) cannot
    make the bake publish: the signal is remembered and raised again before the next stage."""
    d, inp, _ = plant
    out = tmp_path / "out"
    swallowed = []

    def progress(stage, event, info):
        if stage == "export" and event == "start":
            try:
                os.kill(os.getpid(), signal.SIGINT)  # a real signal, delivered right here
                time.sleep(0.05)
            except KeyboardInterrupt:
                swallowed.append(True)  # ... and swallowed, like a library would

    with signals.installed():
        with pytest.raises(signals.Interrupted) as info:
            bake_asset(inp, out, FAST, progress=progress)
    assert swallowed == [True]
    assert info.value.exit_code == 130
    assert not out.exists() or tree(out) == [], tree(out)


# ------------------------------------------------------------------ 21: a file at OUTDIR/<name>


def test_regular_file_at_asset_path_refused(plant, tmp_path):
    d, inp, settings = plant
    out = tmp_path / "out"
    out.mkdir()
    (out / "g").write_text("not an asset")
    r = run_cli(["bake", inp, "-o", out, "--settings", settings], cwd=tmp_path)
    assert_one_line_error(r, "g", "not an asset folder")
    assert tree(out) == ["g"] and (out / "g").read_text() == "not an asset"


# ------------------------------------------------------------------ relocatable input record


def test_asset_records_the_input_relative_with_its_hash(plant, baked):
    from pxr import Usd

    d, inp, _ = plant
    asset, _ = baked
    manifest = json.loads((asset / "manifest.json").read_text())
    assert manifest["input"]["path"] == "g.obj"
    assert len(manifest["input"]["sha256"]) == 64
    stage = Usd.Stage.Open(str(asset / "g.usda"))  # held: a prim of a freed stage is expired
    info = stage.GetDefaultPrim().GetAssetInfo()["plantbake"]
    assert info["input"] == "g.obj" and info["inputSha256"] == manifest["input"]["sha256"]
    for f in asset.rglob("*"):
        if f.suffix in (".usda", ".json", ".usdc"):
            assert str(d) not in f.read_bytes().decode("latin-1"), f  # no absolute path of this machine


def test_input_label_relative_to_a_library(plant, tmp_path):
    d, inp, _ = plant
    res = bake_asset(inp, tmp_path / "out", FAST, input_label="shrubs/g.obj")
    assert res.manifest["input"]["path"] == "shrubs/g.obj"
