"""The ledger in Redis, for workers on many machines: one hash per job, a set of ids per
state, a sorted set of queued ids (score: ``not_before``), a list per batch.

    <prefix>:job:<id>         hash, the JobRecord fields as strings
    <prefix>:state:<state>    set of job ids
    <prefix>:ready            sorted set: queued job ids by not_before (the queue)
    <prefix>:batch:<id>       hash (batch info); <prefix>:batch:<id>:jobs list of job ids
    <prefix>:batches          sorted set of batch ids by creation time
    <prefix>:verdicts         hash output_path -> "hash job_id state"
    <prefix>:workers          hash worker_id -> JSON

Every transition runs as one Lua script (atomic on the server): ``_CAS_LUA`` compares and sets
a job's fields and keeps the state sets and the ready set in step; ``_CLAIM_LUA`` pops the
first due queued job that fits the worker's memory and makes it running. A row whose
``attempts`` is not a number is failed by the claim script with the reason instead of being
run (or stopping the workers).
"""
from __future__ import annotations

import json
import time
from typing import Any

from jobs.ledger import (FLOAT_FIELDS, JSON_FIELDS, STORED_FIELDS, JobRecord, Ledger,
                         record_from_fields)

# KEYS[1] job hash, KEYS[2] state-set prefix, KEYS[3] ready zset;
# ARGV: n_expect, (field, value)*, (field, value)*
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
  redis.call('HSET', key, ARGV[i], ARGV[i + 1])
  i = i + 2
end
local new = redis.call('HGET', key, 'state')
if new ~= old then
  if old then redis.call('SREM', KEYS[2] .. old, job_id) end
  redis.call('SADD', KEYS[2] .. new, job_id)
end
if new == 'queued' then
  redis.call('ZADD', KEYS[3], tonumber(redis.call('HGET', key, 'not_before')) or 0, job_id)
else
  redis.call('ZREM', KEYS[3], job_id)
end
return 1
"""

# KEYS[1] ready zset, KEYS[2] job-hash prefix, KEYS[3] state-set prefix
# ARGV: now, max_mem_mb, owner, lease_expires, scan_limit
_CLAIM_LUA = """
local ids = redis.call('ZRANGEBYSCORE', KEYS[1], '-inf', ARGV[1], 'LIMIT', 0,
                       tonumber(ARGV[5]))
for _, id in ipairs(ids) do
  local key = KEYS[2] .. id
  local state = redis.call('HGET', key, 'state')
  if state ~= 'queued' then
    redis.call('ZREM', KEYS[1], id)
  else
    local mem = tonumber(redis.call('HGET', key, 'mem_mb')) or 0
    if mem <= tonumber(ARGV[2]) then
      redis.call('ZREM', KEYS[1], id)
      redis.call('SREM', KEYS[3] .. 'queued', id)
      local raw = redis.call('HGET', key, 'attempts')
      local attempts = tonumber(raw)
      if attempts == nil then
        redis.call('SADD', KEYS[3] .. 'failed', id)
        redis.call('HSET', key, 'state', 'failed', 'finished_at', ARGV[1], 'updated_at',
                   ARGV[1], 'error', 'corrupt ledger row: attempts=' .. tostring(raw) ..
                   ' is not a number; job not run')
      else
        redis.call('SADD', KEYS[3] .. 'running', id)
        redis.call('HSET', key, 'state', 'running', 'attempts', tostring(attempts + 1),
                   'lease_owner', ARGV[3], 'lease_expires', ARGV[4], 'heartbeat_at', ARGV[1],
                   'started_at', ARGV[1], 'updated_at', ARGV[1], 'progress', '0.0',
                   'stage', '')
        return id
      end
    end
  end
end
return false
"""

#: queued jobs the claim script looks at per call (the first that fits memory is taken)
CLAIM_SCAN = 64


def _to_str(name: str, value: Any) -> str:
    if name in JSON_FIELDS:
        return json.dumps(value, sort_keys=True)
    if name in FLOAT_FIELDS:
        return repr(float(value))
    return str(value)


def _text(value) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


class RedisLedger(Ledger):
    """Jobs as Redis hashes ``<prefix>:job:<id>`` (see the module doc for the keys)."""

    def __init__(self, client, prefix: str = "plantbake", url: str = ""):
        self.r = client
        self.prefix = prefix
        self.url = url
        self._cas_script = self.r.register_script(_CAS_LUA)
        self._claim_script = self.r.register_script(_CLAIM_LUA)

    def _k(self, *parts: str) -> str:
        return ":".join((self.prefix,) + parts)

    def _rec_from_hash(self, h: dict) -> JobRecord:
        return record_from_fields({_text(k): _text(v) for k, v in h.items()})

    def _insert(self, batch, records):
        pipe = self.r.pipeline(transaction=True)
        bid = batch["batch_id"]
        pipe.hset(self._k("batch", bid), mapping={k: str(v) for k, v in batch.items()})
        pipe.zadd(self._k("batches"), {bid: batch["created_at"]})
        for r in records:
            pipe.hset(self._k("job", r.job_id),
                      mapping={n: _to_str(n, getattr(r, n)) for n in STORED_FIELDS})
            pipe.sadd(self._k("state", r.state), r.job_id)
            if r.state == "queued":
                pipe.zadd(self._k("ready"), {r.job_id: r.not_before})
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
        return bool(self._cas_script(keys=[self._k("job", job_id), self._k("state", ""),
                                           self._k("ready")], args=args))

    def _claim_next(self, owner, lease_s, now, max_mem_mb):
        got = self._claim_script(
            keys=[self._k("ready"), self._k("job", ""), self._k("state", "")],
            args=[repr(now), repr(float(max_mem_mb)), owner, repr(now + lease_s), CLAIM_SCAN])
        return _text(got) if got else None

    def get(self, job_id):
        h = self.r.hgetall(self._k("job", job_id))
        return self._rec_from_hash(h) if h else None

    def _ids_in_state(self, state):
        return sorted(_text(m) for m in self.r.smembers(self._k("state", state)))

    def _get_many(self, job_ids):
        pipe = self.r.pipeline(transaction=False)
        for j in job_ids:
            pipe.hgetall(self._k("job", j))
        return [self._rec_from_hash(h) for h in pipe.execute() if h]

    def due_count(self, now=None):
        now = time.time() if now is None else now
        return int(self.r.zcount(self._k("ready"), "-inf", now))

    def batch_job_ids(self, batch_id):
        return [_text(m) for m in self.r.lrange(self._k("batch", batch_id, "jobs"), 0, -1)]

    def batches(self):
        out = []
        for bid in self.r.zrange(self._k("batches"), 0, -1):
            h = {_text(k): _text(v) for k, v in
                 self.r.hgetall(self._k("batch", _text(bid))).items()}
            if not h:
                continue
            try:
                h["created_at"], h["total"] = float(h["created_at"]), int(h["total"])
            except (KeyError, ValueError):
                h["created_at"], h["total"] = 0.0, 0
            h.setdefault("batch_id", _text(bid))
            out.append(h)
        return out

    def verdict(self, output_path):
        v = self.r.hget(self._k("verdicts"), output_path)
        parts = tuple(_text(v).split(" ", 2)) if v else None
        return parts if parts and len(parts) == 3 else None

    def _set_verdict(self, output_path, content_hash, job_id, state):
        self.r.hset(self._k("verdicts"), output_path, f"{content_hash} {job_id} {state}")

    def put_worker(self, worker_id, info):
        self.r.hset(self._k("workers"), worker_id, json.dumps(info, sort_keys=True))

    def drop_worker(self, worker_id):
        self.r.hdel(self._k("workers"), worker_id)

    def workers(self):
        out = []
        for wid, info in sorted(self.r.hgetall(self._k("workers")).items()):
            try:
                data = json.loads(_text(info))
            except ValueError:
                continue
            if isinstance(data, dict):
                out.append({**data, "worker": _text(wid)})
        return out

    def close(self):
        try:
            self.r.close()
        except Exception:  # noqa: BLE001 - closing a dead connection is not an error
            pass
