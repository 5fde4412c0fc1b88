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


def test_redis_worker_rejects_pickled_message(redis_server, tmp_path):
    lib, out = dummy_library(tmp_path / "lib", 2), tmp_path / "out"
    batch_id = plantbake("batch", lib, "-o", out, "--queue", redis_server, "--kind",
                         "noop").stdout.strip()
    marker = tmp_path / "pickle-was-executed"
    with open_queue(redis_server) as queue:
        queue.huey.storage.enqueue(pickle.dumps(_Evil(marker)))
        queue.huey.storage.enqueue(b'{"huey": {"id": "x", "name": "plantbake.job"}, '
                                   b'"payload": {"kind": "os.system"}}')
        assert queue.pending_count() == 4
    proc = plantbake("worker", "--queue", redis_server, "--burst", *FAST, timeout=60)
    assert not marker.exists()
    assert proc.stderr.count("rejected a broker message") == 2
    assert status_json(redis_server, batch_id)["batches"][0]["counts"]["done"] == 2
