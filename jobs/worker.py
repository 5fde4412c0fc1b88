"""Worker processes: take job messages, claim them in the ledger, run them, publish atomically.

One worker *slot* loops: maintain the queue (reap expired leases, resend lost messages), take a
message, ``claim`` it (one winner per dispatch token), run the job in a forked child process
while the slot renews the lease every ``heartbeat_s``, then publish the child's staged folder
with a rename and mark the job done. A child that dies (segfault, OOM kill) costs one attempt;
a slot that dies (SIGKILL) stops renewing, and another slot re-queues the job once the lease
expires. Bad input (``PlantbakeError`` with ``transient=False``) fails at once; anything else is
retried with exponential backoff until ``max_attempts``, then the job ends ``failed`` - so a
poison job never blocks the others.
"""
from __future__ import annotations

import json
import logging
import os
import select
import shutil
import signal
import socket
import threading
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from jobs.batch import SIDECAR, output_is_current, output_is_valid
from jobs.ledger import JobRecord
from jobs.payload import PayloadError
from jobs.queue import QUEUE_DIRNAME, JobQueue, open_queue
from pipeline import __version__
from pipeline.errors import PlantbakeError

log = logging.getLogger("plantbake.jobs.worker")


@dataclass
class WorkerConfig:
    lease_s: float = 60.0          # a job whose lease is not renewed for this long is re-queued
    heartbeat_s: float = 10.0      # lease renewal period (keep well below lease_s)
    retry_base_s: float = 2.0      # transient failure n waits retry_base_s * 2**(n-1)
    retry_max_s: float = 300.0
    idle_poll_s: float = 0.25      # longest sleep between broker polls when idle
    exit_when_idle: bool = False   # leave when no job anywhere is queued or running
    max_jobs: int | None = None    # leave after this many claimed jobs
    in_process: bool = False       # run jobs in the slot itself (heartbeat thread), no fork
    jobs_per_child: int = 25       # jobs one forked job process runs before a fresh one
    job_timeout_s: float | None = None

    def __post_init__(self):
        if not (0 < self.heartbeat_s < self.lease_s):
            raise ValueError(f"need 0 < heartbeat ({self.heartbeat_s}) < lease ({self.lease_s})")


@dataclass
class WorkerStats:
    claimed: int = 0
    done: int = 0
    cached: int = 0
    failed: int = 0
    retried: int = 0
    rejected: int = 0
    stale: int = 0
    lost_lease: int = 0
    job_seconds: list = field(default_factory=list)


class _Outcome:
    def __init__(self, ok: bool, staged: str = "", result: dict | None = None,
                 reason: str = "", transient: bool = True):
        self.ok, self.staged, self.result = ok, staged, result or {}
        self.reason, self.transient = reason, transient


# ---- job kinds (registered names only; never a callable from the broker) ----------------

def _write_manifest(folder: Path, data: dict) -> None:
    (folder / "manifest.json").write_text(json.dumps(data, indent=1, sort_keys=True))


def _kind_noop(rec: JobRecord, stage: Path) -> tuple[Path, dict]:
    folder = stage / rec.name
    folder.mkdir()
    _write_manifest(folder, {"name": rec.name, "kind": "noop"})
    return folder, {}


def _kind_sleep(rec: JobRecord, stage: Path) -> tuple[Path, dict]:
    """Write an output slowly (part file first, manifest last): a stand-in for a long bake."""
    seconds = float(rec.settings.get("seconds", 1.0))
    folder = stage / rec.name
    folder.mkdir()
    (folder / "part.bin").write_bytes(os.urandom(1024))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(min(0.05, max(0.0, end - time.monotonic())))
    _write_manifest(folder, {"name": rec.name, "kind": "sleep", "seconds": seconds})
    return folder, {"seconds": seconds}


def _kind_fail(rec: JobRecord, stage: Path) -> tuple[Path, dict]:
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
    return _kind_noop(rec, stage)


def _result_to_dict(result) -> dict:
    import dataclasses

    if hasattr(result, "to_dict"):
        data = result.to_dict()
    elif dataclasses.is_dataclass(result):
        data = dataclasses.asdict(result)
    elif isinstance(result, dict):
        data = dict(result)
    else:
        data = {"repr": repr(result)}
    return json.loads(json.dumps(data, default=str))


def _kind_bake(rec: JobRecord, stage: Path) -> tuple[Path, dict]:
    from pipeline.job import bake_asset

    # the asset (root prim, file stem) is named like its output folder: unique per input
    result = bake_asset(rec.input_path, stage, {**rec.settings, "name": rec.name})
    published = [p for p in stage.iterdir() if p.is_dir() and not p.name.startswith(".")]
    if len(published) != 1:
        raise RuntimeError(f"bake_asset published {len(published)} folders, expected one")
    return published[0], _result_to_dict(result)


KIND_FUNCTIONS = {"bake": _kind_bake, "noop": _kind_noop, "sleep": _kind_sleep,
                  "fail": _kind_fail}


def run_kind(rec: JobRecord, stage: Path) -> _Outcome:
    """Run ``rec`` into ``stage``; bad input -> non-transient failure, else transient."""
    try:
        folder, result = KIND_FUNCTIONS[rec.kind](rec, stage)
        (folder / SIDECAR).write_text(json.dumps(
            {"hash": rec.content_hash, "job_id": rec.job_id, "input": rec.input_path,
             "kind": rec.kind, "plantbake": __version__, "finished_at": time.time(),
             "pid": os.getpid()},
            indent=1, sort_keys=True))
        return _Outcome(True, str(folder), result)
    except PlantbakeError as exc:
        return _Outcome(False, reason=exc.line(), transient=bool(exc.transient))
    except MemoryError:
        return _Outcome(False, reason="out of memory", transient=True)
    except Exception as exc:  # noqa: BLE001 - a bug or an environment failure: retry, report
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        return _Outcome(False, reason=f"{type(exc).__name__}: {exc}{where}", transient=True)


# ---- publishing -------------------------------------------------------------------------

def publish(staged: Path, final: Path) -> None:
    """Move a finished folder into place with renames; the final path is never partial."""
    trash_root = final.parent / QUEUE_DIRNAME / "trash"
    for _ in range(5):
        try:
            os.rename(staged, final)
            return
        except OSError:
            if not final.exists():
                raise
        # an older output is in the way: move it aside (atomic), then put the new one in
        trash_root.mkdir(parents=True, exist_ok=True)
        trash = trash_root / f"{final.name}-{uuid.uuid4().hex[:8]}"
        try:
            os.rename(final, trash)
        except FileNotFoundError:
            continue
        try:
            os.rename(staged, final)
            return
        finally:
            shutil.rmtree(trash, ignore_errors=True)
    raise OSError(f"could not publish {final}: keeps being replaced")


def _stage_dir(rec: JobRecord) -> Path:
    root = Path(rec.outdir) / QUEUE_DIRNAME / "stage"
    root.mkdir(parents=True, exist_ok=True)
    for old in root.glob(f"{rec.job_id}-t*"):  # leftovers of earlier (killed) attempts
        shutil.rmtree(old, ignore_errors=True)
    stage = root / f"{rec.job_id}-t{rec.token}-{os.getpid()}"
    stage.mkdir()
    return stage


# ---- running one job --------------------------------------------------------------------

_RELEASED = _Outcome(False, reason="released: worker shutting down")


class JobProcess:
    """A forked child that runs jobs one at a time, sent as JSON lines over a pipe.

    It stays alive for up to ``jobs_per_child`` jobs, so what a bake warms up (OpenCL
    programs, imported libraries, caches) is paid once, not per plant, while a crash still
    takes down only the child: the slot sees the pipe close, records the crash against the
    job and forks a fresh child for the next one. The child never forks, and the slot never
    initialises OpenCL or threads, so forking is safe.
    """

    def __init__(self, jobs_per_child: int = 25):
        self.jobs_per_child = max(1, jobs_per_child)
        self.pid = 0
        self.used = 0
        self._to_child = self._from_child = -1
        self._buf = b""

    def _start(self) -> None:
        r_job, w_job = os.pipe()
        r_res, w_res = os.pipe()
        pid = os.fork()
        if pid == 0:  # child
            code = 0
            try:
                os.close(w_job)
                os.close(r_res)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the slot decides
                _child_loop(r_job, w_res)
            except BaseException:  # noqa: BLE001
                code = 70
            finally:
                os._exit(code)  # never run the slot's cleanup (its DB handles) in the child
        os.close(r_job)
        os.close(w_res)
        self.pid, self.used, self._buf = pid, 0, b""
        self._to_child, self._from_child = w_job, r_res

    def _kill(self) -> None:
        if self.pid:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._reap()

    def _reap(self) -> int:
        """Wait for the child; its wait status. Closes the pipes."""
        _, status = os.waitpid(self.pid, 0)
        for fd in (self._to_child, self._from_child):
            try:
                os.close(fd)
            except OSError:
                pass
        self.pid = 0
        return status

    def close(self) -> None:
        if self.pid:
            os.close(self._to_child)  # EOF: the child leaves its loop
            self._to_child = -1
            self._reap()

    def run(self, rec: JobRecord, stage: Path, renew, config: WorkerConfig,
            stopping=lambda: False) -> _Outcome | None:
        """Run one job while renewing the lease; None if the lease was lost, ``_RELEASED`` if
        the worker was asked to stop (the child is killed either way)."""
        if not self.pid:
            self._start()
        line = json.dumps({"rec": rec.to_dict(), "stage": str(stage)}).encode() + b"\n"
        try:
            view = memoryview(line)
            while view:
                view = view[os.write(self._to_child, view):]
        except BrokenPipeError:
            pass  # the child is gone: reported below as a crash
        self.used += 1
        started = time.monotonic()
        next_beat = started + config.heartbeat_s
        while b"\n" not in self._buf:
            ready, _, _ = select.select([self._from_child], [], [], 0.2)
            if ready:
                chunk = os.read(self._from_child, 1 << 16)
                if not chunk:  # the child died mid-job
                    status = self._reap()
                    if os.WIFSIGNALED(status):
                        sig = signal.Signals(os.WTERMSIG(status)).name
                        return _Outcome(False, reason=f"job process crashed ({sig})")
                    return _Outcome(False, reason="job process exited with code "
                                    f"{os.WEXITSTATUS(status)} and no result")
                self._buf += chunk
                continue
            now = time.monotonic()
            if stopping():
                self._kill()
                return _RELEASED
            if now >= next_beat:
                next_beat = now + config.heartbeat_s
                if not renew():
                    self._kill()
                    return None
            if config.job_timeout_s and now - started > config.job_timeout_s:
                self._kill()
                return _Outcome(False, reason=f"timed out after {config.job_timeout_s:g} s")
        line, _, self._buf = self._buf.partition(b"\n")
        data = json.loads(line)
        if self.used >= self.jobs_per_child:
            self.close()  # bounded reuse: memory a bake leaks never accumulates for long
        return _Outcome(data["ok"], data["staged"], data["result"], data["reason"],
                        data["transient"])


def _child_loop(r_job: int, w_res: int) -> None:
    """In the job process: read job lines, run each, answer with one JSON line each."""
    reader = os.fdopen(r_job, "rb")
    for line in reader:
        msg = json.loads(line)
        out = run_kind(JobRecord(**msg["rec"]), Path(msg["stage"]))
        data = json.dumps({"ok": out.ok, "staged": out.staged, "result": out.result,
                           "reason": out.reason, "transient": out.transient}).encode() + b"\n"
        view = memoryview(data)
        while view:
            view = view[os.write(w_res, view):]


def _run_in_process(rec: JobRecord, stage: Path, renew, config: WorkerConfig,
                    stopping=lambda: False) -> _Outcome | None:
    stop = threading.Event()
    lost = threading.Event()

    def beat():
        while not stop.wait(config.heartbeat_s):
            if not renew():
                lost.set()
                return

    thread = threading.Thread(target=beat, name="heartbeat", daemon=True)
    thread.start()
    try:
        out = run_kind(rec, stage)
    finally:
        stop.set()
        thread.join()
    return None if lost.is_set() else out


class Worker:
    """One worker slot on one queue."""

    def __init__(self, queue: JobQueue, config: WorkerConfig | None = None,
                 worker_id: str | None = None):
        self.queue = queue
        self.config = config or WorkerConfig()
        self.worker_id = worker_id or f"{socket.gethostname()}:{os.getpid()}"
        self.stats = WorkerStats()
        self._stop = False
        self._preloaded: set[str] = set()
        self.job_process = JobProcess(self.config.jobs_per_child)

    def stop(self, *_):
        self._stop = True

    def _preload(self, kind: str) -> None:
        """Import a kind's modules in the slot once, so each forked job starts warm."""
        if kind == "bake" and kind not in self._preloaded:
            import importlib

            # imports only: no OpenCL context or thread may exist in the slot before a fork
            for module in ("pipeline.job", "pipeline.load.dispatch", "pipeline.cleanup.meshlab", "pipeline.plan.effects",
                           "pipeline.transfer.stage", "pipeline.cluster.stage", "pipeline.bake.stage",
                           "pipeline.export.usd_asset"):
                try:
                    importlib.import_module(module)
                except ImportError:
                    pass
        self._preloaded.add(kind)

    def process(self, payload: dict) -> str:
        """Handle one message; returns what happened (for logs and tests)."""
        ledger, cfg = self.queue.ledger, self.config
        rec = ledger.claim(payload["job_id"], payload["token"], self.worker_id, cfg.lease_s)
        if rec is None:
            self.stats.stale += 1
            return "stale"
        self.stats.claimed += 1
        token = rec.token
        if (rec.kind, rec.input_path, rec.name, rec.content_hash, rec.outdir) != (
                payload["kind"], payload["input"], payload["name"], payload["hash"],
                payload["outdir"]):
            ledger.fail(rec.job_id, token, self.worker_id,
                        "message does not match the ledger record; refused")
            self.stats.failed += 1
            return "failed"
        final = Path(rec.outdir) / rec.name
        if output_is_current(final, rec.content_hash):
            ledger.complete(rec.job_id, token, self.worker_id, str(final), {}, cached=True)
            self.stats.cached += 1
            return "cached"

        def renew() -> bool:
            return ledger.heartbeat(rec.job_id, token, self.worker_id, cfg.lease_s)

        log.info("job %s (%s): attempt %d/%d", rec.job_id, rec.name, rec.attempts,
                 rec.max_attempts)
        self._preload(rec.kind)
        t0 = time.monotonic()
        stage = _stage_dir(rec)
        try:
            runner = _run_in_process if cfg.in_process else self.job_process.run
            out = runner(rec, stage, renew, cfg, lambda: self._stop)
            if out is _RELEASED:
                ledger.release(rec.job_id, token, self.worker_id)
                log.info("job %s: released (worker stopping), queued again", rec.job_id)
                return "released"
            if out is None:
                self.stats.lost_lease += 1
                log.warning("job %s: lease lost to another worker; result dropped", rec.job_id)
                return "lost"
            if out.ok:
                staged = Path(out.staged)
                if not output_is_valid(staged):
                    out = _Outcome(False, reason="job finished without a valid output folder")
                elif renew():  # still ours: publish, then record
                    publish(staged, final)
                    ledger.complete(rec.job_id, token, self.worker_id, str(final), out.result)
                    self.stats.done += 1
                    self.stats.job_seconds.append(time.monotonic() - t0)
                    return "done"
                else:
                    self.stats.lost_lease += 1
                    return "lost"
        finally:
            shutil.rmtree(stage, ignore_errors=True)
        if not out.transient:
            ledger.fail(rec.job_id, token, self.worker_id, out.reason, bad_input=True)
            self.stats.failed += 1
            log.error("job %s failed (bad input, not retried): %s", rec.job_id, out.reason)
            return "failed"
        if rec.attempts >= rec.max_attempts:
            ledger.fail(rec.job_id, token, self.worker_id,
                        f"gave up after {rec.attempts} attempts: {out.reason}")
            self.stats.failed += 1
            log.error("job %s failed after %d attempts: %s", rec.job_id, rec.attempts,
                      out.reason)
            return "failed"
        delay = min(cfg.retry_max_s, cfg.retry_base_s * 2 ** (rec.attempts - 1))
        ledger.retry_later(rec.job_id, token, self.worker_id, out.reason, delay)
        self.stats.retried += 1
        log.warning("job %s: %s; retry in %.1f s", rec.job_id, out.reason, delay)
        return "retry"

    def run(self) -> WorkerStats:
        """Loop until stopped, idle (``exit_when_idle``) or ``max_jobs`` jobs were claimed."""
        cfg = self.config
        next_maintenance = 0.0
        idle_sleep = 0.01
        outage = 0.5
        try:
            while not self._stop:
                now = time.monotonic()
                try:
                    if now >= next_maintenance:
                        self.queue.maintain(lost_after_s=max(2.0, cfg.heartbeat_s))
                        next_maintenance = now + min(cfg.heartbeat_s, 2.0)
                    payload = self.queue.receive()
                    outage = 0.5
                except PayloadError as exc:
                    self.stats.rejected += 1
                    log.error("rejected a broker message (not run): %s", exc)
                    continue
                except Exception as exc:  # noqa: BLE001 - broker/ledger outage: wait, retry
                    log.error("queue unavailable (%s: %s); retrying in %.1f s",
                              type(exc).__name__, exc, outage)
                    time.sleep(outage)
                    outage = min(30.0, outage * 2)
                    continue
                if payload is None:
                    if cfg.exit_when_idle and self.queue.ledger.active_count() == 0:
                        break
                    time.sleep(idle_sleep)
                    idle_sleep = min(cfg.idle_poll_s, idle_sleep * 2)
                    continue
                idle_sleep = 0.01
                try:
                    self.process(payload)
                except Exception:  # noqa: BLE001 - keep serving; the lease brings the job back
                    log.exception("job %s: worker error; it runs again after its lease expires",
                                  payload.get("job_id"))
                if cfg.max_jobs is not None and self.stats.claimed >= cfg.max_jobs:
                    break
        finally:
            self.job_process.close()
        return self.stats


def _slot_main(target: str, config: WorkerConfig, index: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides when we stop
    queue = open_queue(target)
    worker = Worker(queue, config, f"{socket.gethostname()}:{os.getpid()}")
    signal.signal(signal.SIGTERM, worker.stop)
    try:
        stats = worker.run()
        log.info("worker slot %d leaves: %s", index, {k: v for k, v in vars(stats).items()
                                                        if k != "job_seconds"})
    finally:
        queue.close()


def run_workers(target: str, concurrency: int = 1, config: WorkerConfig | None = None) -> int:
    """Run ``concurrency`` worker processes on the queue ``target``; returns an exit code."""
    import multiprocessing

    config = config or WorkerConfig()
    if concurrency < 1:
        raise ValueError("concurrency must be >= 1")
    with open_queue(target) as queue:  # fail here, once, on a bad URL or a missing queue
        log.info("worker on %s (%s): %d process(es), lease %g s, heartbeat %g s%s",
                 queue.display_url, queue.engine, concurrency, config.lease_s,
                 config.heartbeat_s, ", in-process" if config.in_process else "")
    if concurrency == 1:
        _slot_main(target, config, 0)
        return 0
    ctx = multiprocessing.get_context("fork")
    procs = [ctx.Process(target=_slot_main, args=(target, config, i), name=f"slot-{i}")
             for i in range(concurrency)]
    for p in procs:
        p.start()

    def forward(signum, _frame):
        for p in procs:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)

    old_int = signal.signal(signal.SIGINT, forward)
    old_term = signal.signal(signal.SIGTERM, forward)
    try:
        for p in procs:
            p.join()
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    return 0 if all(p.exitcode == 0 for p in procs) else 1
