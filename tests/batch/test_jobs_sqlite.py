"""The embedded (SQLite) queue with real worker processes: two workers, retries, bad input,
poison jobs, pickled messages, idempotent re-runs, --wait, and the 20-plant batch."""
from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
from jobs_fixtures import (bake_available, dummy_library, plant_library, plantbake,
                           start_worker, status_json, stop_all, tiny_settings, wait_until)

from jobs.batch import output_is_valid
from jobs.queue import open_queue

FAST = ("--heartbeat", "0.5", "--lease", "3", "--retry-delay", "0.2")


def _published(outdir: Path) -> list[str]:
    return sorted(p.name for p in outdir.iterdir() if not p.name.startswith("."))


def _assert_outputs_clean(outdir: Path, jobs: list[dict]) -> None:
    """Every done job has a valid output, nothing else is published, no stage leftovers."""
    done = [j for j in jobs if j["state"] == "done"]
    for j in done:
        assert output_is_valid(Path(j["output"])), j
        assert Path(j["output"]).parent == outdir
    assert _published(outdir) == sorted(Path(j["output"]).name for j in done)
    stage = outdir / ".plantbake" / "stage"
    assert not stage.exists() or not any(stage.iterdir()), list(stage.iterdir())


def test_two_worker_processes_and_idempotent_rerun(tmp_path):
    lib, out = dummy_library(tmp_path / "lib", 10), tmp_path / "out"
    first = json.loads(plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep", "--set",
                                 "seconds=0.25", "--json").stdout)
    assert first["jobs"] == 10 and first["queued"] == 10
    plantbake("worker", "--queue", out, "--concurrency", "2", "--burst", *FAST, timeout=90)
    report = status_json(str(out), first["batch_id"])
    (batch,) = report["batches"]
    assert batch["counts"] == {"queued": 0, "running": 0, "done": 10, "failed": 0}
    jobs = batch["jobs"]
    assert all(j["attempts"] == 1 for j in jobs)                 # nothing ran twice
    with open_queue(out) as queue:
        owners = {queue.ledger.get(j["job_id"]).lease_owner for j in jobs}
    assert len(owners) == 2, owners                              # both processes did work
    _assert_outputs_clean(out, jobs)
    # unique names for inputs in different folders
    assert len({j["output"] for j in jobs}) == 10

    again = json.loads(plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep", "--set",
                                 "seconds=0.25", "--json").stdout)
    assert again["up_to_date"] == 10 and again["queued"] == 0    # a re-run recomputes 0
    (lib / "group1" / "plant001.obj").write_text("changed\n")
    third = json.loads(plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep", "--set",
                                 "seconds=0.25", "--json").stdout)
    assert third["up_to_date"] == 9 and third["queued"] == 1
    changed = json.loads(plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep", "--set",
                                   "seconds=0.5", "--json").stdout)
    assert changed["queued"] == 10                               # settings changed: all


def test_retries_bad_input_and_crashing_job_do_not_block_others(tmp_path):
    out = tmp_path / "out"

    def batch(name, n, *opts):
        lib = dummy_library(tmp_path / name, n, nested=False)
        for p in lib.iterdir():
            p.rename(p.with_name(f"{name}_{p.name}"))
        return plantbake("batch", lib, "-o", out, "--no-work", *opts).stdout.strip()

    flaky = batch("flaky", 2, "--kind", "fail", "--set", "mode=transient",
                  "--set", "fail_attempts=1")
    bad = batch("bad", 2, "--kind", "fail", "--set", "mode=input",
                "--set", "message=not a plant file")
    poison = batch("poison", 1, "--kind", "fail", "--set", "mode=crash", "--max-attempts", "2")
    good = batch("good", 3, "--kind", "noop")
    plantbake("worker", "--queue", out, "--burst", *FAST, timeout=90)

    def jobs(b):
        return status_json(str(out), b)["batches"][0]["jobs"]

    assert [(j["state"], j["attempts"]) for j in jobs(flaky)] == [("done", 2)] * 2
    for j in jobs(bad):  # bad input: failed at once with the reason, never retried
        assert (j["state"], j["attempts"]) == ("failed", 1)
        assert "not a plant file" in j["error"] and Path(j["input"]).name in j["error"]
    (p,) = jobs(poison)
    assert p["state"] == "failed" and p["attempts"] == 2
    assert "gave up after 2 attempts" in p["error"] and "SIGSEGV" in p["error"]
    assert [j["state"] for j in jobs(good)] == ["done"] * 3
    _assert_outputs_clean(out, jobs(flaky) + jobs(good))
    # an unchanged bad input is reported again without recomputing
    again = json.loads(plantbake("batch", tmp_path / "bad", "-o", out, "--no-work", "--kind", "fail",
                                 "--set", "mode=input", "--set", "message=not a plant file",
                                 "--json").stdout)
    assert again["failed_unchanged"] == 2 and again["queued"] == 0


def test_poison_job_that_kills_its_worker_ends_failed(tmp_path):
    """--in-process: the job takes the worker down with it, every time. Fresh workers reap the
    expired lease, re-run it, and give up after max attempts; the other jobs complete."""
    out = tmp_path / "out"
    lib = tmp_path / "poison"
    lib.mkdir()
    (lib / "poison.obj").write_text("x")
    poison = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "fail", "--set", "mode=crash",
                       "--max-attempts", "2").stdout.strip()
    good = plantbake("batch", dummy_library(tmp_path / "good", 3), "-o", out, "--no-work",
                     "--kind", "noop").stdout.strip()
    runs = 0
    while status_json(str(out), poison)["batches"][0]["counts"]["failed"] == 0:
        runs += 1
        assert runs <= 5, "poison job never gave up"
        subprocess.run([sys.executable, "-m", "pipeline.cli", "worker", "--queue", str(out),
                        "--burst", "--in-process", "--lease", "1.5", "--heartbeat", "0.5"],
                       capture_output=True, timeout=60)
    (p,) = status_json(str(out), poison)["batches"][0]["jobs"]
    assert p["attempts"] == 2 and "gave up after 2 attempts" in p["error"]
    assert "stopped renewing its lease" in p["error"]
    plantbake("worker", "--queue", out, "--burst", *FAST, timeout=60)
    assert status_json(str(out), good)["batches"][0]["counts"]["done"] == 3


class _Evil:
    """Unpickling this would create a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_worker_refuses_tampered_rows(tmp_path):
    """Someone with write access to the queue file plants rows: a pickle as settings, an
    unknown kind, a path-escaping name, a non-number attempts count. Each is failed with its
    reason (never unpickled, never run), and the real jobs complete."""
    import sqlite3

    lib, out = dummy_library(tmp_path / "lib", 2), tmp_path / "out"
    batch = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "noop").stdout.strip()
    marker = tmp_path / "pickle-was-executed"
    db = sqlite3.connect(out / ".plantbake" / "queue.sqlite")
    (row,) = db.execute("SELECT * FROM plantbake_jobs LIMIT 1").fetchall()
    cols = [c[1] for c in db.execute("PRAGMA table_info(plantbake_jobs)")]
    base = dict(zip(cols, row))
    evil = {"settings": pickle.dumps(_Evil(marker)), "kind": "os.system",
            "name": "../../escape", "attempts": "abc"}
    for i, (field, value) in enumerate(evil.items()):
        fake = {**base, "job_id": f"{batch}.9000{i}", field: value, "not_before": 0}
        db.execute(f"INSERT INTO plantbake_jobs ({', '.join(fake)}) VALUES "
                   f"({', '.join('?' * len(fake))})", list(fake.values()))
    db.commit()
    db.close()
    proc = plantbake("worker", "--queue", out, "--burst", *FAST, timeout=60)
    assert not marker.exists() and not (tmp_path / "escape").exists()
    (b,) = status_json(str(out), batch)["batches"]
    fakes = {j["job_id"][-1]: j for j in b["jobs"] if ".9000" in j["job_id"]}
    assert [fakes[k]["state"] for k in "0123"] == ["failed"] * 4
    assert "settings" in fakes["0"]["error"] and "corrupt ledger row" in fakes["0"]["error"]
    assert "unknown job kind" in fakes["1"]["error"]
    assert "unsafe output name" in fakes["2"]["error"]
    assert "attempts='abc'" in fakes["3"]["error"]
    assert proc.stderr.count("refused (not run)") == 4 and "Traceback" not in proc.stderr
    assert b["counts"]["done"] == 2
    assert _published(out) == sorted(j["name"] for j in b["jobs"] if j["state"] == "done")


def test_batch_wait_shows_progress_and_status_text(tmp_path):
    lib, out = dummy_library(tmp_path / "lib", 4), tmp_path / "out"
    waiter = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "batch", str(lib), "-o",
                               str(out), "--kind", "noop", "--wait"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    worker = None
    try:
        wait_until(lambda: (out / ".plantbake" / "queue.sqlite").exists(), 30, what="queue")
        worker = start_worker(out, "--burst", *FAST)
        stdout, stderr = waiter.communicate(timeout=60)
        assert waiter.returncode == 0, stderr
        batch_id = stdout.strip()
        assert "4/4" in stderr and "4 done" in stderr
        text = plantbake("status", "--queue", out, "--batch", batch_id).stdout
        assert "4 done, 0 failed" in text and text.count(" -> ") == 4
        worker.wait(30)
    finally:
        stop_all([p for p in (waiter, worker) if p is not None])


@pytest.mark.parametrize("per_child", [1, 25])
def test_job_process_reuse(tmp_path, per_child):
    """Jobs run in a forked job process that is reused (warm caches) up to --jobs-per-child."""
    lib, out = dummy_library(tmp_path / "lib", 4), tmp_path / "out"
    plantbake("batch", lib, "-o", out, "--no-work", "--kind", "noop")
    plantbake("worker", "--queue", out, "--burst", "--jobs-per-child", per_child, *FAST)
    pids = {json.loads((p / "plantbake-job.json").read_text())["pid"]
            for p in out.iterdir() if not p.name.startswith(".")}
    assert len(pids) == (4 if per_child == 1 else 1)


def test_cli_errors_are_one_line(tmp_path):
    proc = plantbake("status", "--queue", tmp_path / "nothing", check=False)
    assert proc.returncode == 2 and "no queue" in proc.stderr and "Traceback" not in proc.stderr
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = plantbake("batch", empty, "-o", tmp_path / "out", check=False)
    assert proc.returncode == 2 and "no plant files" in proc.stderr
    (tmp_path / "s.json").write_text("{not json")
    proc = plantbake("batch", empty, "-o", tmp_path / "out", "--settings", tmp_path / "s.json",
                     check=False)
    assert proc.returncode == 2 and "s.json" in proc.stderr


@pytest.mark.slow
def test_twenty_plants_three_corrupt(tmp_path):
    """17 generated plants + 3 corrupt files, real bake, 2 worker processes."""
    reason = bake_available()
    if reason:
        pytest.skip(reason)
    lib = plant_library(tmp_path / "lib", 17, corrupt=True)
    out = tmp_path / "out"
    settings = tiny_settings(tmp_path)
    first = json.loads(plantbake("batch", lib, "-o", out, "--no-work", "--settings", settings,
                                 "--json").stdout)
    assert first["jobs"] == 20 and first["queued"] == 20
    plantbake("worker", "--queue", out, "--concurrency", "2", "--burst", *FAST, timeout=600)
    (batch,) = status_json(str(out), first["batch_id"])["batches"]
    jobs = batch["jobs"]
    assert len(jobs) == 20 and len({j["input"] for j in jobs}) == 20   # none lost or doubled
    assert batch["counts"] == {"queued": 0, "running": 0, "done": 17, "failed": 3}, [
        (j["name"], j["error"]) for j in jobs if j["state"] == "failed"]
    for j in jobs:
        if j["state"] == "failed":   # bad input: one attempt, the file named in the reason
            assert Path(j["input"]).parent.name == "bad"
            assert j["attempts"] == 1 and Path(j["input"]).name in j["error"], j
        else:
            assert j["attempts"] == 1
            assert (Path(j["output"]) / f"{j['name']}.usda").is_file(), j  # named per input
    _assert_outputs_clean(out, jobs)
    again = json.loads(plantbake("batch", lib, "-o", out, "--no-work", "--settings", settings,
                                 "--json").stdout)
    assert (again["up_to_date"], again["failed_unchanged"], again["queued"]) == (17, 3, 0)


def test_bench_queue_smoke(tmp_path):
    out = tmp_path / "bench.json"
    md = tmp_path / "bench.md"
    plantbake("bench", "queue", "--jobs", "5", "--plants", "0", "--no-redis", "--kills", "1",
              "--json-out", out, "--markdown-out", md, timeout=180)
    report = json.loads(out.read_text())
    modes = {(r["engine"], r["mode"]) for r in report["noop"]["rows"]}
    assert modes == {("sqlite", "job-process"), ("sqlite", "in-process")}
    assert all(r["done"] == 5 and r["run_ms_per_job"] > 0 for r in report["noop"]["rows"])
    assert "| sqlite | in-process |" in md.read_text()
    (kill,) = report["kills"]                   # one SIGKILL mid-batch: nothing lost or left
    assert (kill["lost"], kill["published"], kill["orphans"]) == (0, kill["jobs"], 0)
