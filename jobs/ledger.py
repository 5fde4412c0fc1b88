"""The job ledger: the queue itself and the record of every job of every batch.

There is no separate broker: a worker takes work with one atomic *claim* on the ledger
(``UPDATE ... RETURNING`` in SQLite, a Lua script in Redis) that picks the oldest due queued
job that fits the worker's memory and makes it ``running`` under a lease. One job row holds:

    state        queued | running | done | failed
    attempts     claims so far (a SIGKILLed worker's attempt counts too)
    token        fencing generation: bumped each time the job goes back to ``queued``; a worker
                 holding an older token can no longer renew, finish or fail the job
    not_before   a queued job is not claimed before this time (retry backoff)
    mem_mb       estimated peak memory of the job (``jobs.resources``); a worker claims only
                 jobs that fit what it has free
    lease_owner  worker id while running; lease_expires / heartbeat_at (unix seconds)
    progress     0..1 and ``stage`` of a running job, renewed with each heartbeat
    error        last failure reason; output_path, result (JSON) on success
    content_hash sha256 over input file(s) + canonical settings + kind + plantbake version

Every other transition is one compare-and-set on the row (``_cas``), so two workers can never
both own a job, and a worker whose lease was reaped cannot overwrite the job's new state. A
killed worker's job comes back when its lease expires (``reap``, run by every worker).

Rows are read defensively: a field that does not parse (a tampered or damaged row) is
reported in ``JobRecord.problem`` instead of raising, ``status`` shows it, and a worker that
claims such a row fails that job with the reason and goes on with the others.

Back ends: ``jobs.ledger_sqlite.SqliteLedger`` (the embedded queue's SQLite file) and
``jobs.ledger_redis.RedisLedger`` (hashes + sets + a sorted set of queued jobs in Redis).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from jobs.payload import PAYLOAD_VERSION
from pipeline.errors import SettingsError

STATES = ("queued", "running", "done", "failed")
TERMINAL = ("done", "failed")
#: "no memory limit" for a claim
NO_LIMIT_MB = 1 << 40


class QueueError(SettingsError):
    """The queue's storage is unusable or unreachable: one line naming it, exit 2
    (``transient`` for an outage worth waiting out: a busy database, Redis down)."""


@dataclass
class JobRecord:
    job_id: str
    batch_id: str
    kind: str
    input_path: str
    outdir: str
    name: str
    settings: dict
    content_hash: str
    label: str = ""                # the input as assets record it: its path in the library
    state: str = "queued"
    attempts: int = 0
    max_attempts: int = 3
    token: int = 0
    not_before: float = 0.0        # not claimed before this time (retry backoff)
    mem_mb: int = 0                # estimated peak memory of the job (MB)
    lease_owner: str = ""          # while running: the owner; once done: who did it
    lease_expires: float = 0.0
    heartbeat_at: float = 0.0
    progress: float = 0.0          # running: fraction done (0..1), from the job's stages
    stage: str = ""                # running: the stage it is in
    error: str = ""
    output_path: str = ""
    result: dict = field(default_factory=dict)
    cached: int = 0                # 1: up to date from an earlier run, nothing recomputed
    created_at: float = 0.0
    updated_at: float = 0.0
    started_at: float = 0.0
    finished_at: float = 0.0
    problem: str = ""              # not stored: why the stored row did not parse ("" if it did)

    def payload(self) -> dict:
        """The job as a plain JSON payload (validated by ``jobs.payload``; sent to job
        processes over a pipe)."""
        return {
            "v": PAYLOAD_VERSION, "job_id": self.job_id, "batch_id": self.batch_id,
            "token": self.token, "kind": self.kind, "input": self.input_path,
            "outdir": self.outdir, "name": self.name, "settings": self.settings,
            "hash": self.content_hash,
        }

    def to_dict(self) -> dict:
        return asdict(self)


FIELD_TYPES = {f.name: f.type for f in fields(JobRecord) if f.name != "problem"}
#: the stored columns / hash fields, in order
STORED_FIELDS = tuple(FIELD_TYPES)
JSON_FIELDS = ("settings", "result")
INT_FIELDS = tuple(n for n, t in FIELD_TYPES.items() if t == "int")
FLOAT_FIELDS = tuple(n for n, t in FIELD_TYPES.items() if t == "float")
_DEFAULTS = {"settings": {}, "result": {}, **{n: 0 for n in INT_FIELDS},
             **{n: 0.0 for n in FLOAT_FIELDS}}


def record_from_fields(data: dict[str, Any]) -> JobRecord:
    """A JobRecord from stored values (str from Redis, typed or str from SQLite).

    Never raises on a damaged value: it is replaced by the field's default and named in
    ``problem`` ("corrupt ledger row: attempts='abc'").
    """
    out: dict[str, Any] = {}
    bad: list[str] = []
    for name in STORED_FIELDS:
        raw = data.get(name)
        try:
            if name in JSON_FIELDS:
                value = json.loads(raw) if isinstance(raw, (str, bytes)) and raw else (
                    raw if isinstance(raw, dict) else {})
                if not isinstance(value, dict):
                    raise ValueError
            elif name in INT_FIELDS:
                value = 0 if raw in (None, "") else int(raw)
                if isinstance(raw, float) and raw != value:
                    raise ValueError
            elif name in FLOAT_FIELDS:
                value = 0.0 if raw in (None, "") else float(raw)
            else:
                value = "" if raw is None else raw
                if not isinstance(value, str):
                    raise ValueError
        except (TypeError, ValueError):
            bad.append(f"{name}={str(raw)[:40]!r}")
            value = _DEFAULTS.get(name, "")
        out[name] = value
    if out["state"] not in STATES:
        bad.append(f"state={str(out['state'])[:40]!r}")
        out["state"] = "failed"
    rec = JobRecord(**out)
    if bad:
        rec.problem = "corrupt ledger row: " + ", ".join(bad)
        if rec.state == "failed" and not rec.error:
            rec.error = rec.problem
    return rec


class Ledger:
    """State machine over job rows; back ends implement the storage primitives below."""

    url = ""  # where the rows are (for messages); set by the back end

    # ---- storage primitives (back ends) -------------------------------------------------
    def _insert(self, batch: dict, records: list[JobRecord]) -> None:
        raise NotImplementedError

    def _cas(self, job_id: str, expect: dict, update: dict) -> bool:
        """Atomically apply ``update`` iff every ``expect`` field equals the stored value."""
        raise NotImplementedError

    def _claim_next(self, owner: str, lease_s: float, now: float,
                    max_mem_mb: float) -> str | None:
        """Atomically make the oldest due queued job with ``mem_mb <= max_mem_mb`` running
        for ``owner`` (attempts + 1, a fresh lease); its id, or None when there is none."""
        raise NotImplementedError

    def get(self, job_id: str) -> JobRecord | None:
        raise NotImplementedError

    def _ids_in_state(self, state: str) -> list[str]:
        raise NotImplementedError

    def _get_many(self, job_ids: list[str]) -> list[JobRecord]:
        raise NotImplementedError

    def batch_job_ids(self, batch_id: str) -> list[str]:
        raise NotImplementedError

    def batches(self) -> list[dict]:
        """All batches, oldest first: dicts with batch_id, created_at, library, outdir, total."""
        raise NotImplementedError

    def verdict(self, output_path: str) -> tuple[str, str, str] | None:
        """(content_hash, job_id, state) of the last job that settled ``output_path``: ``done``,
        or ``failed`` for bad input (a deterministic failure, not worth recomputing)."""
        raise NotImplementedError

    def _set_verdict(self, output_path: str, content_hash: str, job_id: str,
                     state: str) -> None:
        raise NotImplementedError

    def put_worker(self, worker_id: str, info: dict) -> None:
        """Record what a worker is doing (JSON-able dict, with ``seen_at``)."""
        raise NotImplementedError

    def drop_worker(self, worker_id: str) -> None:
        raise NotImplementedError

    def workers(self) -> list[dict]:
        """Every registered worker's last record, sorted by id (damaged ones skipped)."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def forget_workers(self, older_than_s: float, now: float | None = None) -> int:
        """Drop the records of workers not seen for ``older_than_s`` (killed, host gone)."""
        now = time.time() if now is None else now
        gone = [w["worker"] for w in self.workers()
                if now - float(w.get("seen_at") or 0) > older_than_s]
        for wid in gone:
            self.drop_worker(wid)
        return len(gone)

    # ---- batches ------------------------------------------------------------------------
    def add_batch(self, batch_id: str, library: str, outdir: str,
                  records: list[JobRecord]) -> None:
        now = time.time()
        for rec in records:
            rec.created_at = rec.updated_at = now
            rec.not_before = rec.not_before or now
        batch = {"batch_id": batch_id, "created_at": now, "library": library,
                 "outdir": outdir, "total": len(records)}
        self._insert(batch, records)

    def jobs(self, batch_id: str | None = None) -> list[JobRecord]:
        if batch_id is not None:
            return self._get_many(self.batch_job_ids(batch_id))
        ids: list[str] = []
        for state in STATES:
            ids += self._ids_in_state(state)
        return sorted(self._get_many(ids), key=lambda r: (r.created_at, r.job_id))

    def counts(self, batch_id: str | None = None) -> dict[str, int]:
        if batch_id is None:
            return {s: len(self._ids_in_state(s)) for s in STATES}
        out = {s: 0 for s in STATES}
        for rec in self.jobs(batch_id):
            out[rec.state] += 1
        return out

    def active_count(self) -> int:
        """Jobs not yet finished (queued or running), over all batches."""
        return len(self._ids_in_state("queued")) + len(self._ids_in_state("running"))

    def has_work(self, max_mem_mb: float = NO_LIMIT_MB) -> bool:
        """Something is running (it may come back), or a queued job fits ``max_mem_mb``
        (due now or after its backoff)."""
        if self._ids_in_state("running"):
            return True
        return any(r.mem_mb <= max_mem_mb for r in self._get_many(self._ids_in_state("queued")))

    def due_count(self, now: float | None = None) -> int:
        """Queued jobs that a worker could claim now (``status``'s ``broker_pending``)."""
        now = time.time() if now is None else now
        return sum(r.not_before <= now for r in self._get_many(self._ids_in_state("queued")))

    # ---- worker transitions -------------------------------------------------------------
    def claim_next(self, owner: str, lease_s: float,
                   max_mem_mb: float = NO_LIMIT_MB) -> JobRecord | None:
        """Take the next due job that fits ``max_mem_mb`` for ``owner``; None when idle."""
        job_id = self._claim_next(owner, lease_s, time.time(), max_mem_mb)
        return self.get(job_id) if job_id is not None else None

    def claim(self, job_id: str, token: int, owner: str, lease_s: float) -> JobRecord | None:
        """Take one given job for ``owner`` if it is queued under ``token``; None if stale or
        taken (tests and tools; workers use ``claim_next``)."""
        rec = self.get(job_id)
        if rec is None or rec.state != "queued" or rec.token != token:
            return None
        now = time.time()
        ok = self._cas(job_id, {"state": "queued", "token": token, "attempts": rec.attempts},
                       {"state": "running", "attempts": rec.attempts + 1, "lease_owner": owner,
                        "lease_expires": now + lease_s, "heartbeat_at": now,
                        "started_at": now, "updated_at": now, "progress": 0.0, "stage": ""})
        return self.get(job_id) if ok else None

    def heartbeat(self, job_id: str, token: int, owner: str, lease_s: float,
                  progress: float | None = None, stage: str | None = None) -> bool:
        """Extend the lease (and record progress); False: the job is no longer ours."""
        now = time.time()
        update: dict[str, Any] = {"lease_expires": now + lease_s, "heartbeat_at": now}
        if progress is not None:
            update["progress"] = round(min(1.0, max(0.0, float(progress))), 4)
        if stage is not None:
            update["stage"] = stage
        return self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                         update)

    def complete(self, job_id: str, token: int, owner: str, output_path: str,
                 result: dict, cached: bool = False) -> bool:
        now = time.time()
        rec = self.get(job_id)
        ok = self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                       {"state": "done", "output_path": output_path, "result": result,
                        "error": "", "cached": int(cached), "lease_expires": 0.0,
                        "progress": 1.0, "finished_at": now, "updated_at": now})
        if ok and rec is not None:
            self._set_verdict(output_path, rec.content_hash, job_id, "done")
        return ok

    def fail(self, job_id: str, token: int, owner: str, reason: str,
             bad_input: bool = False) -> bool:
        """End the job ``failed``; ``bad_input`` remembers the verdict for this content hash
        so an unchanged re-run reports it again instead of recomputing."""
        now = time.time()
        ok = self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                       {"state": "failed", "error": reason, "lease_owner": "",
                        "lease_expires": 0.0, "finished_at": now, "updated_at": now})
        if ok and bad_input:
            rec = self.get(job_id)
            self._set_verdict(str(Path(rec.outdir) / rec.name), rec.content_hash, job_id,
                              "failed")
        return ok

    def retry_later(self, job_id: str, token: int, owner: str, reason: str,
                    delay_s: float) -> bool:
        """Back to ``queued`` under a new token, claimable again after ``delay_s``."""
        now = time.time()
        return self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                         {"state": "queued", "token": token + 1, "not_before": now + delay_s,
                          "error": reason, "lease_owner": "", "lease_expires": 0.0,
                          "updated_at": now})

    def release(self, job_id: str, token: int, owner: str) -> bool:
        """Give a running job back (worker shutting down): queued again at once, and the
        attempt is not charged."""
        rec = self.get(job_id)
        if rec is None:
            return False
        now = time.time()
        return self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner,
                                  "attempts": rec.attempts},
                         {"state": "queued", "token": token + 1, "not_before": now,
                          "attempts": max(0, rec.attempts - 1), "lease_owner": "",
                          "lease_expires": 0.0, "updated_at": now})

    # ---- maintenance (run by every worker now and then) ---------------------------------
    def reap(self, now: float | None = None) -> list[tuple[str, str]]:
        """Expired leases: back to queued, or failed after max attempts.

        Returns [(job_id, "requeued" | "failed")]. A job whose worker died (SIGKILL, power cut)
        holds a lease nobody renews; here it goes back to the queue under a new token.
        """
        now = time.time() if now is None else now
        out = []
        for rec in self._get_many(self._ids_in_state("running")):
            if rec.lease_expires >= now:
                continue
            expect = {"state": "running", "token": rec.token, "lease_owner": rec.lease_owner,
                      "lease_expires": rec.lease_expires}
            lost = f"worker {rec.lease_owner} stopped renewing its lease (killed or hung)"
            if rec.attempts >= rec.max_attempts:
                reason = (f"gave up after {rec.attempts} attempts: {lost}; "
                          f"last error: {rec.error or 'none'}")
                if self._cas(rec.job_id, expect,
                             {"state": "failed", "error": reason, "lease_owner": "",
                              "lease_expires": 0.0, "finished_at": now, "updated_at": now}):
                    out.append((rec.job_id, "failed"))
            elif self._cas(rec.job_id, expect,
                           {"state": "queued", "token": rec.token + 1, "not_before": now,
                            "error": lost, "lease_owner": "", "lease_expires": 0.0,
                            "updated_at": now}):
                out.append((rec.job_id, "requeued"))
        return out
