"""``plantbake batch``, ``plantbake worker`` and ``plantbake status``."""
from __future__ import annotations

import json
import logging
import sys
import time

import click

from jobs.payload import KINDS
from jobs.redact import Redactor, RedactingFilter

QUEUE_HELP = ("queue: redis://[:PASSWORD@]HOST:PORT/DB for many machines, or the embedded "
              "SQLite queue: an OUTDIR (its .plantbake/queue.sqlite) or sqlite:///FILE")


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


@click.command("batch")
@click.argument("library_dir", type=click.Path(exists=True, file_okay=False))
@click.option("-o", "--outdir", required=True, type=click.Path(file_okay=False),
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
@click.option("--wait", is_flag=True, help="show progress until the batch has ended")
@click.option("--json", "as_json", is_flag=True, help="print the batch as JSON")
def batch_cmd(library_dir, outdir, queue_url, settings_file, sets, quality, kind, max_attempts,
              wait, as_json):
    """Queue one job per plant file found (recursively) in LIBRARY_DIR; print the batch id.

    Files already converted with the same input, settings and plantbake version are not
    queued again. Start workers with `plantbake worker --queue ...` (any number of machines
    for a Redis queue); `--wait` shows a progress bar and exits 1 if any job failed.
    """
    from jobs.batch import load_settings, submit_batch
    from jobs.queue import open_queue

    redactor = _setup_logging(queue_url)
    settings = load_settings(settings_file)
    settings.update(_parse_sets(sets))
    if quality:
        settings["quality"] = quality
    queue = open_queue(queue_url or outdir, create=True)
    try:
        batch_id, records = submit_batch(queue, library_dir, outdir, settings, kind,
                                         max_attempts)
        cached = sum(r.state == "done" for r in records)
        known_bad = sum(r.state == "failed" for r in records)
        queued = sum(r.state == "queued" for r in records)
        worker_target = queue.display_url if queue.engine == "redis" else outdir
        if as_json:
            click.echo(json.dumps({"batch_id": batch_id, "queue": queue.display_url,
                                   "jobs": len(records), "up_to_date": cached,
                                   "failed_unchanged": known_bad, "queued": queued}))
        else:
            click.echo(batch_id)
        bad_note = f", {known_bad} unchanged bad input(s)" if known_bad else ""
        click.echo(redactor(f"batch {batch_id}: {len(records)} plant(s), {cached} up to date"
                            f"{bad_note}, {queued} queued on {queue.display_url}\n"
                            f"run workers: plantbake worker --queue {worker_target}"),
                   err=True)
        if wait:
            counts = _wait_with_bar(queue, batch_id, len(records))
            _print_summary(queue, batch_id, redactor)
            if counts["failed"]:
                sys.exit(1)
    finally:
        queue.close()


def _wait_with_bar(queue, batch_id: str, total: int) -> dict:
    """A progress bar on a terminal; on a pipe or log file, one line per change."""
    from jobs.queue import wait_for_batch

    if not sys.stderr.isatty():
        last = [None]

        def line(counts):
            ended = counts["done"] + counts["failed"]
            if ended != last[0]:
                last[0] = ended
                click.echo(f"batch {batch_id}: {ended}/{total} ended ({counts['done']} done, "
                           f"{counts['failed']} failed, {counts['running']} running)", err=True)

        return wait_for_batch(queue, batch_id, on_progress=line)
    with click.progressbar(length=total, label=f"batch {batch_id}", file=sys.stderr,
                           show_pos=True, show_eta=True) as bar:
        shown = [0]

        def progress(counts):
            ended = counts["done"] + counts["failed"]
            if ended > shown[0]:
                bar.update(ended - shown[0])
                shown[0] = ended

        return wait_for_batch(queue, batch_id, on_progress=progress)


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
@click.option("--log-level", default="INFO", show_default=True,
              type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"], case_sensitive=False))
def worker_cmd(queue_url, concurrency, exit_when_idle, max_jobs, lease_s, heartbeat_s,
               retry_base_s, job_timeout_s, in_process, jobs_per_child, log_level):
    """Run jobs from a queue: each job is claimed under a lease, renewed by heartbeats, and
    its output published atomically; a killed worker's job runs again once its lease expires."""
    from jobs.worker import WorkerConfig, run_workers

    _setup_logging(queue_url, log_level)
    try:
        config = WorkerConfig(lease_s=lease_s, heartbeat_s=heartbeat_s,
                              retry_base_s=retry_base_s, exit_when_idle=exit_when_idle,
                              max_jobs=max_jobs, in_process=in_process,
                              job_timeout_s=job_timeout_s, jobs_per_child=jobs_per_child)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--lease/--heartbeat") from None
    code = run_workers(queue_url, concurrency, config)
    if code:
        sys.exit(code)


def status_report(queue, batch_id: str | None = None, all_batches: bool = False) -> dict:
    """Plain-JSON status: per batch the counts and every job's state, error and output."""
    redactor = Redactor.for_url(queue.url)
    batches = queue.ledger.batches()
    if batch_id is not None:
        chosen = [b for b in batches if b["batch_id"] == batch_id]
        if not chosen:
            from pipeline.errors import SettingsError

            raise SettingsError(f"no batch {batch_id!r} on {queue.display_url}")
    else:
        chosen = batches if all_batches else batches[-1:]
    now = time.time()
    out = {"queue": queue.display_url, "engine": queue.engine,
           "broker_pending": queue.pending_count(), "batches": []}
    for b in chosen:
        jobs = []
        for rec in queue.ledger.jobs(b["batch_id"]):
            job = {"job_id": rec.job_id, "name": rec.name, "input": rec.input_path,
                   "state": rec.state, "attempts": rec.attempts,
                   "max_attempts": rec.max_attempts, "error": redactor(rec.error),
                   "output": rec.output_path, "cached": bool(rec.cached)}
            if rec.state == "running":
                job["worker"] = rec.lease_owner
                job["lease_left_s"] = round(rec.lease_expires - now, 1)
            if rec.state == "queued" and rec.not_before > now:
                job["retry_in_s"] = round(rec.not_before - now, 1)
            jobs.append(job)
        counts = {s: sum(j["state"] == s for j in jobs) for s in
                  ("queued", "running", "done", "failed")}
        out["batches"].append({**b, "counts": counts, "jobs": jobs})
    return out


@click.command("status")
@click.option("--queue", "queue_url", required=True, help=QUEUE_HELP)
@click.option("--batch", "batch_id", default=None, help="batch id (default: the latest batch)")
@click.option("--all", "all_batches", is_flag=True, help="every batch on the queue")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def status_cmd(queue_url, batch_id, all_batches, as_json):
    """Show queued / running / done / failed jobs, each failure's reason and each output."""
    from jobs.queue import open_queue

    redactor = _setup_logging(queue_url)
    queue = open_queue(queue_url)
    try:
        report = status_report(queue, batch_id, all_batches)
    finally:
        queue.close()
    if as_json:
        click.echo(redactor(json.dumps(report, indent=1)))
        return
    click.echo(f"queue {report['queue']} ({report['engine']}), "
               f"{report['broker_pending']} message(s) waiting")
    if not report["batches"]:
        click.echo("no batches")
    for b in report["batches"]:
        c = b["counts"]
        click.echo(f"batch {b['batch_id']}  {b['total']} jobs: {c['queued']} queued, "
                   f"{c['running']} running, {c['done']} done, {c['failed']} failed")
        for j in b["jobs"]:
            if j["state"] == "done":
                note = " (up to date)" if j["cached"] else ""
                line = f"  done     {j['name']} -> {j['output']}{note}"
            elif j["state"] == "failed":
                line = f"  FAILED   {j['name']}: {j['error']}"
            elif j["state"] == "running":
                line = (f"  running  {j['name']} on {j['worker']} (attempt {j['attempts']}, "
                        f"lease {j['lease_left_s']:+.0f} s)")
            else:
                retry = f", retry in {j['retry_in_s']:.0f} s" if "retry_in_s" in j else ""
                line = f"  queued   {j['name']} (attempts {j['attempts']}{retry})"
            click.echo(redactor(line))
