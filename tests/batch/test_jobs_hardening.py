"""Issue 18, the queue and batch cases (items 3, 4, 9, 10, 11, 12, 13 (in test_jobs_redis),
14 and 25): each builds the bad input, then checks the exit code, the one stderr line naming
the file and the problem, no traceback, nothing left under OUTDIR, and that no file outside
the allowed folders was opened (an audit hook records every path ``open`` resolves)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from jobs_fixtures import (REDIS_PASSWORD, dummy_library, plantbake, redis_server,  # noqa: F401
                           start_worker, status_json, stop_all, wait_until)

from jobs.batch import content_hash, input_files, plan_batch

FAST = ("--heartbeat", "0.5", "--lease", "3", "--retry-delay", "0.2")


def _tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() \
        else []


def _one_error_line(proc, *words) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


_OPENED: list[str] | None = None


def _audit(event, args):
    if _OPENED is not None and event == "open" and isinstance(args[0], (str, bytes, Path)):
        _OPENED.append(os.path.realpath(os.fsdecode(args[0])))


sys.addaudithook(_audit)


def _opened_during(fn):
    global _OPENED
    _OPENED = []
    try:
        fn()
        return list(_OPENED)
    finally:
        _OPENED = None


# ---- item 3: companions outside the input's folder are never opened -------------------------

def test_companions_outside_the_library_are_refused_unread(tmp_path):
    secret = tmp_path / "outside"
    secret.mkdir()
    (secret / "secret.mtl").write_text("newmtl x\nmap_Kd secret.png\n")
    (secret / "secret.png").write_bytes(b"not for you")
    lib = tmp_path / "lib"
    (lib / "a").mkdir(parents=True)
    (lib / "a" / "mtl_escape.obj").write_text(
        "mtllib ../../outside/secret.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (lib / "a" / "abs_escape.obj").write_text(
        f"mtllib {secret / 'secret.mtl'}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (lib / "a" / "tex.mtl").write_text("newmtl m\nmap_Kd -s 1 1 1 ../../outside/secret.png\n")
    (lib / "a" / "tex_escape.obj").write_text("mtllib tex.mtl\nv 0 0 0\nf 1 1 1\n")
    (lib / "b.gltf").write_text('{"asset": {"version": "2.0"}, "images": '
                                '[{"uri": "../outside/secret.png"}], "buffers": '
                                '[{"uri": "%2E%2E/outside/secret.png", "byteLength": 4}]}')
    (lib / "good.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "out"

    opened = _opened_during(lambda: plan_batch(lib, out, {}, "noop"))
    assert not [p for p in opened if p.startswith(str(secret.resolve()))], opened
    _, recs = plan_batch(lib, out, {}, "noop")
    by_name = {Path(r.input_path).name: r for r in recs}
    for name in ("mtl_escape.obj", "abs_escape.obj", "tex_escape.obj", "b.gltf"):
        rec = by_name[name]
        assert rec.state == "failed" and "outside the input file's folder" in rec.error, rec
    assert by_name["good.obj"].state == "queued"

    proc = plantbake("batch", lib, "-o", out, "--kind", "noop", check=False)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    failed = [ln for ln in proc.stderr.splitlines() if ln.strip().startswith("FAILED")]
    assert len(failed) == 4 and all("points outside" in ln for ln in failed)
    assert any("mtl_escape.obj" in ln and "secret.mtl" in ln for ln in failed)
    assert _tree(out).count("good") == 1 and not any("escape" in p for p in _tree(out))


# ---- item 4 and 14: Redis passwords never shown; a malformed URL is one line ----------------

def _run(args, env=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def test_redis_password_in_query_or_environment_is_never_shown(redis_server, tmp_path):
    port = redis_server.rsplit(":", 1)[1].split("/")[0]
    query_url = f"redis://127.0.0.1:{port}/0?password={REDIS_PASSWORD}"
    plain_url = f"redis://127.0.0.1:{port}/0"
    lib, out = dummy_library(tmp_path / "lib", 2), tmp_path / "out"
    shown = []
    sub = _run(["batch", lib, "-o", out, "--queue", query_url, "--kind", "noop"])
    assert sub.returncode == 0, sub.stderr
    shown += [sub.stdout, sub.stderr]
    assert "password=***" in sub.stderr
    w = _run(["worker", "--queue", plain_url, "--burst", *FAST],
             env={"PLANTBAKE_REDIS_PASSWORD": REDIS_PASSWORD})
    assert w.returncode == 0, w.stderr
    st = _run(["status", "--queue", plain_url, "--json"],
              env={"PLANTBAKE_REDIS_PASSWORD": REDIS_PASSWORD})
    assert st.returncode == 0 and '"done": 2' in st.stdout
    shown += [w.stdout, w.stderr, st.stdout, st.stderr]
    st_q = _run(["status", "--queue", query_url])
    shown += [st_q.stdout, st_q.stderr]
    assert "2 done" in st_q.stdout
    wrong = _run(["status", "--queue", plain_url], env={"PLANTBAKE_REDIS_PASSWORD": "nope-x1"})
    _one_error_line(wrong, "cannot reach queue")
    shown += [wrong.stderr]
    for text in shown:
        assert REDIS_PASSWORD not in text and "nope-x1" not in text


@pytest.mark.parametrize("command", ["batch", "status", "worker"])
def test_malformed_queue_url_is_one_line(tmp_path, command):
    url = "redis://:pw-Very-s3cret@127.0.0.1:abc/0"
    lib, out = dummy_library(tmp_path / "lib", 1), tmp_path / "out"
    args = {"batch": ["batch", lib, "-o", out, "--queue", url, "--kind", "noop"],
            "status": ["status", "--queue", url], "worker": ["worker", "--queue", url]}
    proc = _run(args[command])
    line = _one_error_line(proc, "malformed queue URL")
    assert "pw-Very-s3cret" not in proc.stderr + proc.stdout and "***" in line
    assert _tree(out) == []


# ---- item 9: everything an input pulls in is in its hash ------------------------------------

def test_hash_covers_usd_sublayers_references_and_assets(tmp_path):
    """(Texture names with spaces: test_jobs_ledger.py::test_content_hash_covers_...)"""
    usd = tmp_path / "u"
    (usd / "parts").mkdir(parents=True)
    (usd / "root.usda").write_text('#usda 1.0\n(\n    subLayers = [@./parts/sub.usda@]\n)\n'
                                   'def Mesh "m" (\n    references = @./parts/ref.usda@\n)\n{\n'
                                   '    asset inputs:file = @./parts/bark.png@\n}\n')
    (usd / "parts" / "sub.usda").write_text('#usda 1.0\n(\n    subLayers = [@deep.usda@]\n)\n')
    (usd / "parts" / "deep.usda").write_text('#usda 1.0\ndef Xform "d" {}\n')
    (usd / "parts" / "ref.usda").write_text('#usda 1.0\ndef Xform "r" {}\n')
    (usd / "parts" / "bark.png").write_bytes(b"bark-1")
    names = [f.name for f in input_files(usd / "root.usda")]
    assert names == ["root.usda", "bark.png", "deep.usda", "ref.usda", "sub.usda"]
    h1 = content_hash(usd / "root.usda", {}, "bake")
    (usd / "parts" / "deep.usda").write_text('#usda 1.0\ndef Xform "changed" {}\n')
    h2 = content_hash(usd / "root.usda", {}, "bake")
    (usd / "parts" / "bark.png").write_bytes(b"bark-2")
    assert len({h1, h2, content_hash(usd / "root.usda", {}, "bake")}) == 3


# ---- item 10: OUTDIR inside the library -----------------------------------------------------

def test_outdir_inside_the_library_is_not_an_input(tmp_path):
    lib = dummy_library(tmp_path / "lib", 2, nested=False)
    elsewhere = lib / "old-results" / "x"   # an output folder of some other batch
    elsewhere.mkdir(parents=True)
    (elsewhere / "plantbake-job.json").write_text("{}")
    (elsewhere / "x_payload.usdc").write_text("not a plant")
    out = lib / "out"
    counts = []
    for _ in range(3):
        proc = plantbake("batch", lib, "-o", out, "--kind", "noop", "--json")
        counts.append(json.loads(proc.stdout)["jobs"])
    assert counts == [2, 2, 2]


# ---- item 11: a SIGKILLed slot takes its job process along ----------------------------------

def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _descendants(pid: int) -> list[int]:
    todo, seen = [pid], []
    while todo:
        for c in _children(todo.pop()):
            seen.append(c)
            todo.append(c)
    return seen


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize("concurrency", [1, 2])
def test_sigkilled_worker_leaves_no_job_process(tmp_path, concurrency):
    lib, out = dummy_library(tmp_path / "lib", concurrency, nested=False), tmp_path / "out"
    batch = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep",
                      "--set", "seconds=60", "--set", "quiet=true").stdout.strip()
    w = start_worker(out, "-c", concurrency, *FAST, log_path=tmp_path / "w.log")
    try:
        wait_until(lambda: status_json(str(out), batch)["batches"][0]["counts"]["running"]
                   == concurrency, 60, 0.2, "jobs running")
        family = wait_until(lambda: (d := _descendants(w.pid)) and
                            len(d) >= 2 * concurrency - (concurrency == 1) and d,
                            30, 0.1, "slot and job processes")
        assert all(_alive(p) for p in family)
        os.kill(w.pid, signal.SIGKILL)                      # the worker only, not its group
        w.wait(10)
        wait_until(lambda: not any(_alive(p) for p in family), 10, 0.1,
                   "job processes to die with their slot")
    finally:
        stop_all([w])


# ---- item 12: a corrupt queue file ------------------------------------------------------------

@pytest.mark.parametrize("damage", ["garbage", "torn"])
def test_corrupt_queue_file_is_one_line(tmp_path, damage):
    lib, out = dummy_library(tmp_path / "lib", 2, nested=False), tmp_path / "out"
    plantbake("batch", lib, "-o", out, "--no-work", "--kind", "noop")
    db = out / ".plantbake" / "queue.sqlite"
    for extra in ("-wal", "-shm"):
        Path(str(db) + extra).unlink(missing_ok=True)
    if damage == "garbage":
        db.write_bytes(b"\x00garbage, not SQLite\xff" * 300)
    else:  # a real header, then pages of junk
        data = bytearray(db.read_bytes())
        data[100:] = os.urandom(len(data) - 100)
        db.write_bytes(bytes(data))
    before = _tree(out)
    for args in (["status", "--queue", out], ["worker", "--queue", out, "--burst"],
                 ["batch", lib, "-o", out, "--kind", "noop"]):
        proc = plantbake(*args, check=False)
        _one_error_line(proc, "queue.sqlite", "corrupt")
        assert _tree(out) == before, args


# ---- item 25: two inputs, one output name -----------------------------------------------------

def test_clashing_names_are_both_baked_and_named(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    for name in ("a b.obj", "a_b.obj", "Oak.obj", "oak.OBJ"):
        (lib / name).write_text(f"# {name}\nv 0 0 0\n")
    out = tmp_path / "out"
    proc = plantbake("batch", lib, "-o", out, "--kind", "noop")
    notes = [ln for ln in proc.stderr.splitlines() if "map to one output name" in ln]
    assert len(notes) == 2
    assert any("a b.obj" in n and "a_b.obj" in n for n in notes)
    assert any("Oak.obj" in n and "oak.OBJ" in n for n in notes)
    (batch,) = status_json(str(out))["batches"]
    assert batch["counts"]["done"] == 4
    names = [j["name"] for j in batch["jobs"]]
    assert len({n.lower() for n in names}) == 4
    again = plantbake("batch", lib, "-o", out, "--kind", "noop", "--json")
    assert '"up_to_date": 4' in again.stdout                    # names are stable
