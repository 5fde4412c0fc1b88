"""The durable job ledger: the source of truth for every job of every batch.

The broker (huey) only carries "job X, dispatch token T is ready" messages and may lose or
duplicate them; the ledger decides what runs. One job row holds:

    state        queued | running | done | failed
    attempts     claims so far (a SIGKILLed worker's attempt counts too)
    token        dispatch generation: bumped each time the job goes back to ``queued``; a message
                 or a worker holding an older token is stale and is ignored
    lease_owner  worker id while running; lease_expires / heartbeat_at (unix seconds)
    error        last failure reason; output_path, result (JSON) on success
    content_hash sha256 over input file(s) + canonical settings + kind + plantbake version

Every transition is one compare-and-set on the row (``_cas``), so two workers can never both
own a job, and a worker whose lease was reaped cannot overwrite the job's new state. Two
back ends implement the same storage primitives: ``SqliteLedger`` (a table in the embedded
queue's SQLite file) and ``RedisLedger`` (one Redis hash per job, Lua for atomic CAS).
"""
from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

STATES = ("queued", "running", "done", "failed")
TERMINAL = ("done", "failed")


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
    state: str = "queued"
    attempts: int = 0
    max_attempts: int = 3
    token: int = 0
    sent: int = 0                  # 1 once a message for the current token went to the broker
    sent_at: float = 0.0
    not_before: float = 0.0        # retry backoff: not dispatched before this time
    lease_owner: str = ""          # while running: the owner; once done: who did it
    lease_expires: float = 0.0
    heartbeat_at: float = 0.0
    error: str = ""
    output_path: str = ""
    result: dict = field(default_factory=dict)
    cached: int = 0                # 1: up to date from an earlier run, nothing recomputed
    created_at: float = 0.0
    updated_at: float = 0.0
    started_at: float = 0.0
    finished_at: float = 0.0

    def payload(self) -> dict:
        """The broker message for the current dispatch token (see jobs.payload)."""
        from jobs.payload import PAYLOAD_VERSION

        return {
            "v": PAYLOAD_VERSION, "job_id": self.job_id, "batch_id": self.batch_id,
            "token": self.token, "kind": self.kind, "input": self.input_path,
            "outdir": self.outdir, "name": self.name, "settings": self.settings,
            "hash": self.content_hash,
        }

    def to_dict(self) -> dict:
        return asdict(self)


_FIELD_TYPES = {f.name: f.type for f in fields(JobRecord)}
_JSON_FIELDS = ("settings", "result")
_INT_FIELDS = tuple(n for n, t in _FIELD_TYPES.items() if t == "int")
_FLOAT_FIELDS = tuple(n for n, t in _FIELD_TYPES.items() if t == "float")


class Ledger:
    """State machine over job rows; back ends implement the storage primitives below."""

    # ---- storage primitives (back ends) -------------------------------------------------
    def _insert(self, batch: dict, records: list[JobRecord]) -> None:
        raise NotImplementedError

    def _cas(self, job_id: str, expect: dict, update: dict) -> bool:
        """Atomically apply ``update`` iff every ``expect`` field equals the stored value."""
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

    def close(self) -> None:
        pass

    # ---- batches ------------------------------------------------------------------------
    def add_batch(self, batch_id: str, library: str, outdir: str,
                  records: list[JobRecord]) -> None:
        now = time.time()
        for rec in records:
            rec.created_at = rec.updated_at = now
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

    # ---- worker transitions -------------------------------------------------------------
    def claim(self, job_id: str, token: int, owner: str, lease_s: float) -> JobRecord | None:
        """Take the job for ``owner`` if it is queued under ``token``; None if stale/taken."""
        rec = self.get(job_id)
        if rec is None or rec.state != "queued" or rec.token != token:
            return None
        now = time.time()
        ok = self._cas(job_id, {"state": "queued", "token": token, "attempts": rec.attempts},
                       {"state": "running", "attempts": rec.attempts + 1, "lease_owner": owner,
                        "lease_expires": now + lease_s, "heartbeat_at": now,
                        "started_at": now, "updated_at": now})
        return self.get(job_id) if ok else None

    def heartbeat(self, job_id: str, token: int, owner: str, lease_s: float) -> bool:
        """Extend the lease; False means the job is no longer ours (reaped or finished)."""
        now = time.time()
        return self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                         {"lease_expires": now + lease_s, "heartbeat_at": now})

    def complete(self, job_id: str, token: int, owner: str, output_path: str,
                 result: dict, cached: bool = False) -> bool:
        now = time.time()
        rec = self.get(job_id)
        ok = self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                       {"state": "done", "output_path": output_path, "result": result,
                        "error": "", "cached": int(cached), "lease_expires": 0.0, "finished_at": now, "updated_at": now})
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
        """Back to ``queued`` under a new token, dispatched again after ``delay_s``."""
        now = time.time()
        return self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner},
                         {"state": "queued", "token": token + 1, "sent": 0, "sent_at": 0.0,
                          "not_before": now + delay_s, "error": reason, "lease_owner": "",
                          "lease_expires": 0.0, "updated_at": now})

    def release(self, job_id: str, token: int, owner: str) -> bool:
        """Give a running job back (worker shutting down): queued again at once, and the
        attempt is not charged."""
        rec = self.get(job_id)
        if rec is None:
            return False
        now = time.time()
        return self._cas(job_id, {"state": "running", "token": token, "lease_owner": owner,
                                  "attempts": rec.attempts},
                         {"state": "queued", "token": token + 1, "sent": 0, "sent_at": 0.0,
                          "not_before": now, "attempts": max(0, rec.attempts - 1),
                          "lease_owner": "", "lease_expires": 0.0, "updated_at": now})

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
                           {"state": "queued", "token": rec.token + 1, "sent": 0,
                            "sent_at": 0.0, "not_before": now, "error": lost,
                            "lease_owner": "", "lease_expires": 0.0, "updated_at": now}):
                out.append((rec.job_id, "requeued"))
        return out

    def due_for_dispatch(self, now: float | None = None) -> list[JobRecord]:
        """Queued jobs whose current token has no message in the broker yet and are due."""
        now = time.time() if now is None else now
        recs = self._get_many(self._ids_in_state("queued"))
        return sorted((r for r in recs if not r.sent and r.not_before <= now),
                      key=lambda r: (r.created_at, r.job_id))

    def mark_sent(self, rec: JobRecord) -> bool:
        """Win the right to send the message for ``rec.token`` (only one sender wins)."""
        return self._cas(rec.job_id, {"state": "queued", "token": rec.token, "sent": 0},
                         {"sent": 1, "sent_at": time.time()})

    def unmark_lost(self, older_than_s: float, now: float | None = None) -> int:
        """Queued jobs marked sent long ago: their message is presumed lost, send again.

        Call only when the broker is empty: a sent, still-queued job then has no message
        (a worker died between taking it from the broker and claiming it). A duplicate sent
        here is harmless: ``claim`` accepts one message per token.
        """
        now = time.time() if now is None else now
        n = 0
        for rec in self._get_many(self._ids_in_state("queued")):
            if rec.sent and rec.sent_at < now - older_than_s:
                n += self._cas(rec.job_id, {"state": "queued", "token": rec.token, "sent": 1,
                                            "sent_at": rec.sent_at}, {"sent": 0})
        return n


# ---- SQLite ----------------------------------------------------------------------------

_SQL_TYPES = {"int": "INTEGER", "float": "REAL", "str": "TEXT", "dict": "TEXT"}


def _sql_value(name: str, value: Any) -> Any:
    if name in _JSON_FIELDS:
        return json.dumps(value, sort_keys=True)
    return value


class SqliteLedger(Ledger):
    """Jobs in table ``plantbake_jobs`` of a SQLite file (WAL; one connection per process)."""

    def __init__(self, path: str):
        self.path = str(path)
        self._local = threading.local()
        conn = self._conn()
        cols = ", ".join(f"{n} {_SQL_TYPES[t]}" + (" PRIMARY KEY" if n == "job_id" else "")
                         for n, t in _FIELD_TYPES.items())
        with self._tx(conn):
            conn.execute(f"CREATE TABLE IF NOT EXISTS plantbake_jobs ({cols})")
            conn.execute("CREATE INDEX IF NOT EXISTS plantbake_jobs_state "
                         "ON plantbake_jobs (state)")
            conn.execute("CREATE INDEX IF NOT EXISTS plantbake_jobs_batch "
                         "ON plantbake_jobs (batch_id)")
            conn.execute("CREATE TABLE IF NOT EXISTS plantbake_batches (batch_id TEXT PRIMARY "
                         "KEY, created_at REAL, library TEXT, outdir TEXT, total INTEGER)")
            conn.execute("CREATE TABLE IF NOT EXISTS plantbake_verdicts (output_path TEXT "
                         "PRIMARY KEY, content_hash TEXT, job_id TEXT, state TEXT)")

    def _conn(self) -> sqlite3.Connection:
        import os

        conn = getattr(self._local, "conn", None)
        if conn is None or self._local.pid != os.getpid():  # never share across fork
            conn = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA busy_timeout=30000")
            # WAL + NORMAL: every commit survives a killed process (the case leases are for);
            # only a power cut may drop the last commits, never corrupt the file
            conn.execute("PRAGMA synchronous=NORMAL")
            self._local.conn, self._local.pid = conn, os.getpid()
        return conn

    class _tx:
        def __init__(self, conn):
            self.conn = conn

        def __enter__(self):
            self.conn.execute("BEGIN IMMEDIATE")
            return self.conn

        def __exit__(self, exc_type, exc, tb):
            self.conn.execute("COMMIT" if exc_type is None else "ROLLBACK")

    def _row(self, row: sqlite3.Row | tuple) -> JobRecord:
        data = dict(zip(_FIELD_TYPES, row))
        for name in _JSON_FIELDS:
            data[name] = json.loads(data[name] or "{}")
        return JobRecord(**data)

    def _insert(self, batch, records):
        conn = self._conn()
        names = list(_FIELD_TYPES)
        sql = (f"INSERT INTO plantbake_jobs ({', '.join(names)}) "
               f"VALUES ({', '.join('?' * len(names))})")
        with self._tx(conn):
            conn.execute("INSERT INTO plantbake_batches VALUES (?, ?, ?, ?, ?)",
                         (batch["batch_id"], batch["created_at"], batch["library"],
                          batch["outdir"], batch["total"]))
            conn.executemany(sql, [[_sql_value(n, getattr(r, n)) for n in names]
                                   for r in records])
            for r in records:
                if r.state == "done" and r.output_path:
                    conn.execute("INSERT OR REPLACE INTO plantbake_verdicts VALUES "
                                 "(?, ?, ?, ?)", (r.output_path, r.content_hash, r.job_id,
                                                  "done"))

    def _cas(self, job_id, expect, update):
        sets = ", ".join(f"{k} = ?" for k in update)
        where = " AND ".join(f"{k} IS ?" for k in expect)
        args = [_sql_value(k, v) for k, v in update.items()]
        args += [job_id] + [_sql_value(k, v) for k, v in expect.items()]
        conn = self._conn()
        cur = conn.execute(f"UPDATE plantbake_jobs SET {sets} WHERE job_id = ? AND {where}",
                           args)
        return cur.rowcount == 1

    def get(self, job_id):
        row = self._conn().execute("SELECT * FROM plantbake_jobs WHERE job_id = ?",
                                   (job_id,)).fetchone()
        return self._row(row) if row else None

    def _ids_in_state(self, state):
        return [r[0] for r in self._conn().execute(
            "SELECT job_id FROM plantbake_jobs WHERE state = ? ORDER BY created_at, job_id",
            (state,))]

    def _get_many(self, job_ids):
        out = []
        conn = self._conn()
        for i in range(0, len(job_ids), 500):
            chunk = job_ids[i:i + 500]
            rows = conn.execute(f"SELECT * FROM plantbake_jobs WHERE job_id IN "
                                f"({', '.join('?' * len(chunk))})", chunk).fetchall()
            by_id = {r[0]: r for r in rows}
            out += [self._row(by_id[j]) for j in chunk if j in by_id]
        return out

    def batch_job_ids(self, batch_id):
        return [r[0] for r in self._conn().execute(
            "SELECT job_id FROM plantbake_jobs WHERE batch_id = ? ORDER BY job_id",
            (batch_id,))]

    def batches(self):
        rows = self._conn().execute(
            "SELECT batch_id, created_at, library, outdir, total FROM plantbake_batches "
            "ORDER BY created_at, batch_id").fetchall()
        return [dict(zip(("batch_id", "created_at", "library", "outdir", "total"), r))
                for r in rows]

    def verdict(self, output_path):
        row = self._conn().execute("SELECT content_hash, job_id, state FROM plantbake_verdicts "
                                   "WHERE output_path = ?", (output_path,)).fetchone()
        return tuple(row) if row else None

    def _set_verdict(self, output_path, content_hash, job_id, state):
        self._conn().execute("INSERT OR REPLACE INTO plantbake_verdicts VALUES (?, ?, ?, ?)",
                             (output_path, content_hash, job_id, state))

    def close(self):
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None


# ---- Redis -----------------------------------------------------------------------------

# KEYS[1] job hash, KEYS[2] state-set prefix; ARGV: n_expect, (field, value)*, (field, value)*
_CAS_LUA = """
local key = KEYS[1]
if redis.call('EXISTS', key) == 0 then return 0 end
local ne = tonumber(ARGV[1])
local i = 2
for _ = 1, ne do
  local v = redis.call('HGET', key, ARGV[i])
  if not v then v = '' end
  if v ~= ARGV[i + 1] then return 0 end
  i = i + 2
end
local old = redis.call('HGET', key, 'state')
local job_id = redis.call('HGET', key, 'job_id')
while i <= #ARGV do
  if ARGV[i] == 'state' and ARGV[i + 1] ~= old then
    redis.call('SREM', KEYS[2] .. old, job_id)
    redis.call('SADD', KEYS[2] .. ARGV[i + 1], job_id)
  end
  redis.call('HSET', key, ARGV[i], ARGV[i + 1])
  i = i + 2
end
return 1
"""


def _to_str(name: str, value: Any) -> str:
    if name in _JSON_FIELDS:
        return json.dumps(value, sort_keys=True)
    if name in _FLOAT_FIELDS:
        return repr(float(value))
    return str(value)


def _from_str(name: str, text: str) -> Any:
    if name in _JSON_FIELDS:
        return json.loads(text or "{}")
    if name in _INT_FIELDS:
        return int(text or 0)
    if name in _FLOAT_FIELDS:
        return float(text or 0.0)
    return text


class RedisLedger(Ledger):
    """Jobs as Redis hashes ``<prefix>:job:<id>``, with a set of ids per state and per batch."""

    def __init__(self, client, prefix: str = "plantbake"):
        self.r = client
        self.prefix = prefix
        self._cas_script = self.r.register_script(_CAS_LUA)

    def _k(self, *parts: str) -> str:
        return ":".join((self.prefix,) + parts)

    def _rec_from_hash(self, h: dict) -> JobRecord:
        h = {(k.decode() if isinstance(k, bytes) else k): (v.decode() if isinstance(v, bytes)
             else v) for k, v in h.items()}
        return JobRecord(**{n: _from_str(n, h.get(n, "")) for n in _FIELD_TYPES})

    def _insert(self, batch, records):
        pipe = self.r.pipeline(transaction=True)
        bid = batch["batch_id"]
        pipe.hset(self._k("batch", bid), mapping={k: str(v) for k, v in batch.items()})
        pipe.zadd(self._k("batches"), {bid: batch["created_at"]})
        for r in records:
            pipe.hset(self._k("job", r.job_id),
                      mapping={n: _to_str(n, getattr(r, n)) for n in _FIELD_TYPES})
            pipe.sadd(self._k("state", r.state), r.job_id)
            pipe.rpush(self._k("batch", bid, "jobs"), r.job_id)
            if r.state == "done" and r.output_path:
                pipe.hset(self._k("verdicts"), r.output_path,
                          f"{r.content_hash} {r.job_id} done")
        pipe.execute()

    def _cas(self, job_id, expect, update):
        args: list[str] = [str(len(expect))]
        for k, v in expect.items():
            args += [k, _to_str(k, v)]
        for k, v in update.items():
            args += [k, _to_str(k, v)]
        return bool(self._cas_script(keys=[self._k("job", job_id), self._k("state", "")],
                                     args=args))

    def get(self, job_id):
        h = self.r.hgetall(self._k("job", job_id))
        return self._rec_from_hash(h) if h else None

    def _ids_in_state(self, state):
        return sorted(m.decode() for m in self.r.smembers(self._k("state", state)))

    def _get_many(self, job_ids):
        pipe = self.r.pipeline(transaction=False)
        for j in job_ids:
            pipe.hgetall(self._k("job", j))
        return [self._rec_from_hash(h) for h in pipe.execute() if h]

    def batch_job_ids(self, batch_id):
        return [m.decode() for m in self.r.lrange(self._k("batch", batch_id, "jobs"), 0, -1)]

    def batches(self):
        out = []
        for bid in self.r.zrange(self._k("batches"), 0, -1):
            h = {k.decode(): v.decode() for k, v in
                 self.r.hgetall(self._k("batch", bid.decode())).items()}
            if h:
                h["created_at"] = float(h["created_at"])
                h["total"] = int(h["total"])
                out.append(h)
        return out

    def verdict(self, output_path):
        v = self.r.hget(self._k("verdicts"), output_path)
        return tuple(v.decode().split(" ", 2)) if v else None

    def _set_verdict(self, output_path, content_hash, job_id, state):
        self.r.hset(self._k("verdicts"), output_path, f"{content_hash} {job_id} {state}")

    def close(self):
        try:
            self.r.close()
        except Exception:  # noqa: BLE001 - closing a dead connection is not an error
            pass


