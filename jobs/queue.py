"""One queue, two engines: huey as the transport, the ledger as the source of truth.

    open_queue("OUTDIR")                          embedded: SqliteHuey + SqliteLedger in
    open_queue("sqlite:///OUTDIR/.plantbake/queue.sqlite")   one SQLite file, no server
    open_queue("redis://[:PASSWORD@]HOST:PORT/DB")  RedisHuey + RedisLedger, many machines

Both engines go through the same ``JobQueue`` code. huey pickles messages by default and loses
a task whose worker is SIGKILLed, so here huey only moves JSON messages ``{"huey": {...},
"payload": {...}}`` (``JsonMessageSerializer``: no pickle anywhere, validated both ways), and a
lost or duplicated message changes nothing: the ledger hands each dispatch token to one worker,
and ``maintain`` re-sends what the broker lost and re-queues jobs whose lease expired.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from urllib.parse import urlsplit

from huey import RedisHuey, SqliteHuey
from huey.registry import Message
from huey.serializer import Serializer

from jobs.ledger import JobRecord, Ledger, RedisLedger, SqliteLedger
from jobs.payload import PayloadError, validate_payload
from jobs.redact import redact_url
from pipeline.errors import SettingsError

log = logging.getLogger("plantbake.jobs")

QUEUE_DIRNAME = ".plantbake"
QUEUE_FILENAME = "queue.sqlite"
TASK_NAME = "plantbake.job"
HUEY_NAME = "plantbake"


class JsonMessageSerializer(Serializer):
    """huey serializer that writes and reads JSON job messages only.

    A huey ``Message`` is flattened to ``{"huey": {"id", "name", "priority"}, "payload": {...}}``;
    anything else (retries, callbacks, ETAs, results, arbitrary args) is refused on the way in,
    and on the way out the bytes are parsed as JSON and validated, so a pickle placed in the
    broker by anyone is rejected without being loaded.
    """

    def __init__(self):
        super().__init__(compression=False)

    def _serialize(self, data) -> bytes:
        if not isinstance(data, Message):
            raise TypeError(f"only job messages go through the broker, not {type(data)!r}")
        if data.name != TASK_NAME or data.args or set(data.kwargs or {}) != {"payload"}:
            raise PayloadError(f"refusing to send a non-job message ({data.name})")
        if any(getattr(data, f) not in (None, 0) for f in
               ("eta", "retries", "retry_delay", "on_complete", "on_error", "expires",
                "timeout", "chord_config", "retry_backoff")):
            raise PayloadError("refusing to send a message with huey scheduling options")
        body = {"huey": {"id": str(data.id), "name": data.name,
                         "priority": data.priority or 0},
                "payload": validate_payload(data.kwargs["payload"])}
        return json.dumps(body, sort_keys=True, allow_nan=False).encode("utf-8")

    def _deserialize(self, data) -> Message:
        raw = bytes(data)
        try:
            body = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise PayloadError(f"broker message is not JSON (starts {raw[:8]!r}); "
                               "rejected, not executed") from None
        if not isinstance(body, dict) or set(body) != {"huey", "payload"}:
            raise PayloadError("broker message has the wrong shape; rejected")
        head = body["huey"]
        if (not isinstance(head, dict) or head.get("name") != TASK_NAME
                or not isinstance(head.get("id"), str)
                or not isinstance(head.get("priority", 0), (int, float))):
            raise PayloadError("broker message header is invalid; rejected")
        payload = validate_payload(body["payload"])
        return Message(head["id"], TASK_NAME, None, 0, 0, head.get("priority") or None, (),
                       {"payload": payload})


def _register_task(huey):
    """huey needs a registered task to build messages; it is never executed by huey."""

    def plantbake_job(payload):  # pragma: no cover - workers use jobs.worker, not huey.execute
        raise RuntimeError("plantbake jobs are run by jobs.worker, not by huey's consumer")

    # registry key is "<module>.<name>": make it exactly TASK_NAME
    module, _, name = TASK_NAME.rpartition(".")
    plantbake_job.__module__ = module
    return huey.task(name=name)(plantbake_job)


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
    """A broker (huey storage) plus a ledger, for either engine."""

    def __init__(self, huey, ledger: Ledger, url: str, engine: str):
        self.huey = huey
        self.task = _register_task(huey)
        self.ledger = ledger
        self.url = url
        self.engine = engine
        self.display_url = redact_url(url)

    # ---- sending ------------------------------------------------------------------------
    def send(self, rec: JobRecord) -> None:
        """Put the message for ``rec``'s current token on the broker (JSON, validated)."""
        self.huey.enqueue(self.task.s(payload=rec.payload()))

    def dispatch_due(self) -> int:
        """Send messages for every queued job that has none for its current token."""
        n = 0
        for rec in self.ledger.due_for_dispatch():
            if self.ledger.mark_sent(rec):
                self.send(rec)
                n += 1
        return n

    def maintain(self, lost_after_s: float = 5.0) -> dict:
        """Reap expired leases, recover messages the broker lost, dispatch what is due."""
        reaped = self.ledger.reap()
        for job_id, what in reaped:
            log.warning("job %s: lease expired, %s", job_id, what)
        recovered = 0
        if self.pending_count() == 0:
            recovered = self.ledger.unmark_lost(lost_after_s)
        sent = self.dispatch_due()
        return {"reaped": len(reaped), "recovered": recovered, "sent": sent}

    # ---- receiving ----------------------------------------------------------------------
    def receive(self) -> dict | None:
        """Take one message off the broker; its validated payload, or None when empty.

        Raises PayloadError for a message that is not a valid JSON job (it is consumed and
        dropped, never executed).
        """
        data = self.huey.storage.dequeue()
        if data is None:
            return None
        message = self.huey.serializer.deserialize(data)
        return message.kwargs["payload"]

    def pending_count(self) -> int:
        return int(self.huey.storage.queue_size())

    def __enter__(self) -> "JobQueue":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ledger.close()
        try:
            self.huey.storage.close()
        except Exception:  # noqa: BLE001 - best effort on shutdown
            pass


def open_queue(target: str | os.PathLike, create: bool = False) -> JobQueue:
    """Open the queue named by ``target`` (see module doc). ``create`` makes the SQLite file."""
    text = os.fspath(target)
    if text.startswith(("redis://", "rediss://", "unix://")):
        import redis

        try:
            parts = urlsplit(text)
            parts.port  # noqa: B018 - raises ValueError on a malformed port
        except ValueError as exc:
            raise SettingsError(f"malformed queue URL {redact_url(text)!r}: {exc}") from None
        pool = redis.ConnectionPool.from_url(text, socket_connect_timeout=5,
                                             health_check_interval=30)
        huey = RedisHuey(HUEY_NAME, connection_pool=pool, results=False,
                         serializer=JsonMessageSerializer(), blocking=False)
        client = redis.Redis(connection_pool=pool)
        try:
            client.ping()
        except redis.RedisError as exc:
            raise SettingsError(f"cannot reach queue {redact_url(text)}: "
                                f"{type(exc).__name__}", transient=True) from None
        return JobQueue(huey, RedisLedger(client), text, "redis")
    path = sqlite_path_for(text)
    if not path.exists():
        if not create:
            raise SettingsError(f"no queue at {path} (run `plantbake batch` first, or pass "
                                "--queue redis://HOST:PORT/DB)", path)
        path.parent.mkdir(parents=True, exist_ok=True)
    # fsync=False: the broker may lose a message on power loss; the ledger resends it
    huey = SqliteHuey(HUEY_NAME, filename=str(path), results=False,
                      serializer=JsonMessageSerializer(), timeout=30, fsync=False)
    return JobQueue(huey, SqliteLedger(str(path)), f"sqlite://{path.resolve()}", "sqlite")


def wait_for_batch(queue: JobQueue, batch_id: str, poll_s: float = 0.5,
                   timeout_s: float | None = None, on_progress=None) -> dict[str, int]:
    """Block until every job of the batch is done or failed; returns the final counts."""
    start = time.monotonic()
    while True:
        counts = queue.ledger.counts(batch_id)
        if on_progress is not None:
            on_progress(counts)
        if counts["queued"] == 0 and counts["running"] == 0:
            return counts
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            raise TimeoutError(f"batch {batch_id} not finished after {timeout_s} s: {counts}")
        time.sleep(poll_s)
