"""Worker slots: claim a job from the ledger, run it in a job process, publish atomically.

One worker *slot* loops: reap expired leases, ``claim`` the next due job that fits the memory
this host has free (one atomic statement on the ledger: nobody else can take it), run it in a
forked job process while renewing the lease (and recording progress) every ``heartbeat_s``,
then publish the staged folder with ``pipeline.publish.publish_dir`` and mark the job done.

Processes die together: a job process asks the kernel (``PR_SET_PDEATHSIG``) to SIGKILL it
when its slot dies, and a slot does the same for its supervisor, so a SIGKILLed worker never
leaves a bake running that would overlap the job's retry. A job process that dies (segfault,
OOM kill) costs one attempt; a slot that dies stops renewing, and any worker re-queues the job
once the lease expires. Bad input (``PlantbakeError`` with ``transient=False``) fails at once;
anything else is retried with exponential backoff until ``max_attempts``, then the job ends
``failed`` - so a poison job never blocks the others. Each slot registers itself in the
ledger (``put_worker``): ``status`` shows what every worker runs.
"""
from __future__ import annotations

import importlib
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from jobs.batch import output_is_current, output_is_valid
from jobs.jobprocess import RELEASED, JobProcess, die_with_parent, run_in_process
from jobs.kinds import Outcome
from jobs.ledger import NO_LIMIT_MB, JobRecord, QueueError
from jobs.payload import PayloadError, validate_payload
from jobs.queue import QUEUE_DIRNAME, JobQueue, open_queue
from pipeline.publish import publish_dir

log = logging.getLogger("plantbake.jobs.worker")

#: modules a bake imports: loaded once in the slot so every forked job process starts warm
BAKE_MODULES = ("pipeline.job", "pipeline.load.dispatch", "pipeline.cleanup.meshlab",
                "pipeline.plan.effects", "pipeline.transfer.stage", "pipeline.cluster.stage",
                "pipeline.bake.stage", "pipeline.export.usd_asset")
#: a worker record not renewed for this long is dropped (status shows it "lost" before that)
WORKER_FORGET_S = 3600.0
#: times a supervisor replaces a slot that was killed before it gives up
MAX_RESPAWNS = 10


@dataclass
class WorkerConfig:
    lease_s: float = 60.0          # a job whose lease is not renewed for this long is re-queued
    heartbeat_s: float = 10.0      # lease renewal period (keep well below lease_s)
    retry_base_s: float = 2.0      # transient failure n waits retry_base_s * 2**(n-1)
    retry_max_s: float = 300.0
    idle_poll_s: float = 0.25      # longest sleep between claims when idle
    exit_when_idle: bool = False   # leave when nothing this host could run is queued/running
    max_jobs: int | None = None    # leave after this many claimed jobs
    in_process: bool = False       # run jobs in the slot itself (heartbeat thread), no fork
    jobs_per_child: int = 25       # jobs one forked job process runs before a fresh one
    job_timeout_s: float | None = None
    memory_mb: int | None = None   # this host's memory for jobs (all slots together)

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
    lost_lease: int = 0
    job_seconds: list = field(default_factory=list)


class MemoryBudget:
    """Memory shared by the slots of one host: each slot books its job's estimate in its own
    cell (so a killed slot's booking is simply cleared by the supervisor)."""

    def __init__(self, total_mb: int | None, slots: int = 1):
        self.total_mb = total_mb
        self.cells = multiprocessing.get_context("fork").Array("q", max(1, slots))
        self.index = 0

    @property
    def limit(self) -> float:
        return NO_LIMIT_MB if self.total_mb is None else self.total_mb

    def claim(self, take):
        """``take(max_mb)`` under the host's lock with what is free; books the job taken."""
        if self.total_mb is None:
            return take(NO_LIMIT_MB)
        lock = self.cells.get_lock()
        locked = lock.acquire(timeout=10)  # a slot killed holding it must not block the rest
        try:
            free = self.total_mb - sum(self.cells[:])
            rec = take(free) if free > 0 else None
            if rec is not None:
                self.cells[self.index] = rec.mem_mb
            return rec
        finally:
            if locked:
                lock.release()

    def release(self) -> None:
        self.cells[self.index] = 0


def clear_stage(rec: JobRecord) -> Path:
    """Remove what earlier (killed) attempts of ``rec`` left in the stage folder; the folder."""
    root = Path(rec.outdir) / QUEUE_DIRNAME / "stage"
    for old in root.glob(f"{rec.job_id}-t*"):
        shutil.rmtree(old, ignore_errors=True)
    return root


def stage_dir(rec: JobRecord) -> Path:
    """A fresh stage folder for this attempt under OUTDIR/.plantbake/stage (same filesystem
    as the outputs, so publishing is a rename); older attempts' leftovers are removed."""
    root = clear_stage(rec)
    root.mkdir(parents=True, exist_ok=True)
    stage = root / f"{rec.job_id}-t{rec.token}-{os.getpid()}"
    stage.mkdir()
    return stage




class Worker:
    """One worker slot on one queue."""

    def __init__(self, queue: JobQueue, config: WorkerConfig | None = None,
                 worker_id: str | None = None, budget: MemoryBudget | None = None):
        self.queue = queue
        self.config = config or WorkerConfig()
        self.worker_id = worker_id or f"{socket.gethostname()}:{os.getpid()}"
        self.budget = budget or MemoryBudget(self.config.memory_mb)
        self.stats = WorkerStats()
        self.exit_code = 0
        self._stop = False
        self._preloaded: set[str] = set()
        self._info = {"host": socket.gethostname(), "pid": os.getpid(),
                      "started_at": time.time(), "memory_mb": self.config.memory_mb,
                      "job_id": "", "name": "", "batch_id": ""}
        self.job_process = JobProcess(self.config.jobs_per_child)

    def stop(self, *_):
        self._stop = True

    def _register(self, **changes) -> None:
        """Tell the ledger what this slot does now (``status`` shows it)."""
        self._info.update(changes, seen_at=time.time())
        self.queue.ledger.put_worker(self.worker_id, self._info)

    def _preload(self, kind: str, renew) -> None:
        """Import a kind's modules in the slot once, so each forked job starts warm (imports
        only: no OpenCL context may exist in the slot before a fork). That can take longer
        than a short lease on a busy machine, so a helper thread renews the lease meanwhile;
        it has ended before the job process is forked."""
        if kind != "bake" or kind in self._preloaded:
            return
        done = threading.Event()

        def beat():
            while not done.wait(self.config.heartbeat_s):
                renew()

        thread = threading.Thread(target=beat, name="preload-heartbeat", daemon=True)
        thread.start()
        try:
            for module in BAKE_MODULES:
                importlib.import_module(module)
        finally:
            done.set()
            thread.join()
        self._preloaded.add(kind)

    def _refuse(self, rec: JobRecord, reason: str) -> str:
        self.queue.ledger.fail(rec.job_id, rec.token, self.worker_id, reason)
        self.stats.rejected += 1
        log.error("job %s refused (not run): %s", rec.job_id, reason)
        return "failed"

    def process(self, rec: JobRecord) -> str:
        """Run one claimed job to its next state; returns what happened (logs and tests)."""
        ledger, cfg = self.queue.ledger, self.config
        self.stats.claimed += 1
        token = rec.token
        if rec.problem:
            return self._refuse(rec, rec.problem)
        try:
            validate_payload(rec.payload())
        except PayloadError as exc:
            return self._refuse(rec, f"invalid job row: {exc}")
        final = Path(rec.outdir) / rec.name
        if output_is_current(final, rec.content_hash):
            # e.g. a worker killed between publishing and recording: its output stands
            clear_stage(rec)
            ledger.complete(rec.job_id, token, self.worker_id, str(final), {}, cached=True)
            self.stats.cached += 1
            return "cached"
        self._register(job_id=rec.job_id, name=rec.name, batch_id=rec.batch_id,
                       job_started_at=time.time())

        def renew(progress: float = 0.0, stage_name: str = "") -> bool:
            self._register()
            return ledger.heartbeat(rec.job_id, token, self.worker_id, cfg.lease_s,
                                    progress, stage_name)

        log.info("job %s (%s): attempt %d/%d", rec.job_id, rec.name, rec.attempts,
                 rec.max_attempts)
        self._preload(rec.kind, renew)
        t0 = time.monotonic()
        stage = stage_dir(rec)
        try:
            runner = run_in_process if cfg.in_process else self.job_process.run
            out = runner(rec, stage, renew, cfg, lambda: self._stop)
            if out is RELEASED:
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
                    out = Outcome(False, reason="job finished without a valid output folder")
                elif renew(1.0, "publish"):  # still ours: publish, then record
                    publish_dir(staged, final)
                    ledger.complete(rec.job_id, token, self.worker_id, str(final), out.result)
                    self.stats.done += 1
                    self.stats.job_seconds.append(time.monotonic() - t0)
                    return "done"
                else:
                    self.stats.lost_lease += 1
                    return "lost"
        finally:
            shutil.rmtree(stage, ignore_errors=True)
            self._register(job_id="", name="", batch_id="")
        return self._settle_failure(rec, out)

    def _settle_failure(self, rec: JobRecord, out: Outcome) -> str:
        ledger, cfg, token = self.queue.ledger, self.config, rec.token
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

    def _claim(self) -> JobRecord | None:
        return self.budget.claim(
            lambda free: self.queue.claim(self.worker_id, self.config.lease_s, free))

    def run(self) -> WorkerStats:
        """Loop until stopped, idle (``exit_when_idle``) or ``max_jobs`` jobs were claimed.
        A queue that is unusable for good (a corrupt file) ends the loop with
        ``exit_code`` 2; an outage (Redis down, database busy) is waited out."""
        cfg = self.config
        next_maintenance = 0.0
        idle_sleep = 0.01
        outage = 0.5
        try:
            while not self._stop:
                now = time.monotonic()
                try:
                    if now >= next_maintenance:
                        for job_id, what in self.queue.ledger.reap():
                            log.warning("job %s: lease expired, %s", job_id, what)
                        self.queue.ledger.forget_workers(WORKER_FORGET_S)
                        self._register()
                        next_maintenance = now + min(cfg.heartbeat_s, 2.0)
                    rec = self._claim()
                    idle = rec is None and cfg.exit_when_idle and not self.queue.ledger.has_work(
                        self.budget.limit)
                    outage = 0.5
                except QueueError as exc:
                    if not exc.transient:
                        log.error("%s", exc.line())
                        self.exit_code = 2
                        break
                    log.error("queue unavailable (%s); retrying in %.1f s", exc.line(), outage)
                    time.sleep(outage)
                    outage = min(30.0, outage * 2)
                    continue
                except Exception as exc:  # noqa: BLE001 - broker/ledger outage: wait, retry
                    log.error("queue unavailable (%s: %s); retrying in %.1f s",
                              type(exc).__name__, exc, outage)
                    time.sleep(outage)
                    outage = min(30.0, outage * 2)
                    continue
                if rec is None:
                    if idle:
                        break
                    time.sleep(idle_sleep)
                    idle_sleep = min(cfg.idle_poll_s, idle_sleep * 2)
                    continue
                idle_sleep = 0.01
                try:
                    self.process(rec)
                except Exception:  # noqa: BLE001 - keep serving; the lease brings the job back
                    log.exception("job %s: worker error; it runs again after its lease expires",
                                  rec.job_id)
                finally:
                    self.budget.release()
                if cfg.max_jobs is not None and self.stats.claimed >= cfg.max_jobs:
                    break
        finally:
            self.job_process.close()
            try:
                self.queue.ledger.drop_worker(self.worker_id)
            except Exception:  # noqa: BLE001 - the queue may be what failed
                pass
        return self.stats


# ---- running slots on this machine ---------------------------------------------------------

def _slot_main(target: str, config: WorkerConfig, budget: MemoryBudget, index: int,
               parent: int | None) -> int:
    if parent is not None:
        die_with_parent(parent)  # a SIGKILLed supervisor takes its slots along
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides when we stop
    budget.index = index
    try:
        queue = open_queue(target)
    except QueueError as exc:
        log.error("%s", exc.line())
        return 2
    worker = Worker(queue, config, f"{socket.gethostname()}:{os.getpid()}", budget)
    signal.signal(signal.SIGTERM, worker.stop)
    if parent is None:  # the only slot, in the worker command itself: Ctrl-C stops politely
        signal.signal(signal.SIGINT, worker.stop)
    try:
        stats = worker.run()
        log.info("worker slot %d leaves: %s", index, {k: v for k, v in vars(stats).items()
                                                        if k != "job_seconds"})
    finally:
        queue.close()
    return worker.exit_code


def _slot_process(target, config, budget, index, parent):
    os._exit(_slot_main(target, config, budget, index, parent))


class LocalWorkers:
    """``n`` worker slots forked on this machine, sharing one memory budget.

    ``start()`` forks them; ``poll()`` replaces a slot that was killed (its memory booking is
    cleared) and says whether any still run; ``stop()`` asks them to release their jobs and
    leave (SIGTERM); ``join()`` waits and returns an exit code (0 when every slot left
    cleanly, 2 when the queue was unusable, else 1).
    """

    def __init__(self, target: str, n: int, config: WorkerConfig):
        if n < 1:
            raise ValueError("concurrency must be >= 1")
        self.target, self.n, self.config = target, n, config
        self.budget = MemoryBudget(config.memory_mb, n)
        self.ctx = multiprocessing.get_context("fork")
        self.procs: list = [None] * n
        self.codes: list[int] = []
        self.respawns = 0
        self.stopping = False

    def _spawn(self, i: int) -> None:
        p = self.ctx.Process(target=_slot_process, name=f"slot-{i}",
                             args=(self.target, self.config, self.budget, i, os.getpid()))
        p.start()
        self.procs[i] = p

    def start(self) -> "LocalWorkers":
        for i in range(self.n):
            self._spawn(i)
        return self

    def poll(self) -> bool:
        alive = False
        for i, p in enumerate(self.procs):
            if p is None:
                continue
            if p.is_alive():
                alive = True
                continue
            p.join()
            self.budget.cells[i] = 0
            self.procs[i] = None
            if p.exitcode is not None and p.exitcode < 0 and not self.stopping \
                    and self.respawns < MAX_RESPAWNS:
                log.warning("worker slot %d was killed (%s); starting a new one", i,
                            signal.Signals(-p.exitcode).name)
                self.respawns += 1
                self._spawn(i)
                alive = True
            else:
                self.codes.append(p.exitcode or 0)
        return alive

    def stop(self) -> None:
        self.stopping = True
        for p in self.procs:
            if p is not None and p.is_alive():
                os.kill(p.pid, signal.SIGTERM)

    def join(self) -> int:
        while self.poll():
            time.sleep(0.1)
        if any(c == 2 for c in self.codes):
            return 2
        return 0 if all(c == 0 for c in self.codes) else 1


def run_workers(target: str, concurrency: int = 1, config: WorkerConfig | None = None) -> int:
    """Run ``concurrency`` worker slots on the queue ``target``; returns an exit code. One
    slot runs in this process; more are forked and supervised (SIGINT/SIGTERM: each releases
    its job and leaves)."""
    config = config or WorkerConfig()
    if concurrency < 1:
        raise ValueError("concurrency must be >= 1")
    with open_queue(target) as queue:  # fail here, once, on a bad URL or a missing queue
        queue.ledger.counts()          # ... or a corrupt queue file
        limit = "" if config.memory_mb is None else f", {config.memory_mb / 1024:.1f} GB"
        log.info("worker on %s (%s): %d process(es), lease %g s, heartbeat %g s%s%s",
                 queue.display_url, queue.engine, concurrency, config.lease_s,
                 config.heartbeat_s, limit, ", in-process" if config.in_process else "")
    if concurrency == 1:
        return _slot_main(target, config, MemoryBudget(config.memory_mb), 0, None)
    workers = LocalWorkers(target, concurrency, config).start()

    def forward(signum, _frame):
        workers.stop()

    old_int = signal.signal(signal.SIGINT, forward)
    old_term = signal.signal(signal.SIGTERM, forward)
    try:
        return workers.join()
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
