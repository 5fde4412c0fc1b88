"""The Redis queue with a real redis-server (password protected) and two worker processes:
same code path as SQLite, JSON-only messages, and the password never shown."""
from __future__ import annotations

import json
import pickle
from pathlib import Path

from jobs_fixtures import (REDIS_PASSWORD, dummy_library, plantbake, redis_server,  # noqa: F401
                           start_worker, status_json, stop_all)

from jobs.batch import output_is_valid
from jobs.queue import open_queue

FAST = ("--heartbeat", "0.5", "--lease", "3", "--retry-delay", "0.2")


def test_redis_queue_two_workers_and_no_password_anywhere(redis_server, tmp_path):
    url = redis_server
    lib, out = dummy_library(tmp_path / "lib", 8), tmp_path / "out"
    sub = plantbake("batch", lib, "-o", out, "--queue", url, "--kind", "sleep",
                    "--set", "seconds=0.3")
    batch_id = sub.stdout.strip()
    assert not (out / ".plantbake" / "queue.sqlite").exists()   # no embedded queue used
    logs = [tmp_path / "w1.log", tmp_path / "w2.log"]
    workers = [start_worker(url, "--burst", *FAST, log_path=p) for p in logs]
    try:
        for w in workers:
            assert w.wait(90) == 0
    finally:
        stop_all(workers)
    report = status_json(url, batch_id)
    (batch,) = report["batches"]
    assert batch["counts"] == {"queued": 0, "running": 0, "done": 8, "failed": 0}
    assert report["engine"] == "redis" and report["queue"].startswith("redis://:***@")
    assert all(j["attempts"] == 1 and output_is_valid(Path(j["output"])) for j in batch["jobs"])
    with open_queue(url) as queue:
        owners = {queue.ledger.get(j["job_id"]).lease_owner for j in batch["jobs"]}
        assert queue.ledger.workers() == []                        # both deregistered
    assert len(owners) == 2, owners                                 # both workers took jobs
    text = plantbake("status", "--queue", url).stdout
    assert "8 done" in text
    again = json.loads(plantbake("batch", lib, "-o", out, "--queue", url, "--kind", "sleep",
                                 "--set", "seconds=0.3", "--json").stdout)
    assert again["up_to_date"] == 8 and again["queued"] == 0
    wrong = plantbake("status", "--queue", url.replace(REDIS_PASSWORD, "wrong-pw-123"),
                      check=False)
    assert wrong.returncode == 2 and "Traceback" not in wrong.stderr
    worker_logs = "".join(p.read_text() for p in logs)
    assert "redis://:***@127.0.0.1" in worker_logs                  # the URL is logged...
    for shown in (sub.stdout, sub.stderr, text, json.dumps(report), worker_logs,
                  again["queue"], wrong.stderr):
        assert REDIS_PASSWORD not in shown                          # ...never its password
    assert "wrong-pw-123" not in wrong.stderr


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_redis_malformed_rows_fail_alone(redis_server, tmp_path):
    """A tampered Redis row (attempts 'abc', pickled settings, an unknown kind) neither
    crashes `status` nor stops the workers: each fails with its reason, the rest run."""
    import redis

    lib, out = dummy_library(tmp_path / "lib", 3), tmp_path / "out"
    batch_id = plantbake("batch", lib, "-o", out, "--queue", redis_server, "--kind",
                         "noop").stdout.strip()
    marker = tmp_path / "pickle-was-executed"
    r = redis.Redis.from_url(redis_server)
    ids = [m.decode() for m in r.lrange(f"plantbake:batch:{batch_id}:jobs", 0, -1)]
    r.hset(f"plantbake:job:{ids[0]}", "attempts", "abc")
    r.hset(f"plantbake:job:{ids[1]}", "settings", pickle.dumps(_Evil(marker)))
    status = plantbake("status", "--queue", redis_server, "--json")
    jobs = {j["job_id"]: j for j in json.loads(status.stdout)["batches"][0]["jobs"]}
    assert "attempts='abc'" in jobs[ids[0]]["problem"]              # shown, no traceback
    proc = plantbake("worker", "--queue", redis_server, "--burst", *FAST, timeout=60)
    assert not marker.exists() and "Traceback" not in proc.stderr
    assert "queue unavailable" not in proc.stderr
    jobs = {j["job_id"]: j for j in status_json(redis_server, batch_id)["batches"][0]["jobs"]}
    assert jobs[ids[0]]["state"] == "failed" and "attempts=abc" in jobs[ids[0]]["error"]
    assert jobs[ids[1]]["state"] == "failed" and "settings=" in jobs[ids[1]]["error"]
    assert jobs[ids[2]]["state"] == "done"


def test_redis_batch_with_jobs_converts_here(redis_server, tmp_path):
    """With a Redis queue, `batch` only queues unless -j is given; with -j it also runs local
    workers and ends 0 when all converted."""
    lib, out = dummy_library(tmp_path / "lib", 3), tmp_path / "out"
    queued = plantbake("batch", lib, "-o", out, "--queue", redis_server, "--kind", "noop")
    assert "run workers: plantbake worker --queue redis://:***@" in queued.stderr
    assert status_json(redis_server)["batches"][0]["counts"]["queued"] == 3
    lib2 = dummy_library(tmp_path / "lib2", 3)
    here = plantbake("batch", lib2, "-o", tmp_path / "out2", "--queue", redis_server,
                     "--kind", "noop", "-j", "2")
    assert "converting with 2 local worker(s)" in here.stderr
    assert status_json(redis_server)["batches"][-1]["counts"]["done"] == 3
