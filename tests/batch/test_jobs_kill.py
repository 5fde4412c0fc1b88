"""SIGKILL a worker (its whole process group) in the middle of jobs: nothing is lost, nothing
partial is published, and the killed jobs run again once their lease expires."""
from __future__ import annotations

import time
from pathlib import Path

import pytest
from jobs_fixtures import (bake_available, dummy_library, kill_group, plant_library,  # noqa: F401
                           plantbake, redis_server, start_worker, stop_all, tiny_settings,
                           wait_until)

from jobs.batch import output_is_valid
from jobs.queue import open_queue

LEASE = ("--lease", "3", "--heartbeat", "1", "--retry-delay", "0.2")


def _kill_mid_job_and_recover(queue_target: str, out: Path, batch_id: str, tmp_path: Path,
                              min_run_s: float) -> None:
    with open_queue(queue_target) as queue:
        led = queue.ledger
        a = start_worker(queue_target, "--concurrency", "2", *LEASE,
                         log_path=tmp_path / "a.log")
        b = None
        try:
            stage = out / ".plantbake" / "stage"

            def running_a_while():  # every running job has been writing for min_run_s
                now = time.time()
                recs = [r for r in led.jobs(batch_id) if r.state == "running"]
                busy = [r for r in recs if now - r.started_at > min_run_s
                        and any(stage.glob(f"{r.job_id}-t0-*/*"))]
                return recs if recs and len(busy) == len(recs) else None

            victims = wait_until(running_a_while, 120, 0.05, "jobs running on worker A")
            kill_group(a)                                    # SIGKILL, mid-job
            killed_at = time.time()
            for v in victims:
                rec = led.get(v.job_id)
                assert rec.state == "running" and rec.lease_owner == v.lease_owner
                assert not (out / v.name).exists()          # nothing partial published
            assert any(stage.glob(f"{victims[0].job_id}-t0-*/*"))  # the half-done work
            b = start_worker(queue_target, "--concurrency", "2", "--burst", *LEASE,
                             log_path=tmp_path / "b.log")
            assert b.wait(300) == 0, (tmp_path / "b.log").read_text()
        finally:
            stop_all([p for p in (a, b) if p is not None])
        jobs = led.jobs(batch_id)
        assert [r.state for r in jobs] == ["done"] * len(jobs), [(r.name, r.error) for r in jobs]
        victim_ids = {v.job_id for v in victims}
        for rec in jobs:
            assert output_is_valid(Path(rec.output_path)), rec
            if rec.job_id in victim_ids:                   # re-ran after the lease expired
                assert rec.attempts == 2 and rec.token == 1
                assert rec.started_at >= killed_at + 1.5  # lease 3 s, last beat <= 1.2 s before
            else:
                assert rec.attempts == 1
        published = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
        assert published == sorted(r.name for r in jobs)  # no temp folder published
        assert not any((out / ".plantbake" / "stage").iterdir())


@pytest.mark.parametrize("engine", ["sqlite", "redis"])
def test_sigkill_worker_mid_job(engine, tmp_path, request):
    lib, out = dummy_library(tmp_path / "lib", 6), tmp_path / "out"
    target = str(out) if engine == "sqlite" else request.getfixturevalue("redis_server")
    batch_id = plantbake("batch", lib, "-o", out, "--no-work", "--queue", target, "--kind", "sleep",
                         "--set", "seconds=2").stdout.strip()
    _kill_mid_job_and_recover(target, out, batch_id, tmp_path, min_run_s=0.5)


@pytest.mark.slow
def test_sigkill_worker_mid_bake(tmp_path):
    reason = bake_available()
    if reason:
        pytest.skip(reason)
    lib = plant_library(tmp_path / "lib", 4, corrupt=False, size=1500)
    out = tmp_path / "out"
    batch_id = plantbake("batch", lib, "-o", out, "--no-work", "--settings",
                         tiny_settings(tmp_path)).stdout.strip()
    _kill_mid_job_and_recover(str(out), out, batch_id, tmp_path, min_run_s=0.3)


def test_sigterm_releases_the_running_job_at_once(tmp_path):
    """A polite stop (SIGTERM, or Ctrl-C on the supervisor) gives the job back uncharged."""
    import os
    import signal

    lib, out = dummy_library(tmp_path / "lib", 2, nested=False), tmp_path / "out"
    batch_id = plantbake("batch", lib, "-o", out, "--no-work", "--kind", "sleep",
                         "--set", "seconds=30").stdout.strip()
    with open_queue(out) as queue:
        led = queue.ledger
        w = start_worker(out, *LEASE, log_path=tmp_path / "w.log")
        try:
            (running,) = wait_until(lambda: [r for r in led.jobs(batch_id)
                                             if r.state == "running"], 60, 0.05, "a job")
            t0 = time.monotonic()
            os.kill(w.pid, signal.SIGTERM)
            assert w.wait(10) == 0
            assert time.monotonic() - t0 < 5                 # did not sit out the 30 s job
        finally:
            stop_all([w])
        rec = led.get(running.job_id)
        assert (rec.state, rec.attempts, rec.token) == ("queued", 0, 1)
        assert not (out / rec.name).exists()
        assert not any((out / ".plantbake" / "stage").iterdir())
