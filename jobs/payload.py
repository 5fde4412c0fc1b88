"""Job payloads: plain JSON dicts, validated when sent and again when received.

A payload names a registered job *kind* (never a callable) and carries only strings, numbers,
booleans, lists and dicts. Whatever reaches a worker from the broker is parsed with ``json`` and
checked here before anything runs; a message that is not exactly this shape is rejected.
"""
from __future__ import annotations

import json
import math
import re
from typing import Any

PAYLOAD_VERSION = 1

#: job kinds a worker knows how to run (see ``jobs.worker.run_kind``)
KINDS = ("bake", "noop", "sleep", "fail")

#: an output folder name: one path component, no hidden names, nothing a shell or USD chokes on
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]{0,199}$")
JOB_ID_RE = re.compile(r"^[A-Za-z0-9_.-]{1,100}$")
HASH_RE = re.compile(r"^[0-9a-f]{64}$")

_FIELDS: dict[str, type | tuple[type, ...]] = {
    "v": int,
    "job_id": str,
    "batch_id": str,
    "token": int,
    "kind": str,
    "input": str,
    "outdir": str,
    "name": str,
    "settings": dict,
    "hash": str,
}

MAX_PAYLOAD_BYTES = 256 * 1024
_MAX_DEPTH = 12


class PayloadError(ValueError):
    """A message that is not a valid job payload (it is dropped, never run)."""


def _check_plain(value: Any, where: str, depth: int = 0) -> None:
    """Raise PayloadError unless ``value`` is plain JSON data (finite numbers, str keys)."""
    if depth > _MAX_DEPTH:
        raise PayloadError(f"{where}: nested too deeply")
    if value is None or isinstance(value, (bool, str)):
        return
    if isinstance(value, int):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise PayloadError(f"{where}: non-finite number")
        return
    if isinstance(value, list):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]", depth + 1)
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise PayloadError(f"{where}: non-string key {key!r}")
            _check_plain(item, f"{where}.{key}", depth + 1)
        return
    raise PayloadError(f"{where}: {type(value).__name__} is not plain JSON")


def validate_settings(settings: Any) -> dict:
    """The job settings must be a dict of plain JSON values."""
    if not isinstance(settings, dict):
        raise PayloadError("settings: must be a JSON object")
    _check_plain(settings, "settings")
    return settings


def validate_payload(payload: Any) -> dict:
    """Return ``payload`` if it is a valid job payload, else raise PayloadError."""
    if not isinstance(payload, dict):
        raise PayloadError(f"payload must be a JSON object, got {type(payload).__name__}")
    keys = set(payload)
    if keys != set(_FIELDS):
        missing = sorted(set(_FIELDS) - keys)
        extra = sorted(keys - set(_FIELDS))
        raise PayloadError(f"payload fields wrong (missing {missing}, unexpected {extra})")
    for key, typ in _FIELDS.items():
        value = payload[key]
        if isinstance(value, bool) or not isinstance(value, typ):
            raise PayloadError(f"payload.{key}: expected {typ.__name__}")
    if payload["v"] != PAYLOAD_VERSION:
        raise PayloadError(f"payload.v: unsupported version {payload['v']}")
    if payload["kind"] not in KINDS:
        raise PayloadError(f"payload.kind: unknown job kind {payload['kind']!r}")
    for key in ("job_id", "batch_id"):
        if not JOB_ID_RE.match(payload[key]):
            raise PayloadError(f"payload.{key}: malformed {payload[key]!r}")
    if not NAME_RE.match(payload["name"]) or ".." in payload["name"]:
        raise PayloadError(f"payload.name: unsafe output name {payload['name']!r}")
    if not HASH_RE.match(payload["hash"]):
        raise PayloadError("payload.hash: expected 64 hex digits")
    if payload["token"] < 0:
        raise PayloadError("payload.token: negative")
    for key in ("input", "outdir"):
        if not payload[key] or "\x00" in payload[key] or len(payload[key]) > 4096:
            raise PayloadError(f"payload.{key}: bad path")
    validate_settings(payload["settings"])
    return payload


def encode_payload(payload: dict) -> str:
    """Validate and serialise (canonical JSON: sorted keys, no NaN)."""
    validate_payload(payload)
    text = json.dumps(payload, sort_keys=True, allow_nan=False, separators=(",", ":"))
    if len(text) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload too large ({len(text)} bytes)")
    return text


def decode_payload(data: bytes | str) -> dict:
    """Parse JSON bytes from the broker and validate them; never unpickles anything."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        data = bytes(data)
        if len(data) > MAX_PAYLOAD_BYTES:
            raise PayloadError(f"message too large ({len(data)} bytes)")
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PayloadError(f"message is not UTF-8 JSON ({exc.reason})") from None
    try:
        obj = json.loads(data, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise PayloadError(f"message is not JSON ({exc.msg})") from None
    return validate_payload(obj)


def _reject_constant(name: str):
    raise PayloadError(f"non-finite number {name} in message")
