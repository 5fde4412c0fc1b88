"""``plantbake bench queue``: what the batch queue costs.

1. Queue overhead per job: N no-op jobs through each engine (embedded SQLite, Redis when
   ``redis-server`` is installed) and each run mode (a forked child per job, or in-process),
   against calling the no-op job directly with no queue at all. Submit cost per job too.
2. Plants per hour: a generated library baked directly one after another, and through the
   queue with ``--concurrency`` worker processes.

Prints a table and writes JSON (``--json-out``) and a Markdown report (``--markdown-out``).
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click


def _start_redis(workdir: Path):
    exe = shutil.which("redis-server")
    if exe is None:
        return None, None
    import redis

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([exe, "--bind", "127.0.0.1", "--port", str(port), "--save", "",
                             "--appendonly", "no", "--dir", str(workdir)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"redis://127.0.0.1:{port}/0"
    client = redis.Redis.from_url(url)
    deadline = time.monotonic() + 10
    while True:
        try:
            client.ping()
            return proc, url
        except redis.RedisError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                return None, None
            time.sleep(0.05)


def _noop_library(root: Path, n: int) -> Path:
    root.mkdir(parents=True)
    for i in range(n):
        (root / f"p{i:05d}.obj").write_text(f"v 0 0 {i}\n")
    return root


def _direct_noop(lib: Path, out: Path) -> float:
    """Seconds per job to run the no-op job with no queue (stage, sidecar, publish)."""
    from jobs.batch import plan_batch
    from jobs.worker import _stage_dir, publish, run_kind

    _, records = plan_batch(lib, out, {}, "noop")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for rec in records:
        stage = _stage_dir(rec)
        result = run_kind(rec, stage)
        publish(Path(result.staged), out / rec.name)
        shutil.rmtree(stage, ignore_errors=True)
    return (time.perf_counter() - t0) / len(records)


def _queued_noop(target: str, lib: Path, out: Path, in_process: bool) -> dict:
    from jobs.batch import submit_batch
    from jobs.queue import open_queue
    from jobs.worker import Worker, WorkerConfig

    queue = open_queue(target, create=True)
    try:
        t0 = time.perf_counter()
        batch_id, records = submit_batch(queue, lib, out, {}, "noop")
        submit_s = time.perf_counter() - t0
        worker = Worker(queue, WorkerConfig(lease_s=60, heartbeat_s=5, exit_when_idle=True,
                                            in_process=in_process))
        t0 = time.perf_counter()
        stats = worker.run()
        run_s = time.perf_counter() - t0
        counts = queue.ledger.counts(batch_id)
    finally:
        queue.close()
    n = len(records)
    assert counts["done"] == n, counts
    return {"jobs": n, "submit_ms_per_job": 1e3 * submit_s / n,
            "run_ms_per_job": 1e3 * run_s / n, "done": stats.done}


def _plants_per_hour(tmp: Path, n: int, size: int, settings: dict, concurrency: int) -> dict:
    try:
        from pipeline.examples.generate import write_example
        from pipeline.job import bake_asset
    except ImportError as exc:
        return {"unavailable": str(exc)}
    kinds = ("broadleaf", "conifer", "shrub", "grass")
    lib = tmp / "plants"
    for i in range(n):
        write_example(kinds[i % 4], lib / f"{kinds[i % 4]}_{i:02d}.obj", seed=i, size=size)
    direct_out = tmp / "direct"
    t0 = time.perf_counter()
    try:
        for p in sorted(lib.glob("*.obj")):
            bake_asset(p, direct_out, settings)
    except Exception as exc:  # noqa: BLE001 - report why, the overhead figures still stand
        return {"unavailable": f"bake failed: {type(exc).__name__}: {exc}"}
    direct_s = time.perf_counter() - t0
    out = tmp / "queued"
    cli = [sys.executable, "-m", "pipeline.cli"]
    t0 = time.perf_counter()
    settings_file = tmp / "settings.json"
    settings_file.write_text(json.dumps(settings))
    subprocess.run(cli + ["batch", str(lib), "-o", str(out), "--settings", str(settings_file)],
                   check=True, capture_output=True)
    subprocess.run(cli + ["worker", "--queue", str(out), "--concurrency", str(concurrency),
                          "--burst", "--heartbeat", "2", "--lease", "10"],
                   check=True, capture_output=True)
    queued_s = time.perf_counter() - t0
    from jobs.queue import open_queue

    with open_queue(out) as queue:
        counts = queue.ledger.counts()
    return {"plants": n, "triangles": size, "settings": settings, "concurrency": concurrency,
            "direct_s": direct_s, "queued_s": queued_s, "done": counts["done"],
            "failed": counts["failed"],
            "direct_plants_per_hour": 3600 * n / direct_s,
            "queued_plants_per_hour": 3600 * counts["done"] / queued_s}


_PPH_NOTE = ("A bake already uses every core (PoCL OpenCL, Embree threads), so on a 2-core machine more worker processes mostly compete with each other; a ratio below 1 is the queue's cost (per-job process, JSON messages, ledger writes, starting workers) plus that contention. Throughput grows with machines: each runs `plantbake worker --queue redis://...` against the same library and OUTDIR.")


def _markdown(report: dict) -> str:
    lines = ["# Batch queue benchmark", "",
             f"Run `{report['command']}` on {report['machine']} ({report['date']}; load average "
             f"{report['load_before']:.1f} before, {report['load_after']:.1f} after). The CPU is "
             "shared with other work while this runs: figures are noisy; compare the ratios "
             "within one run.", "",
             "Modes: `job-process` (default) runs each job in a forked job process that the "
             "worker reuses for up to `--jobs-per-child` jobs and replaces when it crashes; "
             "`in-process` (`--in-process`) runs the job inside the worker with a heartbeat "
             "thread (a crash then takes the worker down, and the job comes back only when its "
             "lease expires).", "", "## Queue overhead per job (no-op job)", "",
             "| engine | mode | submit ms/job | run ms/job | vs. direct call |",
             "|---|---|---:|---:|---:|"]
    direct = report["noop"]["direct_ms_per_job"]
    lines.append(f"| (none) | direct call | - | {direct:.2f} | 1.0x |")
    for row in report["noop"]["rows"]:
        lines.append(f"| {row['engine']} | {row['mode']} | {row['submit_ms_per_job']:.2f} | "
                     f"{row['run_ms_per_job']:.2f} | {row['run_ms_per_job'] / direct:.1f}x |")
    lines += ["", "Run ms/job: one worker process taking, claiming, running, publishing and "
              "recording each job (ledger compare-and-set, heartbeat, JSON message). The direct "
              "call does the same staging, sidecar and atomic rename with no queue. Submit "
              "ms/job: `plantbake batch` work per job (discovery, content hash, ledger rows, "
              "one JSON message each).", "",
              "## Plants per hour (generated library)", ""]
    pph = report["plants"]
    if "unavailable" in pph:
        lines.append(f"Not measured: {pph['unavailable']}")
    else:
        lines += ["| run | plants | seconds | plants/hour | ratio |", "|---|---:|---:|---:|---:|",
                  f"| bake_asset in a loop | {pph['plants']} | {pph['direct_s']:.1f} | "
                  f"{pph['direct_plants_per_hour']:.0f} | 1.0x |",
                  f"| queue, {pph['concurrency']} workers | {pph['done']} | "
                  f"{pph['queued_s']:.1f} | {pph['queued_plants_per_hour']:.0f} | "
                  f"{pph['queued_plants_per_hour'] / pph['direct_plants_per_hour']:.2f}x |", "",
                  f"{pph['triangles']}-triangle generated plants, settings "
                  f"`{json.dumps(pph['settings'])}`; the queued time includes `plantbake batch` "
                  "and starting the worker processes.", "", _PPH_NOTE]
    return "\n".join(lines) + "\n"


@click.command("queue")
@click.option("--jobs", "n_jobs", default=200, show_default=True, help="no-op jobs per run")
@click.option("--plants", "n_plants", default=6, show_default=True,
              help="generated plants for plants/hour (0: skip)")
@click.option("--size", default=1500, show_default=True, help="triangles per generated plant")
@click.option("--quality", default="draft", show_default=True)
@click.option("--settings", "settings_file", type=click.Path(exists=True, dir_okay=False),
              default=None, help="job settings JSON for the bakes (overrides --quality)")
@click.option("--concurrency", default=2, show_default=True)
@click.option("--redis/--no-redis", "use_redis", default=True,
              help="also measure Redis (starts a private redis-server if installed)")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
@click.option("--markdown-out", type=click.Path(dir_okay=False), default=None,
              help="write the report as Markdown (e.g. docs/benchmarks-queue.md)")
def cmd(n_jobs, n_plants, size, quality, settings_file, concurrency, use_redis, json_out,
        markdown_out):
    """Queue overhead per no-op job (SQLite vs Redis, fork vs in-process, vs a direct call)
    and plants per hour for a generated library."""
    import logging

    logging.getLogger("plantbake").setLevel(logging.WARNING)
    tmp = Path(tempfile.mkdtemp(prefix="plantbake-bench-queue-"))
    load_before = os.getloadavg()[0]
    redis_proc = None
    try:
        click.echo("no-op overhead ...", err=True)
        direct_ms = 1e3 * _direct_noop(_noop_library(tmp / "lib-direct", n_jobs),
                                       tmp / "out-direct")
        targets = [("sqlite", None)]
        if use_redis:
            redis_proc, url = _start_redis(tmp)
            if url:
                targets.append(("redis", url))
            else:
                click.echo("redis-server not available: Redis skipped", err=True)
        rows = []
        for engine, url in targets:
            for mode in ("job-process", "in-process"):
                tag = f"{engine}-{mode}"
                lib = _noop_library(tmp / f"lib-{tag}", n_jobs)
                out = tmp / f"out-{tag}"
                if url:  # a fresh Redis database per run keeps the runs independent
                    import redis

                    redis.Redis.from_url(url).flushdb()
                row = _queued_noop(url or str(out), lib, out, in_process=(mode == "in-process"))
                rows.append({"engine": engine, "mode": mode, **row})
                click.echo(f"  {tag}: {row['run_ms_per_job']:.2f} ms/job", err=True)
        plants = {"unavailable": "skipped (--plants 0)"}
        if n_plants:
            click.echo("plants per hour ...", err=True)
            settings = ({"quality": quality} if settings_file is None
                        else json.loads(Path(settings_file).read_text()))
            plants = _plants_per_hour(tmp, n_plants, size, settings, concurrency)
    finally:
        if redis_proc is not None:
            redis_proc.terminate()
            redis_proc.wait(10)
        shutil.rmtree(tmp, ignore_errors=True)
    report = {"command": "plantbake bench queue " + " ".join(sys.argv[3:]),
              "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
              "date": time.strftime("%Y-%m-%d"), "load_before": load_before,
              "load_after": os.getloadavg()[0],
              "noop": {"direct_ms_per_job": direct_ms, "rows": rows}, "plants": plants}
    click.echo(f"{'engine':<8} {'mode':<12} {'submit ms/job':>13} {'run ms/job':>10} "
               f"{'vs direct':>9}")
    click.echo(f"{'(none)':<8} {'direct':<12} {'-':>13} {direct_ms:>10.2f} {1.0:>8.1f}x")
    for r in rows:
        click.echo(f"{r['engine']:<8} {r['mode']:<12} {r['submit_ms_per_job']:>13.2f} "
                   f"{r['run_ms_per_job']:>10.2f} {r['run_ms_per_job'] / direct_ms:>8.1f}x")
    if "unavailable" in plants:
        click.echo(f"plants/hour: {plants['unavailable']}")
    else:
        click.echo(f"plants/hour: direct {plants['direct_plants_per_hour']:.0f}, queue with "
                   f"{plants['concurrency']} workers {plants['queued_plants_per_hour']:.0f} "
                   f"({plants['queued_plants_per_hour'] / plants['direct_plants_per_hour']:.2f}x)"
                   f"; {plants['failed']} failed")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=1))
    if markdown_out:
        Path(markdown_out).parent.mkdir(parents=True, exist_ok=True)
        Path(markdown_out).write_text(_markdown(report))
