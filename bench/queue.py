"""``plantbake bench queue``: what the batch queue costs.

1. Queue overhead per job: N no-op jobs through each engine (embedded SQLite, Redis when
   ``redis-server`` is installed) and each run mode (a forked child per job, or in-process),
   against calling the no-op job directly with no queue at all. Submit cost per job too.
2. Plants per hour: a generated library baked directly one after another, and by
   ``plantbake batch LIB -o OUT`` with its default ``-j`` (or ``--concurrency``), and with -j 1.
3. ``--kills N``: workers SIGKILLed N times during a batch (``bench.queue_kills``).

Prints a table and writes JSON (``--json-out``) and a Markdown report (``--markdown-out``).
"""
from __future__ import annotations

import json
import os
import platform
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click

import redis

from bench.queue_kills import kill_run
from jobs.batch import plan_batch, submit_batch
from jobs.kinds import run_kind
from jobs.queue import open_queue
from jobs.worker import Worker, WorkerConfig, stage_dir
from pipeline.examples.generate import write_example
from pipeline.job import bake_asset
from pipeline.publish import publish_dir


def _start_redis(workdir: Path):
    exe = shutil.which("redis-server")
    if exe is None:
        return None, None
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
    _, records = plan_batch(lib, out, {}, "noop")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for rec in records:
        stage = stage_dir(rec)
        result = run_kind(rec, stage)
        publish_dir(Path(result.staged), out / rec.name)
        shutil.rmtree(stage, ignore_errors=True)
    return (time.perf_counter() - t0) / len(records)


def _queued_noop(target: str, lib: Path, out: Path, in_process: bool) -> dict:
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


_J_LINE = re.compile(r"converting with (\d+) local worker")


def _batch_run(lib: Path, out: Path, settings_file: Path, jobs: int | None) -> dict:
    """`plantbake batch LIB -o OUT` (local workers; ``jobs`` None: its default -j)."""
    cli = [sys.executable, "-m", "pipeline.cli", "batch", str(lib), "-o", str(out),
           "--settings", str(settings_file)] + ([] if jobs is None else ["-j", str(jobs)])
    t0 = time.perf_counter()
    proc = subprocess.run(cli, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"batch exited {proc.returncode}: {proc.stderr[-400:]}")
    with open_queue(out) as queue:
        counts = queue.ledger.counts()
    found = _J_LINE.search(proc.stderr)
    return {"jobs": int(found.group(1)) if found else jobs, "seconds": seconds,
            "done": counts["done"], "failed": counts["failed"],
            "plants_per_hour": 3600 * counts["done"] / seconds}


def _plants_per_hour(tmp: Path, n: int, size: int, settings: dict,
                     concurrency: int | None) -> dict:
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
    settings_file = tmp / "settings.json"
    settings_file.write_text(json.dumps(settings))
    runs = [_batch_run(lib, tmp / "queued-default", settings_file, concurrency)]
    if runs[0]["jobs"] != 1:
        runs.append(_batch_run(lib, tmp / "queued-j1", settings_file, 1))
    return {"plants": n, "triangles": size, "settings": settings,
            "concurrency": runs[0]["jobs"], "direct_s": direct_s,
            "queued_s": runs[0]["seconds"], "done": runs[0]["done"],
            "failed": runs[0]["failed"], "direct_plants_per_hour": 3600 * n / direct_s,
            "queued_plants_per_hour": runs[0]["plants_per_hour"], "runs": runs}


_PPH_NOTE = ("A bake already uses every core in its parallel stages (PoCL OpenCL, Embree "
             "threads), so on a 2-core machine two local workers mainly overlap one plant's "
             "serial stages (load, cleanup, cluster, export) with another's parallel ones; "
             "a ratio below 1 is the batch's fixed cost (discovery, hashing, forking workers) "
             "on a handful of small plants plus contention. Throughput grows with machines: "
             "each runs `plantbake worker --queue redis://...` against the same library and "
             "OUTDIR.")


def _markdown(report: dict) -> str:
    lines = ["# Batch queue benchmark", "",
             f"Run `{report['command']}` on {report['machine']} ({report['date']}; load average "
             f"{report['load_before']:.1f} before, {report['load_after']:.1f} after). The CPU is "
             "shared with other work while this runs: figures are noisy; compare the ratios "
             "within one run.", "",
             "The ledger is the queue: a worker claims a job with one atomic statement "
             "(SQLite `UPDATE ... RETURNING`, a Lua script in Redis); no broker. "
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
              "recording each job (atomic claim, heartbeat, compare-and-set). The direct "
              "call does the same staging, sidecar and atomic rename with no queue. Submit "
              "ms/job: `plantbake batch` work per job (discovery, content hash, ledger rows).", "",
              "## Plants per hour (generated library)", ""]
    pph = report["plants"]
    if "unavailable" in pph:
        lines.append(f"Not measured: {pph['unavailable']}")
    else:
        lines += ["| run | plants | seconds | plants/hour | ratio |", "|---|---:|---:|---:|---:|",
                  f"| bake_asset in a loop | {pph['plants']} | {pph['direct_s']:.1f} | "
                  f"{pph['direct_plants_per_hour']:.0f} | 1.0x |"]
        for i, run in enumerate(pph.get("runs", [])):
            label = f"`plantbake batch`, -j {run['jobs']}" + (" (its default)" if i == 0 else "")
            lines.append(f"| {label} | {run['done']} | {run['seconds']:.1f} | "
                         f"{run['plants_per_hour']:.0f} | "
                         f"{run['plants_per_hour'] / pph['direct_plants_per_hour']:.2f}x |")
        lines += ["", f"{pph['triangles']}-triangle generated plants, settings "
                  f"`{json.dumps(pph['settings'])}`; a batch's time is the whole command "
                  "(discovery, hashing, starting the local workers, per-plant lines).", "",
                  _PPH_NOTE]
    if report.get("kills"):
        lines += ["", "## Workers SIGKILLed during a batch", "",
                  "| engine | jobs | SIGKILLs | lost | published | re-runs | orphaned processes "
                  "| stage leftovers |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for k in report["kills"]:
            lines.append(f"| {k['engine']} | {k['jobs']} | {k['kills']} | {k['lost']} | "
                         f"{k['published']} | {k['extra_attempts']} | {k['orphans']} | "
                         f"{k['stage_leftovers']} |")
        lines += ["", "Each SIGKILL hits a `plantbake worker -c 2` supervisor at a random "
                  "moment (0.8-2 s after it started); its slots and job processes die with it "
                  "(`PR_SET_PDEATHSIG`), their jobs come back when the lease (1.5 s) expires. "
                  "Re-runs: attempts beyond one per job."]
    return "\n".join(lines) + "\n"


@click.command("queue")
@click.option("--jobs", "n_jobs", default=200, show_default=True, help="no-op jobs per run")
@click.option("--plants", "n_plants", default=6, show_default=True,
              help="generated plants for plants/hour (0: skip)")
@click.option("--size", default=1500, show_default=True, help="triangles per generated plant")
@click.option("--quality", default="draft", show_default=True)
@click.option("--settings", "settings_file", type=click.Path(exists=True, dir_okay=False),
              default=None, help="job settings JSON for the bakes (overrides --quality)")
@click.option("--concurrency", "-j", "concurrency", default=None, type=int,
              help="local workers for the plants/hour batch (default: batch's own -j)")
@click.option("--redis/--no-redis", "use_redis", default=True,
              help="also measure Redis (starts a private redis-server if installed)")
@click.option("--kills", default=0, show_default=True,
              help="also SIGKILL workers this many times during a batch (per engine) and "
                   "count lost / doubled jobs and orphaned processes")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
@click.option("--markdown-out", type=click.Path(dir_okay=False), default=None,
              help="write the report as Markdown (e.g. docs/benchmarks-queue.md)")
def cmd(n_jobs, n_plants, size, quality, settings_file, concurrency, use_redis, kills,
        json_out, markdown_out):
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
                    redis.Redis.from_url(url).flushdb()
                row = _queued_noop(url or str(out), lib, out, in_process=(mode == "in-process"))
                rows.append({"engine": engine, "mode": mode, **row})
                click.echo(f"  {tag}: {row['run_ms_per_job']:.2f} ms/job", err=True)
        kill_rows = []
        for engine, url in (targets if kills else []):
            click.echo(f"{kills} SIGKILLs on {engine} ...", err=True)
            if url:
                redis.Redis.from_url(url).flushdb()
            kill_rows.append({"engine": engine, **kill_run(tmp / f"kills-{engine}", url,
                                                            kills)})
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
              "noop": {"direct_ms_per_job": direct_ms, "rows": rows}, "plants": plants,
              "kills": kill_rows}
    click.echo(f"{'engine':<8} {'mode':<12} {'submit ms/job':>13} {'run ms/job':>10} "
               f"{'vs direct':>9}")
    click.echo(f"{'(none)':<8} {'direct':<12} {'-':>13} {direct_ms:>10.2f} {1.0:>8.1f}x")
    for r in rows:
        click.echo(f"{r['engine']:<8} {r['mode']:<12} {r['submit_ms_per_job']:>13.2f} "
                   f"{r['run_ms_per_job']:>10.2f} {r['run_ms_per_job'] / direct_ms:>8.1f}x")
    if "unavailable" in plants:
        click.echo(f"plants/hour: {plants['unavailable']}")
    else:
        click.echo(f"plants/hour: direct {plants['direct_plants_per_hour']:.0f}")
        for run in plants["runs"]:
            click.echo(f"  batch -j {run['jobs']}: {run['plants_per_hour']:.0f} "
                       f"({run['plants_per_hour'] / plants['direct_plants_per_hour']:.2f}x); "
                       f"{run['failed']} failed")
    for k in kill_rows:
        click.echo(f"{k['engine']}: {k['kills']} SIGKILLs over {k['jobs']} jobs: {k['lost']} "
                   f"lost, {k['published']} published, {k['extra_attempts']} re-runs, "
                   f"{k['orphans']} orphans, {k['stage_leftovers']} stage leftovers")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=1))
    if markdown_out:
        Path(markdown_out).parent.mkdir(parents=True, exist_ok=True)
        Path(markdown_out).write_text(_markdown(report))
