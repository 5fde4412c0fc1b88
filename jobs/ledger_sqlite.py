"""The ledger in one SQLite file (the embedded queue): tables ``plantbake_jobs``,
``plantbake_batches``, ``plantbake_verdicts``, ``plantbake_workers``.

WAL journal, one connection per process (never shared across ``fork``), every write one
statement or one ``BEGIN IMMEDIATE`` transaction. A claim is a single
``UPDATE ... WHERE job_id = (SELECT ... LIMIT 1) RETURNING job_id``: SQLite holds the write lock
for the whole statement, so two workers can never take the same job, and a SIGKILL at any
instant leaves either the old row or the new one.

A file that is not a database, or is damaged, raises ``QueueError`` (one line naming the
file, exit 2) instead of a traceback; "database is locked" stays a transient error.
"""
from __future__ import annotations

import json
import os
import sqlite3
import threading
from typing import Any

from jobs.ledger import (FIELD_TYPES, JSON_FIELDS, STORED_FIELDS, JobRecord, Ledger,
                         QueueError, record_from_fields)

_SQL_TYPES = {"int": "INTEGER", "float": "REAL", "str": "TEXT", "dict": "TEXT"}
_COLUMNS = ", ".join(STORED_FIELDS)


def _sql_value(name: str, value: Any) -> Any:
    if name in JSON_FIELDS:
        return json.dumps(value, sort_keys=True)
    return value


def _is_transient(exc: sqlite3.Error) -> bool:
    text = str(exc).lower()
    return isinstance(exc, sqlite3.OperationalError) and (
        "locked" in text or "busy" in text or "disk i/o" in text or "unable to open" in text)


class SqliteLedger(Ledger):
    """Jobs in table ``plantbake_jobs`` of a SQLite file."""

    def __init__(self, path: str):
        self.path = str(path)
        self.url = f"sqlite://{os.path.abspath(self.path)}"
        self._local = threading.local()
        cols = ", ".join(f"{n} {_SQL_TYPES[t]}" + (" PRIMARY KEY" if n == "job_id" else "")
                         for n, t in FIELD_TYPES.items())
        with self._tx() as conn:
            conn.execute(f"CREATE TABLE IF NOT EXISTS plantbake_jobs ({cols})")
            have = {r[1] for r in conn.execute("PRAGMA table_info(plantbake_jobs)")}
            for name, typ in FIELD_TYPES.items():  # a queue made by an older version
                if name not in have:
                    default = "''" if typ == "str" else ("'{}'" if typ == "dict" else "0")
                    conn.execute(f"ALTER TABLE plantbake_jobs ADD COLUMN {name} "
                                 f"{_SQL_TYPES[typ]} DEFAULT {default}")
            conn.execute("CREATE INDEX IF NOT EXISTS plantbake_jobs_state "
                         "ON plantbake_jobs (state, not_before)")
            conn.execute("CREATE INDEX IF NOT EXISTS plantbake_jobs_batch "
                         "ON plantbake_jobs (batch_id)")
            conn.execute("CREATE TABLE IF NOT EXISTS plantbake_batches (batch_id TEXT PRIMARY "
                         "KEY, created_at REAL, library TEXT, outdir TEXT, total INTEGER)")
            conn.execute("CREATE TABLE IF NOT EXISTS plantbake_verdicts (output_path TEXT "
                         "PRIMARY KEY, content_hash TEXT, job_id TEXT, state TEXT)")
            conn.execute("CREATE TABLE IF NOT EXISTS plantbake_workers (worker_id TEXT "
                         "PRIMARY KEY, info TEXT)")

    # ---- connection, errors ---------------------------------------------------------------
    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None or self._local.pid != os.getpid():  # never share across fork
            try:
                conn = sqlite3.connect(self.path, timeout=30, isolation_level=None)
                conn.execute("PRAGMA busy_timeout=30000")
                conn.execute("PRAGMA journal_mode=WAL")
                # WAL + NORMAL: every commit survives a killed process (the case leases are
                # for); only a power cut may drop the last commits, never corrupt the file
                conn.execute("PRAGMA synchronous=NORMAL")
            except sqlite3.Error as exc:
                raise self._error(exc) from None
            self._local.conn, self._local.pid = conn, os.getpid()
        return conn

    def _error(self, exc: sqlite3.Error) -> Exception:
        if _is_transient(exc):
            return QueueError(f"queue database unavailable ({exc})", self.path, transient=True)
        return QueueError(f"queue file is unreadable or corrupt ({exc}); move it away to "
                          "start a fresh queue (published outputs are kept and recognised)",
                          self.path)

    def _q(self, sql: str, args=(), many: bool = False) -> list:
        try:
            conn = self._conn()
            if many:
                conn.executemany(sql, args)
                return []
            return conn.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise self._error(exc) from None

    class _Tx:
        def __init__(self, ledger):
            self.ledger = ledger

        def __enter__(self):
            self.conn = self.ledger._conn()
            try:
                self.conn.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as exc:
                raise self.ledger._error(exc) from None
            return self.conn

        def __exit__(self, exc_type, exc, tb):
            try:
                self.conn.execute("COMMIT" if exc_type is None else "ROLLBACK")
            except sqlite3.Error as err:
                if exc_type is None:
                    raise self.ledger._error(err) from None
            if isinstance(exc, sqlite3.Error):
                raise self.ledger._error(exc) from None
            return False

    def _tx(self):
        return self._Tx(self)

    def _row(self, row) -> JobRecord:
        return record_from_fields(dict(zip(STORED_FIELDS, row)))

    # ---- primitives -----------------------------------------------------------------------
    def _insert(self, batch, records):
        sql = (f"INSERT INTO plantbake_jobs ({_COLUMNS}) "
               f"VALUES ({', '.join('?' * len(STORED_FIELDS))})")
        with self._tx() as conn:
            conn.execute("INSERT INTO plantbake_batches VALUES (?, ?, ?, ?, ?)",
                         (batch["batch_id"], batch["created_at"], batch["library"],
                          batch["outdir"], batch["total"]))
            conn.executemany(sql, [[_sql_value(n, getattr(r, n)) for n in STORED_FIELDS]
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
        rows = self._q(f"UPDATE plantbake_jobs SET {sets} WHERE job_id = ? AND {where} "
                       "RETURNING job_id", args)
        return len(rows) == 1

    def _claim_next(self, owner, lease_s, now, max_mem_mb):
        # a damaged (non-integer) attempts value is kept as it is: record_from_fields reports
        # the row's problem and the worker fails that job instead of running it
        rows = self._q(
            "UPDATE plantbake_jobs SET state = 'running', "
            "attempts = CASE WHEN typeof(attempts) = 'integer' THEN attempts + 1 ELSE attempts END, "
            "lease_owner = ?, lease_expires = ?, heartbeat_at = ?, started_at = ?, "
            "updated_at = ?, progress = 0.0, stage = '' "
            "WHERE job_id = (SELECT job_id FROM plantbake_jobs WHERE state = 'queued' "
            "AND not_before <= ? AND mem_mb <= ? ORDER BY not_before, job_id LIMIT 1) "
            "AND state = 'queued' RETURNING job_id",
            (owner, now + lease_s, now, now, now, now, max_mem_mb))
        return rows[0][0] if rows else None

    def get(self, job_id):
        rows = self._q(f"SELECT {_COLUMNS} FROM plantbake_jobs WHERE job_id = ?", (job_id,))
        return self._row(rows[0]) if rows else None

    def _ids_in_state(self, state):
        return [r[0] for r in self._q(
            "SELECT job_id FROM plantbake_jobs WHERE state = ? ORDER BY created_at, job_id",
            (state,))]

    def _get_many(self, job_ids):
        out = []
        for i in range(0, len(job_ids), 500):
            chunk = job_ids[i:i + 500]
            rows = self._q(f"SELECT {_COLUMNS} FROM plantbake_jobs WHERE job_id IN "
                           f"({', '.join('?' * len(chunk))})", chunk)
            by_id = {r[0]: r for r in rows}
            out += [self._row(by_id[j]) for j in chunk if j in by_id]
        return out

    def counts(self, batch_id=None):
        if batch_id is None:
            rows = self._q("SELECT state, count(*) FROM plantbake_jobs GROUP BY state")
        else:
            rows = self._q("SELECT state, count(*) FROM plantbake_jobs WHERE batch_id = ? "
                           "GROUP BY state", (batch_id,))
        out = {s: 0 for s in ("queued", "running", "done", "failed")}
        for state, n in rows:
            out[state if state in out else "failed"] += n  # a damaged state counts as failed
        return out

    def batch_job_ids(self, batch_id):
        return [r[0] for r in self._q(
            "SELECT job_id FROM plantbake_jobs WHERE batch_id = ? ORDER BY job_id",
            (batch_id,))]

    def batches(self):
        rows = self._q("SELECT batch_id, created_at, library, outdir, total FROM "
                       "plantbake_batches ORDER BY created_at, batch_id")
        out = []
        for r in rows:
            b = dict(zip(("batch_id", "created_at", "library", "outdir", "total"), r))
            try:
                b["created_at"], b["total"] = float(b["created_at"]), int(b["total"])
            except (TypeError, ValueError):
                b["created_at"], b["total"] = 0.0, 0
            out.append(b)
        return out

    def verdict(self, output_path):
        rows = self._q("SELECT content_hash, job_id, state FROM plantbake_verdicts "
                       "WHERE output_path = ?", (output_path,))
        return tuple(rows[0]) if rows else None

    def _set_verdict(self, output_path, content_hash, job_id, state):
        self._q("INSERT OR REPLACE INTO plantbake_verdicts VALUES (?, ?, ?, ?)",
                (output_path, content_hash, job_id, state))

    def put_worker(self, worker_id, info):
        self._q("INSERT OR REPLACE INTO plantbake_workers VALUES (?, ?)",
                (worker_id, json.dumps(info, sort_keys=True)))

    def drop_worker(self, worker_id):
        self._q("DELETE FROM plantbake_workers WHERE worker_id = ?", (worker_id,))

    def workers(self):
        out = []
        for wid, info in self._q("SELECT worker_id, info FROM plantbake_workers "
                                 "ORDER BY worker_id"):
            try:
                data = json.loads(info)
            except (TypeError, ValueError):
                continue
            if isinstance(data, dict):
                out.append({**data, "worker": wid})
        return out

    def close(self):
        conn = getattr(self._local, "conn", None)
        if conn is not None and self._local.pid == os.getpid():
            conn.close()
        self._local.conn = None

