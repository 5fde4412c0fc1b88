"""`plantbake batch LIB -o OUT` alone converts a library on one machine (local workers on the
embedded queue), with per-plant lines, memory-limited workers, per-worker status and a live
`status --watch`."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from jobs_fixtures import (dummy_library, plantbake, start_worker, status_json, stop_all,
                           tiny_settings, wait_until)

from jobs.batch import output_is_valid
from jobs.queue import open_queue
from jobs.resources import MB_PER_TRIANGLE, default_jobs, estimate_mem_mb

FAST = ("--heartbeat", "0.5", "--lease", "3", "--retry-delay", "0.2")


def _six_plant_library(root: Path) -> Path:
    """4 generated plants (plantbake example, small) + 2 corrupt files."""
    for kind, name in (("grass", "grass.obj"), ("shrub", "shrub.glb"),
                       ("broadleaf", "trees/oak.obj"), ("conifer", "trees/pine.glb")):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        plantbake("example", kind, "-o", root / name, "--size", "600", "--seed", "3")
    (root / "broken").mkdir()
    (root / "broken" / "truncated.glb").write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 7)
    (root / "broken" / "garbage.obj").write_bytes(b"\x89not an obj\xff\xfe" * 40)
    return root


def _asset_stamps(out: Path) -> dict[str, tuple]:
    return {p.name: (p.stat().st_ino, (p / "plantbake-job.json").read_text())
            for p in out.iterdir() if not p.name.startswith(".") and p.name != "report"}


def test_batch_alone_converts_a_library(tmp_path):
    """The must-show case: 6 plants, 2 corrupt; one command; exit 1; 4 assets, 2 failures
    with their reasons; a re-run recomputes nothing and still exits 1."""
    lib = _six_plant_library(tmp_path / "lib")
    out = tmp_path / "out"
    settings = tiny_settings(tmp_path)
    first = plantbake("batch", lib, "-o", out, "--settings", settings, check=False,
                      timeout=300)
    assert first.returncode == 1, first.stderr
    assert "Traceback" not in first.stderr
    assert "converting with" in first.stderr and "core(s)" in first.stderr  # the -j line
    lines = first.stderr.splitlines()
    assert sum(line.strip().startswith("done ") for line in lines) == 4
    failed_lines = [line for line in lines if line.strip().startswith("FAILED")]
    assert len(failed_lines) == 2
    assert any("truncated.glb" in line for line in failed_lines)
    assert any("garbage.obj" in line for line in failed_lines)
    (batch,) = status_json(str(out))["batches"]
    assert batch["counts"] == {"queued": 0, "running": 0, "done": 4, "failed": 2}
    for j in batch["jobs"]:
        if j["state"] == "failed":
            assert Path(j["input"]).parent.name == "broken"
            assert Path(j["input"]).name in j["error"] and j["attempts"] == 1
        else:
            assert output_is_valid(Path(j["output"])), j
            assert (Path(j["output"]) / f"{j['name']}.usda").is_file()
            manifest = json.loads((Path(j["output"]) / "manifest.json").read_text())
            assert manifest["input"]["path"] == Path(j["input"]).relative_to(lib).as_posix()
    published = sorted(p.name for p in out.iterdir() if not p.name.startswith(".") and p.name != "report")
    assert published == sorted(j["name"] for j in batch["jobs"] if j["state"] == "done")
    # the library report is built when the batch ends: one card per asset, both failures
    index = (out / "report" / "report-index.js").read_text()
    assert (out / "report" / "index.html").is_file() and "report:" in first.stderr
    assert all(j["name"] in index for j in batch["jobs"] if j["state"] == "done")
    assert "truncated.glb" in index and "garbage.obj" in index
    stamps = _asset_stamps(out)

    again = plantbake("batch", lib, "-o", out, "--settings", settings, "--json",
                      check=False, timeout=120)
    assert again.returncode == 1
    summary = json.loads(again.stdout)
    assert (summary["up_to_date"], summary["failed_unchanged"], summary["queued"]) == (4, 2, 0)
    assert "converting with" not in again.stderr                   # no worker was needed
    assert _asset_stamps(out) == stamps                            # nothing recomputed
    (batch2,) = status_json(str(out))["batches"]
    assert batch2["counts"]["done"] == 4 and batch2["counts"]["failed"] == 2
    assert all(j["cached"] for j in batch2["jobs"])


def test_memory_limit_and_default_jobs(tmp_path):
    """Workers claim only what fits their memory; the default -j follows cores and memory."""
    one_mb_obj = tmp_path / "big.obj"
    one_mb_obj.write_bytes(b"v 0 0 0\n" * (60 * 500_000 // 8))    # ~500k triangles of OBJ
    assert 1900 < estimate_mem_mb([one_mb_obj]) < 2300              # ~2 GB, as measured
    assert MB_PER_TRIANGLE * 500_000 > 1500
    assert default_jobs([2000] * 8, memory_mb=4500)[0] == min(2, os.cpu_count() or 1)
    assert default_jobs([2000] * 8, memory_mb=2500)[0] == 1
    n, why = default_jobs([100, 100], memory_mb=100_000)
    assert n <= 2 and "core(s)" in why and "largest plant" in why

    lib, out = tmp_path / "lib", tmp_path / "out"
    dummy_library(lib, 3, nested=False)
    batch = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep",
                      "--set", "seconds=0.2", "--set", "mem_mb=1500").stdout.strip()
    small = plantbake("worker", "--queue", out, "--burst", "--memory-gb", "1", *FAST,
                      timeout=60)                                   # fits nothing: leaves
    assert status_json(str(out), batch)["batches"][0]["counts"]["queued"] == 3
    assert "Traceback" not in small.stderr
    plantbake("worker", "--queue", out, "--burst", "--memory-gb", "2", "-c", "2", *FAST,
              timeout=60)
    (b,) = status_json(str(out), batch)["batches"]
    assert b["counts"]["done"] == 3
    with open_queue(out) as queue:
        jobs = queue.ledger.jobs(batch)
    spans = sorted((r.started_at, r.finished_at) for r in jobs)
    # 2 slots but 2 GB for 1.5 GB jobs: they ran one after another, never two at once
    assert all(b0 >= a1 - 0.05 for (_, a1), (b0, _) in zip(spans, spans[1:])), spans
    # a local batch whose plant needs more than --memory-gb: said, left queued, exit 1
    big = plantbake("batch", dummy_library(tmp_path / "big", 1, nested=False), "-o",
                    tmp_path / "out-big", "--kind", "sleep", "--set", "mem_mb=3000",
                    "--memory-gb", "1", check=False, timeout=60)
    assert big.returncode == 1 and "more than --memory-gb 1" in big.stderr, big.stderr
    assert status_json(str(tmp_path / "out-big"))["batches"][0]["counts"]["queued"] == 1


def test_status_shows_workers_progress_eta_and_watch(tmp_path):
    lib, out = dummy_library(tmp_path / "lib", 3, nested=False), tmp_path / "out"
    batch = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep",
                      "--set", "seconds=3").stdout.strip()
    watcher = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "status", "--queue",
                                str(out), "--watch", "--interval", "0.2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    w = start_worker(out, "--burst", *FAST, log_path=tmp_path / "w.log")
    try:
        def a_worker_with_progress():
            workers = status_json(str(out))["workers"]
            busy = [x for x in workers if x["state"] == "running" and x["progress"] > 0.2]
            return busy or None

        (busy,) = wait_until(a_worker_with_progress, 60, 0.2, "a worker past 20 %")
        assert busy["name"].startswith("plant") and busy["stage"] == "sleep"
        # a 3 s job past 20 %: at most ~2.4 s to go, plus heartbeat and polling lag on a busy machine
        assert busy["eta_s"] is not None and 0 < busy["eta_s"] < 6
        assert busy["host"] and busy["pid"]
        text = plantbake("status", "--queue", out).stdout
        assert "workers (1):" in text and "ETA" in text
        stdout, stderr = watcher.communicate(timeout=60)
        assert watcher.returncode == 0, stderr
        assert "3 done, 0 failed" in stdout and "running" in stdout  # saw it live, then end
        assert w.wait(30) == 0
    finally:
        stop_all([watcher, w])
    assert status_json(str(out), batch)["workers"] == []            # deregistered on exit


def test_no_work_only_queues(tmp_path):
    lib, out = dummy_library(tmp_path / "lib", 2, nested=False), tmp_path / "out"
    t0 = time.monotonic()
    proc = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep",
                     "--set", "seconds=5")
    assert time.monotonic() - t0 < 5
    assert "run workers: plantbake worker --queue" in proc.stderr
    assert status_json(str(out))["batches"][0]["counts"]["queued"] == 2


def test_long_job_keeps_its_lease_while_reporting_progress(tmp_path):
    """A job longer than the lease, chatty with progress: heartbeats still go out, so it
    runs once (no expiry, no second attempt)."""
    lib, out = dummy_library(tmp_path / "lib", 1, nested=False), tmp_path / "out"
    batch = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep",
                      "--set", "seconds=3").stdout.strip()
    plantbake("worker", "--queue", out, "--burst", "--lease", "1", "--heartbeat", "0.25",
              timeout=60)
    (j,) = status_json(str(out), batch)["batches"][0]["jobs"]
    assert (j["state"], j["attempts"]) == ("done", 1), j


def test_ctrl_c_on_batch_gives_the_jobs_back(tmp_path):
    """SIGINT to `plantbake batch`: its local workers release their jobs (uncharged), the
    command ends with 130 within seconds, nothing is published."""
    import signal

    lib, out = dummy_library(tmp_path / "lib", 2, nested=False), tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "batch", str(lib), "-o",
                             str(out), "--kind", "sleep", "--set", "seconds=60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: (out / ".plantbake" / "queue.sqlite").exists() and status_json(
            str(out))["batches"][0]["counts"]["running"] == 2, 60, 0.2, "2 running jobs")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
        assert proc.returncode == 130 and time.monotonic() - t0 < 15, stderr
        assert "Traceback" not in stderr
    finally:
        stop_all([proc])
    (b,) = status_json(str(out))["batches"]
    assert [(j["state"], j["attempts"]) for j in b["jobs"]] == [("queued", 0)] * 2
    assert [p for p in out.iterdir() if not p.name.startswith(".")] == []


def test_first_bake_of_a_slot_keeps_its_lease_while_importing(tmp_path):
    """A slot imports the bake modules (seconds on a busy machine) before its first bake: the
    lease must be renewed meanwhile, or another slot reaps the job and it runs twice. Here
    the import is made slow (a module that sleeps 2 s on import, lease 1 s) while a second
    "slot" reaps every 0.1 s. The worker runs in a fresh process: its job child is forked, and
    a fork of this test process (which other tests gave an OpenCL context) would hang in PoCL."""
    import subprocess
    import sys
    import threading

    from jobs.batch import submit_batch
    from jobs.queue import open_queue

    (tmp_path / "slow_bake_import.py").write_text("import time\ntime.sleep(2)\n")
    lib = tmp_path / "lib"
    lib.mkdir()
    plantbake("example", "grass", "-o", lib / "g.obj", "--size", "300")
    out = tmp_path / "out"
    script = (
        "import json, sys\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "import jobs.worker as worker_mod\n"
        "worker_mod.BAKE_MODULES = ('slow_bake_import',)\n"
        "from jobs.queue import open_queue\n"
        "from jobs.worker import Worker, WorkerConfig\n"
        f"with open_queue({str(out)!r}) as q:\n"
        "    stats = Worker(q, WorkerConfig(lease_s=1.0, heartbeat_s=0.2, exit_when_idle=True)).run()\n"
        "print(json.dumps({'lost_lease': stats.lost_lease}))\n")
    with open_queue(out, create=True) as queue:
        submit_batch(queue, lib, out, json.loads(tiny_settings(tmp_path).read_text()))
        reaped, stop = [], threading.Event()

        def reaper():
            with open_queue(out) as other:
                while not stop.wait(0.1):
                    reaped.extend(other.ledger.reap())

        thread = threading.Thread(target=reaper)
        thread.start()
        try:
            proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                                  timeout=300)
        finally:
            stop.set()
            thread.join()
        (rec,) = queue.ledger.jobs()
    assert proc.returncode == 0, proc.stderr[-2000:]
    stats = json.loads(proc.stdout.strip().splitlines()[-1])
    assert reaped == [] and stats["lost_lease"] == 0
    assert (rec.state, rec.attempts) == ("done", 1), rec
