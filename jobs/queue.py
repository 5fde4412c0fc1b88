"""Opening a queue: the ledger is the queue (see ``jobs.ledger``), on one of two engines.

    open_queue("OUTDIR")                          embedded: the SQLite file
    open_queue("sqlite:///OUTDIR/.plantbake/queue.sqlite")   OUTDIR/.plantbake/queue.sqlite
    open_queue("redis://[:PASSWORD@]HOST:PORT/DB")  Redis, for workers on many machines

A Redis password can stay out of argv: ``PLANTBAKE_REDIS_PASSWORD`` is used when the URL has
none. It is never printed: every message and log line goes through ``jobs.redact``.
"""
from __future__ import annotations

import contextlib
import os
import sqlite3
import time
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

import redis

from jobs.ledger import NO_LIMIT_MB, JobRecord, Ledger, QueueError
from jobs.ledger_redis import RedisLedger
from jobs.ledger_sqlite import SqliteLedger
from jobs.redact import PASSWORD_ENV, redact_url
from pipeline.errors import SettingsError

QUEUE_DIRNAME = ".plantbake"
QUEUE_FILENAME = "queue.sqlite"
REDIS_SCHEMES = ("redis://", "rediss://", "unix://")


def is_remote(target: str | os.PathLike | None) -> bool:
    return target is not None and os.fspath(target).startswith(REDIS_SCHEMES)


def sqlite_path_for(target: str | os.PathLike) -> Path:
    """Resolve an embedded-queue target: an OUTDIR, a .sqlite file, or sqlite:///path."""
    text = os.fspath(target)
    if text.startswith("sqlite://"):
        path = Path(text[len("sqlite://"):])
        return path if path.suffix else path / QUEUE_DIRNAME / QUEUE_FILENAME
    path = Path(text)
    if path.suffix in (".sqlite", ".db", ".sqlite3"):
        return path
    return path / QUEUE_DIRNAME / QUEUE_FILENAME


class JobQueue:
    """A ledger plus how it was reached (``url``, ``engine``, a printable ``display_url``)."""

    def __init__(self, ledger: Ledger, url: str, engine: str):
        self.ledger = ledger
        self.url = url
        self.engine = engine
        self.display_url = redact_url(url)

    def claim(self, owner: str, lease_s: float,
              max_mem_mb: float = NO_LIMIT_MB) -> JobRecord | None:
        """The next due job that fits ``max_mem_mb``, now running for ``owner``; or None."""
        return self.ledger.claim_next(owner, lease_s, max_mem_mb)

    def maintain(self) -> dict:
        """Re-queue (or fail, after max attempts) jobs whose lease expired."""
        return {"reaped": len(self.ledger.reap())}

    def pending_count(self) -> int:
        """Queued jobs claimable now."""
        return self.ledger.due_count()

    def __enter__(self) -> "JobQueue":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ledger.close()


@contextlib.contextmanager
def queue_errors(display_url: str = "queue"):
    """Turn storage errors into one-line ``QueueError``s (transient: worth waiting out)."""
    try:
        yield
    except redis.RedisError as exc:
        raise QueueError(f"queue {display_url} unavailable: {type(exc).__name__}",
                         transient=True) from None
    except sqlite3.Error as exc:
        raise QueueError(f"queue {display_url}: database error ({exc})") from None


def _open_redis(text: str) -> JobQueue:
    try:
        parts = urlsplit(text)
        parts.port  # noqa: B018 - raises ValueError on a malformed port
        query = dict(parse_qsl(parts.query))
    except ValueError as exc:
        raise SettingsError(f"malformed queue URL {redact_url(text)!r}: "
                            f"{str(exc).split(':')[0]}") from None
    extra = {}
    if not parts.password and "password" not in query and os.environ.get(PASSWORD_ENV):
        extra["password"] = os.environ[PASSWORD_ENV]
    try:
        pool = redis.ConnectionPool.from_url(text, socket_connect_timeout=5,
                                             health_check_interval=30, **extra)
    except (ValueError, TypeError) as exc:
        raise SettingsError(f"malformed queue URL {redact_url(text)!r}: "
                            f"{type(exc).__name__}") from None
    client = redis.Redis(connection_pool=pool)
    try:
        client.ping()
    except redis.RedisError as exc:
        raise QueueError(f"cannot reach queue {redact_url(text)}: {type(exc).__name__}",
                         transient=True) from None
    return JobQueue(RedisLedger(client, url=text), text, "redis")


def open_queue(target: str | os.PathLike, create: bool = False) -> JobQueue:
    """Open the queue named by ``target`` (see module doc). ``create`` makes the SQLite file."""
    text = os.fspath(target)
    if is_remote(text):
        return _open_redis(text)
    path = sqlite_path_for(text)
    if not path.exists():
        if not create:
            raise SettingsError(f"no queue at {path} (run `plantbake batch` first, or pass "
                                "--queue redis://HOST:PORT/DB)", path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SettingsError(f"cannot create the queue folder ({exc.strerror})",
                                path.parent) from None
    elif not path.is_file():
        raise QueueError("queue path exists and is not a file", path)
    ledger = SqliteLedger(str(path))
    return JobQueue(ledger, f"sqlite://{path.resolve()}", "sqlite")


def wait_for_batch(queue: JobQueue, batch_id: str, poll_s: float = 0.5,
                   timeout_s: float | None = None, on_progress=None,
                   keep_going=lambda: True) -> dict[str, int]:
    """Block until every job of the batch is done or failed (or ``keep_going()`` turns
    false); returns the last counts."""
    start = time.monotonic()
    while True:
        counts = queue.ledger.counts(batch_id)
        if on_progress is not None:
            on_progress(counts)
        if counts["queued"] == 0 and counts["running"] == 0:
            return counts
        if not keep_going():
            return counts
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            raise TimeoutError(f"batch {batch_id} not finished after {timeout_s} s: {counts}")
        time.sleep(poll_s)
