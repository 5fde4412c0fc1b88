"""``plantbake batch``, ``plantbake worker`` and ``plantbake status``."""
from __future__ import annotations

import json
import logging
import sys

import click

from pipeline.errors import PlantbakeError

from jobs.batch import load_settings, submit_batch
from jobs.report.build import build_report
from jobs.report.cli import progress_printer
from jobs.payload import KINDS
from jobs.progress import follow_batch, status_lines, status_report, watch_status
from jobs.queue import open_queue, queue_errors
from jobs.redact import Redactor, RedactingFilter, redact_url
from jobs.resources import MEMORY_SHARE, available_mb, default_jobs, parse_memory_gb
from jobs.worker import LocalWorkers, WorkerConfig, run_workers

__all__ = ["batch_cmd", "worker_cmd", "status_cmd", "status_report"]

QUEUE_HELP = ("queue: redis://[:PASSWORD@]HOST:PORT/DB for many machines (or the password in "
              "$PLANTBAKE_REDIS_PASSWORD), or the embedded SQLite queue: an OUTDIR (its "
              ".plantbake/queue.sqlite) or sqlite:///FILE")


def _setup_logging(url: str | None, level: str = "INFO") -> Redactor:
    """Log to stderr with the queue password scrubbed from every record."""
    redactor = Redactor.for_url(url)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(process)d %(levelname)s %(message)s",
                                           "%H:%M:%S"))
    handler.addFilter(RedactingFilter(redactor))
    root = logging.getLogger("plantbake")
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    root.propagate = False
    return redactor


def _parse_sets(pairs: tuple[str, ...]) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise click.BadParameter(f"expected KEY=VALUE, got {pair!r}", param_hint="--set")
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def _free_memory_mb(records) -> int:
    """What local workers plan with when --memory-gb is not given: what is free now, never
    less than the largest job needs (that one then runs alone)."""
    return max(int(available_mb() * MEMORY_SHARE), max((r.mem_mb for r in records), default=0))


@click.command("batch")
@click.argument("library_dir", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--output", "--outdir", "outdir", required=True, type=click.Path(file_okay=False),
              help="where the assets go (OUTDIR/<name>/), one folder per input")
@click.option("--queue", "queue_url", default=None,
              help=QUEUE_HELP + "; default: the embedded queue in OUTDIR")
@click.option("--settings", "settings_file", type=click.Path(exists=True, dir_okay=False),
              help="job settings (JSON or TOML) passed to every bake")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="override one setting (VALUE parsed as JSON when possible); repeatable")
@click.option("--quality", default=None, help="shortcut for --set quality=NAME")
@click.option("--kind", type=click.Choice(KINDS), default="bake", show_default=True,
              help="job kind: bake; noop/sleep/fail exist for benchmarks and tests")
@click.option("--max-attempts", default=3, show_default=True, type=int,
              help="attempts before a job that keeps failing transiently ends failed")
@click.option("-j", "--jobs", "n_jobs", type=click.IntRange(1, 256), default=None,
              help="local worker processes (default: what this machine's cores and memory "
                   "allow for these plants; with a Redis queue: none unless given)")
@click.option("--memory-gb", type=float, default=None,
              help="memory the local workers may use together (default: what is free)")
@click.option("--no-work", is_flag=True,
              help="only queue the jobs (farms: workers elsewhere run them)")
@click.option("--wait", is_flag=True,
              help="with workers elsewhere: show progress until the batch has ended")
@click.option("--no-report", is_flag=True,
              help="do not build the HTML library report (OUTDIR/report) when the batch ends")
@click.option("--json", "as_json", is_flag=True, help="print the batch as JSON")
def batch_cmd(library_dir, outdir, queue_url, settings_file, sets, quality, kind, max_attempts,
              n_jobs, memory_gb, no_work, wait, no_report, as_json):
    """Convert every plant file found (recursively) in LIBRARY_DIR into OUTDIR/<name>/.

    On the embedded queue (the default) this runs local workers and exits 0 when every
    plant converted, 1 when any failed. Files already converted with the same input,
    settings and plantbake version are not recomputed. `--no-work` only queues; with a
    Redis queue, workers on any number of machines run `plantbake worker --queue ...`, and
    `--wait` shows progress until the batch has ended (exit 1 if any job failed). When a
    bake batch ends here, the browsable report is built in OUTDIR/report (`--no-report`: not).
    """
    redactor = _setup_logging(queue_url, "WARNING")  # per-plant lines say what happens
    settings = load_settings(settings_file)
    settings.update(_parse_sets(sets))
    if quality:
        settings["quality"] = quality
    try:
        memory_mb = parse_memory_gb(memory_gb)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--memory-gb") from None
    target = queue_url or outdir
    queue = open_queue(target, create=True)
    try:
        with queue_errors(queue.display_url):
            notes: list[str] = []
            batch_id, records = submit_batch(queue, library_dir, outdir, settings, kind,
                                             max_attempts, notes)
            code = _run_batch(queue, target, batch_id, records, notes, redactor, as_json,
                              n_jobs, memory_mb, no_work, wait, outdir)
            if code is not None and kind == "bake" and not no_report:
                _build_report(outdir, queue_url, redactor, quiet=as_json)
    finally:
        queue.close()
    if code:
        sys.exit(code)


def _run_batch(queue, target, batch_id, records, notes, redactor, as_json, n_jobs, memory_mb,
               no_work, wait, outdir) -> int:
    cached = sum(r.state == "done" for r in records)
    known_bad = sum(r.state == "failed" for r in records)
    todo = [r for r in records if r.state == "queued"]
    if as_json:
        click.echo(json.dumps({"batch_id": batch_id, "queue": queue.display_url,
                               "jobs": len(records), "up_to_date": cached,
                               "failed_unchanged": known_bad, "queued": len(todo)}))
    else:
        click.echo(batch_id)
    for note in notes:
        click.echo(redactor(f"plantbake: note: {note}"), err=True)
    bad_note = f", {known_bad} failed (bad input)" if known_bad else ""
    click.echo(redactor(f"batch {batch_id}: {len(records)} plant(s), {cached} up to date"
                        f"{bad_note}, {len(todo)} queued on {queue.display_url}"), err=True)
    local = not no_work and (queue.engine == "sqlite" or n_jobs is not None)
    if not local and not wait:
        worker_target = queue.display_url if queue.engine == "redis" else outdir
        click.echo(redactor(f"run workers: plantbake worker --queue {worker_target}"),
                   err=True)
        return None  # nothing ended here: no report
    workers = None
    if local and todo:
        n, why = default_jobs([r.mem_mb for r in todo], memory_mb)
        if n_jobs is not None:
            n, why = n_jobs, f"-j {n_jobs} (given)"
        budget = memory_mb if memory_mb is not None else _free_memory_mb(todo)
        click.echo(f"converting with {n} local worker(s): {why}", err=True)
        for rec in todo:
            if rec.mem_mb > budget:
                click.echo(f"plantbake: note: {rec.input_path} needs ~{rec.mem_mb / 1024:.1f} "
                           f"GB, more than --memory-gb {budget / 1024:g}: it stays queued for "
                           "a bigger worker", err=True)
        workers = LocalWorkers(target, n, WorkerConfig(exit_when_idle=True,
                                                       memory_mb=budget)).start()
    try:
        counts = follow_batch(queue, batch_id, len(records), redactor,
                              keep_going=(workers.poll if workers else lambda: True))
    finally:
        if workers is not None:
            workers.stop()
            workers.join()
    _print_summary(queue, batch_id, redactor)
    return 1 if counts["failed"] or counts["queued"] or counts["running"] else 0


def _build_report(outdir, queue_url, redactor, quiet: bool) -> None:
    """The library report at the end of a batch; a failure to build it is one warning line and
    never changes the batch's exit code."""
    try:
        info = build_report(outdir, queue_url=queue_url, progress=progress_printer(quiet))
    except PlantbakeError as exc:
        click.echo(redactor(f"plantbake: warning: no report: {exc.line()}"), err=True)
        return
    click.echo(f"report: {info['report']}", err=True)


def _print_summary(queue, batch_id, redactor):
    counts = queue.ledger.counts(batch_id)
    click.echo(redactor(f"batch {batch_id}: " + ", ".join(f"{counts[k]} {k}" for k in counts)),
               err=True)
    for rec in queue.ledger.jobs(batch_id):
        if rec.state == "failed":
            click.echo(redactor(f"  failed {rec.name}: {rec.error}"), err=True)


@click.command("worker")
@click.option("--queue", "queue_url", required=True, help=QUEUE_HELP)
@click.option("--concurrency", "-c", default=1, show_default=True, type=click.IntRange(1, 256),
              help="worker processes on this machine")
@click.option("--burst", "--exit-when-idle", "exit_when_idle", is_flag=True,
              help="exit once no job of any batch is queued or running")
@click.option("--max-jobs", type=click.IntRange(1), default=None,
              help="each process exits after claiming this many jobs")
@click.option("--lease", "lease_s", default=60.0, show_default=True, type=float,
              help="seconds a job stays ours without a heartbeat (then it is re-queued)")
@click.option("--heartbeat", "heartbeat_s", default=10.0, show_default=True, type=float,
              help="seconds between lease renewals")
@click.option("--retry-delay", "retry_base_s", default=2.0, show_default=True, type=float,
              help="first backoff after a transient failure (doubles each attempt)")
@click.option("--job-timeout", "job_timeout_s", default=None, type=float,
              help="kill a job running longer than this (counts as a transient failure)")
@click.option("--in-process", is_flag=True,
              help="run jobs inside the worker process instead of a forked child per job")
@click.option("--jobs-per-child", default=25, show_default=True, type=click.IntRange(1),
              help="jobs one forked job process runs before it is replaced (1: fresh per job)")
@click.option("--memory-gb", type=float, default=None,
              help="memory this machine's worker processes may use together; a job is "
                   "claimed only when its estimate fits (a 500k-triangle plant needs ~2 GB)")
@click.option("--log-level", default="INFO", show_default=True,
              type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"], case_sensitive=False))
def worker_cmd(queue_url, concurrency, exit_when_idle, max_jobs, lease_s, heartbeat_s,
               retry_base_s, job_timeout_s, in_process, jobs_per_child, memory_gb, log_level):
    """Run jobs from a queue: each job is claimed under a lease, renewed by heartbeats, and
    its output published atomically; a killed worker's job runs again once its lease expires."""
    _setup_logging(queue_url, log_level)
    try:
        memory_mb = parse_memory_gb(memory_gb)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--memory-gb") from None
    try:
        config = WorkerConfig(lease_s=lease_s, heartbeat_s=heartbeat_s,
                              retry_base_s=retry_base_s, exit_when_idle=exit_when_idle,
                              max_jobs=max_jobs, in_process=in_process,
                              job_timeout_s=job_timeout_s, jobs_per_child=jobs_per_child,
                              memory_mb=memory_mb)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--lease/--heartbeat") from None
    with queue_errors(redact_url(queue_url)):
        code = run_workers(queue_url, concurrency, config)
    if code:
        sys.exit(code)


@click.command("status")
@click.option("--queue", "queue_url", required=True, help=QUEUE_HELP)
@click.option("--batch", "batch_id", default=None, help="batch id (default: the latest batch)")
@click.option("--all", "all_batches", is_flag=True, help="every batch on the queue")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.option("--watch", "--wait", "watch", is_flag=True,
              help="live view: redraw until the batch has ended (exit 1 if a job failed)")
@click.option("--interval", default=1.0, show_default=True, type=click.FloatRange(0.05),
              help="seconds between redraws with --watch")
def status_cmd(queue_url, batch_id, all_batches, as_json, watch, interval):
    """Show queued / running / done / failed jobs, each failure's reason and each output, and
    what every worker runs (progress, ETA)."""
    redactor = _setup_logging(queue_url)
    queue = open_queue(queue_url)
    try:
        with queue_errors(queue.display_url):
            if watch:
                report = watch_status(queue, batch_id, all_batches, as_json, interval,
                                      redactor)
                if any(b["counts"]["failed"] for b in report["batches"]):
                    sys.exit(1)
                return
            report = status_report(queue, batch_id, all_batches)
    finally:
        queue.close()
    if as_json:
        click.echo(redactor(json.dumps(report, indent=1)))
        return
    for line in status_lines(report):
        click.echo(redactor(line))
