"""Job kinds: registered names a job row may carry (never a callable from the queue).

    bake    pipeline.job.bake_asset into the stage folder (the real work)
    noop    an empty output (queue overhead benchmarks)
    sleep   writes an output slowly, reporting progress (a stand-in for a long bake)
    fail    fails in a chosen way for the first attempts (tests)

``run_kind(rec, stage, progress)`` runs one job into ``stage`` and returns an ``Outcome``:
bad input (``PlantbakeError`` with ``transient=False``) is a non-transient failure, anything
else that goes wrong is transient (retried). ``progress(fraction, stage_name)`` is called as
the job advances (fraction 0..1 over the whole job).
"""
from __future__ import annotations

import dataclasses
import json
import os
import signal
import time
import traceback
from pathlib import Path
from typing import Callable

from jobs.discover import OUTPUT_SIDECAR
from jobs.ledger import JobRecord
from pipeline import __version__
from pipeline.errors import PlantbakeError
from pipeline.job import bake_asset

Progress = Callable[[float, str], None]

#: share of a bake's time per stage, in order (default quality, docs/benchmarks-bake.md):
#: the progress fraction a bake reports is the finished stages' share plus the running one's
BAKE_STAGE_SHARE = (("load", 0.04), ("cleanup", 0.04), ("plan", 0.01), ("transfer", 0.35),
                    ("cluster", 0.08), ("bake", 0.40), ("export", 0.06), ("validate", 0.02))


@dataclasses.dataclass
class Outcome:
    ok: bool
    staged: str = ""
    result: dict = dataclasses.field(default_factory=dict)
    reason: str = ""
    transient: bool = True

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _nothing(fraction: float, stage: str) -> None:
    pass


class BakeProgress:
    """Turns bake_asset's ``progress(stage, event, data)`` calls into one job fraction."""

    def __init__(self, report: Progress):
        self.report = report
        self.before = {}
        total = 0.0
        for name, share in BAKE_STAGE_SHARE:
            self.before[name] = total
            total += share
        self.share = dict(BAKE_STAGE_SHARE)

    def __call__(self, stage: str, event: str, data: dict) -> None:
        if stage not in self.share:
            return
        within = {"start": 0.0, "done": 1.0}.get(event)
        if within is None:
            try:
                within = min(1.0, max(0.0, float((data or {}).get("fraction", 0.0))))
            except (TypeError, ValueError):
                return
        self.report(self.before[stage] + self.share[stage] * within, stage)


def _write_manifest(folder: Path, data: dict) -> None:
    (folder / "manifest.json").write_text(json.dumps(data, indent=1, sort_keys=True))


def _kind_noop(rec: JobRecord, stage: Path, progress: Progress) -> tuple[Path, dict]:
    folder = stage / rec.name
    folder.mkdir()
    _write_manifest(folder, {"name": rec.name, "kind": "noop"})
    return folder, {}


def _kind_sleep(rec: JobRecord, stage: Path, progress: Progress) -> tuple[Path, dict]:
    """Write an output slowly (part file first, manifest last): a stand-in for a long bake;
    ``quiet`` reports no progress (like a bake deep inside one long stage)."""
    seconds = float(rec.settings.get("seconds", 1.0))
    if rec.settings.get("quiet"):
        progress = _nothing
    folder = stage / rec.name
    folder.mkdir()
    (folder / "part.bin").write_bytes(os.urandom(1024))
    start = time.monotonic()
    end = start + seconds
    while time.monotonic() < end:
        progress((time.monotonic() - start) / max(seconds, 1e-9), "sleep")
        time.sleep(min(0.05, max(0.0, end - time.monotonic())))
    _write_manifest(folder, {"name": rec.name, "kind": "sleep", "seconds": seconds})
    return folder, {"seconds": seconds}


def _kind_fail(rec: JobRecord, stage: Path, progress: Progress) -> tuple[Path, dict]:
    """Test kind: fail in a chosen way for the first ``fail_attempts`` attempts, then succeed."""
    s = rec.settings
    if rec.attempts <= int(s.get("fail_attempts", 1 << 30)):
        mode = s.get("mode", "input")
        if mode == "crash":
            os.kill(os.getpid(), signal.SIGSEGV)
            time.sleep(5)
        if mode == "transient":
            raise PlantbakeError(s.get("message", "simulated transient error"),
                                 rec.input_path, transient=True)
        if mode == "bug":
            raise RuntimeError(s.get("message", "simulated bug"))
        raise PlantbakeError(s.get("message", "simulated bad input"), rec.input_path)
    return _kind_noop(rec, stage, progress)


def _result_to_dict(result) -> dict:
    if hasattr(result, "to_dict"):
        data = result.to_dict()
    elif dataclasses.is_dataclass(result):
        data = dataclasses.asdict(result)
    elif isinstance(result, dict):
        data = dict(result)
    else:
        data = {"repr": repr(result)}
    return json.loads(json.dumps(data, default=str))


def _kind_bake(rec: JobRecord, stage: Path, progress: Progress) -> tuple[Path, dict]:
    # the asset (root prim, file stem) is named like its output folder: unique per input
    # the asset records its input relative to the library (no machine's directory layout)
    result = bake_asset(rec.input_path, stage, {**rec.settings, "name": rec.name},
                        progress=BakeProgress(progress), input_label=rec.label or None)
    published = [p for p in stage.iterdir() if p.is_dir() and not p.name.startswith(".")]
    if len(published) != 1:
        raise RuntimeError(f"bake_asset published {len(published)} folders, expected one")
    return published[0], _result_to_dict(result)


KIND_FUNCTIONS = {"bake": _kind_bake, "noop": _kind_noop, "sleep": _kind_sleep,
                  "fail": _kind_fail}


def run_kind(rec: JobRecord, stage: Path, progress: Progress = _nothing) -> Outcome:
    """Run ``rec`` into ``stage``; bad input -> non-transient failure, else transient."""
    try:
        folder, result = KIND_FUNCTIONS[rec.kind](rec, stage, progress)
        (folder / OUTPUT_SIDECAR).write_text(json.dumps(
            {"hash": rec.content_hash, "job_id": rec.job_id, "input": rec.input_path,
             "kind": rec.kind, "plantbake": __version__, "finished_at": time.time(),
             "pid": os.getpid()},
            indent=1, sort_keys=True))
        return Outcome(True, str(folder), result)
    except PlantbakeError as exc:
        return Outcome(False, reason=exc.line(), transient=bool(exc.transient))
    except MemoryError:
        return Outcome(False, reason="out of memory", transient=True)
    except Exception as exc:  # noqa: BLE001 - a bug or an environment failure: retry, report
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        return Outcome(False, reason=f"{type(exc).__name__}: {exc}{where}", transient=True)
