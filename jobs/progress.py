"""What a batch is doing: the status report (per job, per worker, ETAs), the live view of
``status --watch``, and the progress display of ``batch`` (one bar, one line per plant).

ETA of a running job: from its progress fraction (``elapsed * (1 - p) / p`` once p >= 5 %),
else from the mean time of the jobs of its batch that already finished. A worker's ETA is its
job's. A batch's: the remaining jobs at the rate jobs have been finishing.
"""
from __future__ import annotations

import json
import sys
import time

import click

from jobs.ledger import JobRecord
from jobs.redact import Redactor
from pipeline.errors import SettingsError

#: below this progress fraction the job's own extrapolation is too noisy: use the batch mean
ETA_MIN_PROGRESS = 0.05
#: a worker not seen for this many seconds is shown as lost (killed, or its host is down)
WORKER_LOST_S = 120.0
STATE_KEYS = ("queued", "running", "done", "failed")


def _mean_seconds(jobs: list[JobRecord]) -> float | None:
    spans = [r.finished_at - r.started_at for r in jobs
             if r.state == "done" and not r.cached and r.started_at and r.finished_at]
    return sum(spans) / len(spans) if spans else None


def job_eta(rec: JobRecord, now: float, mean_s: float | None) -> float | None:
    """Seconds until ``rec`` (running) should end; None when nothing to go by."""
    elapsed = max(0.0, now - rec.started_at)
    if rec.progress >= ETA_MIN_PROGRESS:
        return round(elapsed * (1 - rec.progress) / rec.progress, 1)
    if mean_s is not None:
        return round(max(0.0, mean_s - elapsed), 1)
    return None


def _job_entry(rec: JobRecord, now: float, mean_s, redactor) -> dict:
    job = {"job_id": rec.job_id, "name": rec.name, "input": rec.input_path,
           "state": rec.state, "attempts": rec.attempts, "max_attempts": rec.max_attempts,
           "error": redactor(rec.error), "output": rec.output_path, "cached": bool(rec.cached),
           "mem_mb": rec.mem_mb}
    if rec.problem:
        job["problem"] = rec.problem
    if rec.state in ("done", "failed") and rec.started_at and rec.finished_at:
        job["seconds"] = round(max(0.0, rec.finished_at - rec.started_at), 2)
    if rec.state == "running":
        job["worker"] = rec.lease_owner
        job["lease_left_s"] = round(rec.lease_expires - now, 1)
        job["running_s"] = round(now - rec.started_at, 1)
        job["progress"] = rec.progress
        job["stage"] = rec.stage
        job["eta_s"] = job_eta(rec, now, mean_s)
    if rec.state == "queued" and rec.not_before > now:
        job["retry_in_s"] = round(rec.not_before - now, 1)
    return job


def _worker_entries(queue, running: dict[str, dict], now: float) -> list[dict]:
    out = []
    for w in queue.ledger.workers():
        seen = now - float(w.get("seen_at") or 0)
        entry = {"worker": w["worker"], "host": w.get("host", ""), "pid": w.get("pid"),
                 "memory_mb": w.get("memory_mb"), "seen_s": round(seen, 1),
                 "state": "lost" if seen > WORKER_LOST_S else (
                     "running" if w.get("job_id") else "idle")}
        job = running.get(w.get("job_id") or "")
        if job is not None and job.get("worker") == w["worker"]:
            entry.update({k: job[k] for k in ("job_id", "name", "running_s", "progress",
                                              "stage", "eta_s")})
            entry["batch_id"] = w.get("batch_id", "")
        elif entry["state"] == "running":
            entry["state"] = "idle"  # between jobs
        out.append(entry)
    return out


def status_report(queue, batch_id: str | None = None, all_batches: bool = False) -> dict:
    """Plain-JSON status: per batch the counts and every job's state, error, output and (when
    running) progress and ETA; per worker what it runs."""
    redactor = Redactor.for_url(queue.url)
    batches = queue.ledger.batches()
    if batch_id is not None:
        chosen = [b for b in batches if b["batch_id"] == batch_id]
        if not chosen:
            raise SettingsError(f"no batch {batch_id!r} on {queue.display_url}")
    else:
        chosen = batches if all_batches else batches[-1:]
    now = time.time()
    out = {"queue": queue.display_url, "engine": queue.engine,
           "broker_pending": queue.pending_count(), "batches": []}
    running: dict[str, dict] = {}
    for b in chosen:
        recs = queue.ledger.jobs(b["batch_id"])
        mean_s = _mean_seconds(recs)
        jobs = [_job_entry(r, now, mean_s, redactor) for r in recs]
        running.update({j["job_id"]: j for j in jobs if j["state"] == "running"})
        counts = {s: sum(j["state"] == s for j in jobs) for s in STATE_KEYS}
        entry = {**b, "counts": counts, "jobs": jobs}
        left = counts["queued"] + counts["running"]
        finished = [r for r in recs if r.state in ("done", "failed") and not r.cached]
        if left and finished:
            first = min(r.started_at for r in finished if r.started_at) if any(
                r.started_at for r in finished) else now
            rate = len(finished) / max(1e-6, now - first)
            entry["eta_s"] = round(left / rate, 1)
        out["batches"].append(entry)
    out["workers"] = _worker_entries(queue, running, now)
    return out


def _fmt_s(seconds) -> str:
    if seconds is None:
        return "?"
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds} s"


def status_lines(report: dict) -> list[str]:
    """The text form of ``status_report``."""
    lines = [f"queue {report['queue']} ({report['engine']}), "
             f"{report['broker_pending']} job(s) waiting to be claimed"]
    if not report["batches"]:
        lines.append("no batches")
    for b in report["batches"]:
        c = b["counts"]
        eta = f", ETA {_fmt_s(b['eta_s'])}" if "eta_s" in b else ""
        lines.append(f"batch {b['batch_id']}  {b['total']} jobs: {c['queued']} queued, "
                     f"{c['running']} running, {c['done']} done, {c['failed']} failed{eta}")
        for j in b["jobs"]:
            if j["state"] == "done":
                note = " (up to date)" if j["cached"] else ""
                lines.append(f"  done     {j['name']} -> {j['output']}{note}")
            elif j["state"] == "failed":
                lines.append(f"  FAILED   {j['name']}: {j['error']}")
            elif j["state"] == "running":
                lines.append(f"  running  {j['name']} on {j['worker']} (attempt "
                             f"{j['attempts']}, {j['progress']:.0%} {j['stage']}, "
                             f"{_fmt_s(j['running_s'])}, ETA {_fmt_s(j['eta_s'])}, "
                             f"lease {j['lease_left_s']:+.0f} s)")
            else:
                retry = f", retry in {j['retry_in_s']:.0f} s" if "retry_in_s" in j else ""
                lines.append(f"  queued   {j['name']} (attempts {j['attempts']}{retry})")
    if report.get("workers"):
        lines.append(f"workers ({len(report['workers'])}):")
    for w in report.get("workers", []):
        mem = f", {w['memory_mb'] / 1024:.1f} GB" if w.get("memory_mb") else ""
        if w["state"] == "running":
            lines.append(f"  {w['worker']}{mem}: {w['name']} {w['progress']:.0%} "
                         f"{w['stage']}, {_fmt_s(w['running_s'])}, ETA {_fmt_s(w['eta_s'])}")
        else:
            lines.append(f"  {w['worker']}{mem}: {w['state']} (seen {_fmt_s(w['seen_s'])} ago)")
    return lines


# ---- batch progress ----------------------------------------------------------------------

class BatchProgress:
    """One line per plant as it ends, plus a progress bar (a terminal) or a counts line on
    each change (a pipe or log file), on stderr."""

    def __init__(self, batch_id: str, total: int, redactor, stream=None):
        self.batch_id, self.total, self.redactor = batch_id, total, redactor
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.reported: set[str] = set()
        self.last_counts = None
        self.start = time.monotonic()

    def _echo(self, text: str) -> None:
        if self.tty:
            text = "\r\033[K" + text
        click.echo(self.redactor(text), file=self.stream)

    def plant_line(self, rec: JobRecord) -> str:
        seconds = max(0.0, rec.finished_at - rec.started_at) if rec.started_at else 0.0
        if rec.state == "done":
            if rec.cached:
                return f"  up to date  {rec.name}"
            return f"  done        {rec.name}  {seconds:.1f} s"
        unchanged = " (unchanged input)" if rec.cached else ""
        return f"  FAILED      {rec.name}{unchanged}  {seconds:.1f} s: {rec.error}"

    def update(self, jobs: list[JobRecord]) -> dict:
        counts = {s: 0 for s in STATE_KEYS}
        for rec in jobs:
            counts[rec.state] += 1
            if rec.state in ("done", "failed") and rec.job_id not in self.reported:
                self.reported.add(rec.job_id)
                self._echo(self.plant_line(rec))
        ended = counts["done"] + counts["failed"]
        if self.tty:
            width = 30
            fill = int(width * ended / max(1, self.total))
            elapsed = time.monotonic() - self.start
            bar = (f"[{'#' * fill}{'-' * (width - fill)}] {ended}/{self.total}  "
                   f"{counts['done']} done, {counts['failed']} failed, "
                   f"{counts['running']} running  {_fmt_s(elapsed)}")
            self.stream.write("\r\033[K" + bar)
            self.stream.flush()
        elif counts != self.last_counts:
            click.echo(f"batch {self.batch_id}: {ended}/{self.total} ended ({counts['done']} "
                       f"done, {counts['failed']} failed, {counts['running']} running)",
                       file=self.stream)
        self.last_counts = counts
        return counts

    def finish(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def follow_batch(queue, batch_id: str, total: int, redactor, keep_going=lambda: True,
                 poll_s: float = 0.5) -> dict:
    """Show the batch's progress until it has ended (or ``keep_going()`` turns false)."""
    view = BatchProgress(batch_id, total, redactor)
    poll_s = poll_s + total / 4000  # big batches: fewer full reads of the ledger
    try:
        while True:
            counts = view.update(queue.ledger.jobs(batch_id))
            if counts["queued"] == 0 and counts["running"] == 0:
                return counts
            if not keep_going():
                return view.update(queue.ledger.jobs(batch_id))
            time.sleep(poll_s)
    finally:
        view.finish()


def watch_status(queue, batch_id: str | None, all_batches: bool, as_json: bool,
                 interval_s: float, redactor) -> dict:
    """Redraw the status (a terminal) or print it on each change until the batch(es) shown
    have ended; returns the last report."""
    tty = sys.stdout.isatty()
    last = None
    while True:
        report = status_report(queue, batch_id, all_batches)
        key = [(b["batch_id"], b["counts"]) for b in report["batches"]]
        text = "\n".join(status_lines(report))
        if not as_json:
            if tty:
                click.echo("\033[H\033[J" + redactor(text))
            elif key != last:
                click.echo(redactor(text) + "\n")
        last = key
        if all(b["counts"]["queued"] == 0 and b["counts"]["running"] == 0
               for b in report["batches"]):
            if as_json:
                click.echo(redactor(json.dumps(report, indent=1)))
            return report
        time.sleep(interval_s)
