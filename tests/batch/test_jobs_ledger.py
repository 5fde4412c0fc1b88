"""Ledger state machine (SQLite and Redis), payload validation, serializer, discovery, hashing,
redaction: in-process tests against the real storage engines."""
from __future__ import annotations

import io
import json
import logging
import time
from pathlib import Path

import pytest
from jobs_fixtures import REDIS_PASSWORD, redis_server  # noqa: F401 - fixture

from jobs.batch import content_hash, input_files, output_is_current, plan_batch
from jobs.discover import find_plants, output_names
from jobs.ledger import JobRecord
from jobs.ledger_redis import RedisLedger
from jobs.ledger_sqlite import SqliteLedger
from jobs.payload import PayloadError, decode_payload, encode_payload, validate_payload
from jobs.queue import open_queue
from jobs.redact import RedactingFilter, Redactor, redact_url
from pipeline.errors import InputError

HASH = "ab" * 32


def _rec(i: int, **kw) -> JobRecord:
    base = dict(job_id=f"b1.{i:05d}", batch_id="b1", kind="noop", input_path=f"/lib/p{i}.obj",
                outdir="/out", name=f"p{i}", settings={"x": i}, content_hash=HASH)
    base.update(kw)
    return JobRecord(**base)


@pytest.fixture(params=["sqlite", "redis"])
def ledger(request, tmp_path):
    if request.param == "sqlite":
        led = SqliteLedger(str(tmp_path / "ledger.sqlite"))
    else:
        import redis

        url = request.getfixturevalue("redis_server")
        led = RedisLedger(redis.Redis.from_url(url), prefix=f"t{time.monotonic_ns()}")
    yield led
    led.close()


def test_claim_is_exclusive_per_token(ledger):
    ledger.add_batch("b1", "/lib", "/out", [_rec(0), _rec(1)])
    assert ledger.counts("b1") == {"queued": 2, "running": 0, "done": 0, "failed": 0}
    got = ledger.claim("b1.00000", 0, "w1", lease_s=30)
    assert got is not None and got.state == "running" and got.attempts == 1
    assert got.lease_owner == "w1" and got.lease_expires > time.time() + 20
    assert ledger.claim("b1.00000", 0, "w2", 30) is None          # duplicate message
    assert ledger.claim("b1.00001", 7, "w2", 30) is None          # wrong token
    assert ledger.claim("nope", 0, "w2", 30) is None
    assert not ledger.heartbeat("b1.00000", 0, "w2", 30)          # not the owner
    assert ledger.heartbeat("b1.00000", 0, "w1", 30)
    assert ledger.complete("b1.00000", 0, "w1", "/out/p0", {"seconds": 1.5})
    assert not ledger.complete("b1.00000", 0, "w1", "/out/p0", {})  # already done
    rec = ledger.get("b1.00000")
    assert rec.state == "done" and rec.result == {"seconds": 1.5} and rec.output_path == "/out/p0"
    assert ledger.verdict("/out/p0") == (HASH, "b1.00000", "done")
    assert ledger.counts("b1")["done"] == 1 and ledger.counts()["queued"] == 1


def test_expired_lease_is_requeued_then_fails_after_max_attempts(ledger):
    ledger.add_batch("b1", "/lib", "/out", [_rec(0, max_attempts=2)])
    assert ledger.claim("b1.00000", 0, "w1", lease_s=0.05)
    assert ledger.reap() == []                                    # lease still valid
    time.sleep(0.1)
    assert ledger.reap() == [("b1.00000", "requeued")]
    rec = ledger.get("b1.00000")
    assert rec.state == "queued" and rec.token == 1
    assert "stopped renewing" in rec.error
    # the dead worker wakes up: it can neither renew nor finish the job any more
    assert not ledger.heartbeat("b1.00000", 0, "w1", 30)
    assert not ledger.complete("b1.00000", 0, "w1", "/out/p0", {})
    assert ledger.claim("b1.00000", 0, "w2", 30) is None          # old token is stale
    assert ledger.claim("b1.00000", 1, "w2", 0.05).attempts == 2
    time.sleep(0.1)
    assert ledger.reap() == [("b1.00000", "failed")]
    rec = ledger.get("b1.00000")
    assert rec.state == "failed" and "gave up after 2 attempts" in rec.error
    assert ledger.active_count() == 0


def test_claim_next_order_backoff_memory(ledger):
    """The ledger is the queue: claim_next takes the oldest due job that fits the memory
    offered, each job once; a retried job waits out its backoff."""
    ledger.add_batch("b1", "/lib", "/out", [_rec(0, mem_mb=3000), _rec(1, mem_mb=500),
                                            _rec(2, mem_mb=100)])
    assert ledger.claim_next("w1", 30, max_mem_mb=1000).job_id == "b1.00001"  # 0 too big
    assert ledger.claim_next("w2", 30, max_mem_mb=1000).job_id == "b1.00002"
    assert ledger.claim_next("w3", 30, max_mem_mb=1000) is None
    assert ledger.has_work(1000) and ledger.due_count() == 1
    big = ledger.claim_next("w3", 30)
    assert big.job_id == "b1.00000" and big.state == "running" and big.attempts == 1
    assert ledger.claim_next("w4", 30) is None                     # nothing left to take
    assert ledger.retry_later("b1.00001", 0, "w1", "disk full", delay_s=0.3)
    rec = ledger.get("b1.00001")
    assert rec.state == "queued" and rec.token == 1 and rec.error == "disk full"
    assert ledger.claim_next("w4", 30) is None                     # still backing off
    time.sleep(0.35)
    again = ledger.claim_next("w4", 30)
    assert again.job_id == "b1.00001" and again.attempts == 2 and again.token == 1
    assert not ledger.heartbeat("b1.00001", 0, "w1", 30)           # old token: fenced off
    assert ledger.heartbeat("b1.00001", 1, "w4", 30, progress=0.4, stage="transfer")
    rec = ledger.get("b1.00001")
    assert (rec.progress, rec.stage) == (0.4, "transfer")


def test_claims_race_without_duplicates(ledger, tmp_path):
    """Four threads (own connections) drain 40 jobs: every job claimed exactly once."""
    import threading

    ledger.add_batch("b1", "/lib", "/out", [_rec(i) for i in range(40)])
    if isinstance(ledger, SqliteLedger):
        make = lambda: SqliteLedger(ledger.path)  # noqa: E731
    else:
        make = lambda: RedisLedger(ledger.r.__class__(connection_pool=ledger.r.connection_pool),  # noqa: E731,E501
                                   prefix=ledger.prefix)
    got: list[str] = []
    lock = threading.Lock()

    def drain(name):
        led = make()
        while (rec := led.claim_next(name, 30)) is not None:
            with lock:
                got.append(rec.job_id)

    threads = [threading.Thread(target=drain, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(got) == [f"b1.{i:05d}" for i in range(40)]
    assert ledger.counts("b1")["running"] == 40


def test_worker_records(ledger):
    ledger.put_worker("h:1", {"host": "h", "seen_at": time.time(), "job_id": ""})
    ledger.put_worker("h:2", {"host": "h", "seen_at": time.time() - 7200, "job_id": ""})
    assert [w["worker"] for w in ledger.workers()] == ["h:1", "h:2"]
    assert ledger.forget_workers(3600) == 1
    assert [w["worker"] for w in ledger.workers()] == ["h:1"]
    ledger.drop_worker("h:1")
    assert ledger.workers() == []


def test_damaged_rows_are_reported_not_raised(ledger):
    ledger.add_batch("b1", "/lib", "/out", [_rec(0), _rec(1)])
    if isinstance(ledger, SqliteLedger):
        conn = ledger._conn()
        conn.execute("UPDATE plantbake_jobs SET attempts = 'abc', settings = '{trunc' "
                     "WHERE job_id = 'b1.00000'")
    else:
        ledger.r.hset(ledger._k("job", "b1.00000"), mapping={"attempts": "abc",
                                                               "settings": "{trunc"})
    rec = ledger.get("b1.00000")
    assert "attempts='abc'" in rec.problem and "settings=" in rec.problem
    assert ledger.counts("b1")["queued"] + ledger.counts("b1")["failed"] == 2
    claimed = [ledger.claim_next("w", 30), ledger.claim_next("w", 30)]
    ok = [r for r in claimed if r is not None and not r.problem]
    assert [r.job_id for r in ok] == ["b1.00001"]                  # the good job still runs


def test_fail_and_batches_listing(ledger):
    ledger.add_batch("b1", "/lib", "/out", [_rec(0)])
    ledger.add_batch("b2", "/lib2", "/out", [_rec(1, job_id="b2.00000", batch_id="b2")])
    ledger.claim("b1.00000", 0, "w", 30)
    assert ledger.fail("b1.00000", 0, "w", "p0.obj: not an OBJ file", bad_input=True)
    assert ledger.get("b1.00000").error == "p0.obj: not an OBJ file"
    assert ledger.verdict("/out/p0") == (HASH, "b1.00000", "failed")
    assert [b["batch_id"] for b in ledger.batches()] == ["b1", "b2"]
    assert ledger.batches()[1]["library"] == "/lib2" and ledger.batches()[1]["total"] == 1
    assert [r.job_id for r in ledger.jobs("b2")] == ["b2.00000"]
    assert len(ledger.jobs()) == 2


# ---- payloads and the broker serializer ---------------------------------------------------

def test_payload_validation():
    good = _rec(0).payload()
    assert validate_payload(dict(good)) == good
    assert decode_payload(encode_payload(good)) == good
    bad_cases = [
        {**good, "kind": "os.system"},
        {**good, "name": "../../etc"},
        {**good, "name": ".hidden"},
        {**good, "token": "0"},
        {**good, "token": True},
        {**good, "hash": "zz"},
        {**good, "settings": {"x": float("nan")}},
        {**good, "settings": {"x": {"y": b"bytes"}}},
        {**good, "extra": 1},
        {k: v for k, v in good.items() if k != "input"},
        [good],
    ]
    for case in bad_cases:
        with pytest.raises(PayloadError):
            validate_payload(case)
    with pytest.raises(PayloadError):
        decode_payload(b"\x80\x04\x95 not json")
    with pytest.raises(PayloadError):
        decode_payload('{"v": NaN}')


# ---- discovery, names, hashing ------------------------------------------------------------

def test_discovery_and_unique_names(tmp_path):
    lib = tmp_path / "lib"
    for rel in ("a/oak.obj", "b/oak.obj", "a/oak.GLB", "c/d/fern.usdz", "x.ply", "notes.txt",
                ".hidden/p.obj", "a/.tmp/q.obj"):
        p = lib / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("x")
    found = find_plants(lib)
    rels = [p.relative_to(lib).as_posix() for p in found]
    assert rels == ["a/oak.GLB", "a/oak.obj", "b/oak.obj", "c/d/fern.usdz", "x.ply"]
    names = output_names(lib, found)
    assert len(set(names.values())) == len(found)
    assert names[lib / "b/oak.obj"] == "b__oak" and names[lib / "c/d/fern.usdz"] == "c__d__fern"
    assert {names[lib / "a/oak.obj"], names[lib / "a/oak.GLB"]} == {"a__oak_obj", "a__oak_glb"}
    with pytest.raises(InputError):
        find_plants(tmp_path / "missing")


def test_content_hash_covers_companions_and_settings(tmp_path):
    obj = tmp_path / "p.obj"
    # a texture name with a space, after options (issue 18, item 9)
    (tmp_path / "p.mtl").write_text("newmtl leaf\nmap_Kd -s 1 1 1 -o 0 0 0 my leaf.png\n")
    (tmp_path / "my leaf.png").write_bytes(b"png-1")
    obj.write_text("mtllib p.mtl\nv 0 0 0\n")
    assert [f.name for f in input_files(obj)] == ["p.obj", "my leaf.png", "p.mtl"]
    h0 = content_hash(obj, {}, "bake")
    assert h0 == content_hash(obj, {}, "bake")
    assert h0 != content_hash(obj, {"quality": "draft"}, "bake")
    assert h0 != content_hash(obj, {}, "noop")
    (tmp_path / "my leaf.png").write_bytes(b"png-2")  # the texture changed: recompute
    assert h0 != content_hash(obj, {}, "bake")


def test_plan_batch_marks_current_outputs_done(tmp_path):
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "p.obj").write_text("v 0 0 0\n")
    (lib / "q.obj").write_text("v 1 0 0\n")
    _, recs = plan_batch(lib, tmp_path / "out", {}, "noop")
    assert [r.state for r in recs] == ["queued", "queued"]
    out = tmp_path / "out" / recs[0].name
    out.mkdir(parents=True)
    (out / "manifest.json").write_text("{}")
    (out / "plantbake-job.json").write_text(json.dumps({"hash": recs[0].content_hash}))
    assert output_is_current(out, recs[0].content_hash)
    _, recs2 = plan_batch(lib, tmp_path / "out", {}, "noop")
    assert [r.state for r in recs2] == ["done", "queued"] and recs2[0].cached
    (out / "manifest.json").write_text("{trunc")  # a damaged output is recomputed
    _, recs3 = plan_batch(lib, tmp_path / "out", {}, "noop")
    assert recs3[0].state == "queued"


# ---- redaction ----------------------------------------------------------------------------

def test_redaction():
    url = "redis://user:p%40ss-w0rd@db.example:6380/2"
    assert redact_url(url) == "redis://user:***@db.example:6380/2"
    assert redact_url("redis://:hunter2@127.0.0.1:6379/0") == "redis://:***@127.0.0.1:6379/0"
    assert redact_url("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"
    red = Redactor.for_url(url)
    assert red("failed: p@ss-w0rd and p%40ss-w0rd") == "failed: *** and ***"
    stream = io.StringIO()
    logger = logging.getLogger("plantbake.test-redaction")
    handler = logging.StreamHandler(stream)
    handler.addFilter(RedactingFilter(Redactor.for_url(f"redis://:{REDIS_PASSWORD}@h:1/0")))
    logger.addHandler(handler)
    try:
        logger.error("connecting to %s", f"redis://:{REDIS_PASSWORD}@h:1/0")
        try:
            raise ConnectionError(f"auth {REDIS_PASSWORD} refused")
        except ConnectionError:
            logger.exception("boom")
    finally:
        logger.removeHandler(handler)
    text = stream.getvalue()
    assert "connecting to redis://:***@h:1/0" in text and "auth *** refused" in text
    assert REDIS_PASSWORD not in text


def test_open_queue_errors(tmp_path):
    from pipeline.errors import SettingsError

    with pytest.raises(SettingsError, match="no queue"):
        open_queue(tmp_path / "nothing-here")
    with pytest.raises(SettingsError) as err:
        open_queue(f"redis://:{REDIS_PASSWORD}@127.0.0.1:1/0")
    assert REDIS_PASSWORD not in str(err.value) and "***" in str(err.value)


def test_path_forms_resolve_to_one_file(tmp_path):
    from jobs.queue import sqlite_path_for

    f = tmp_path / ".plantbake" / "queue.sqlite"
    assert sqlite_path_for(tmp_path) == f
    assert sqlite_path_for(f"sqlite://{tmp_path}") == f
    assert sqlite_path_for(f"sqlite://{f}") == f
    assert Path(sqlite_path_for(str(f))) == f
