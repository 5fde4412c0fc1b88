"""Job processes: a forked child per worker slot that runs jobs sent over a pipe, and the
in-process alternative (``--in-process``); both renew the lease while the job runs.

The child asks the kernel to SIGKILL it when its slot dies (``die_with_parent``: Linux
``PR_SET_PDEATHSIG``), so a SIGKILLed slot never leaves a bake running unsupervised that would
overlap the job's retry (issue 18, item 11).
"""
from __future__ import annotations

import ctypes
import json
import os
import select
import signal
import sys
import threading
import time
from pathlib import Path

from jobs.kinds import Outcome, run_kind
from jobs.ledger import JobRecord

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel SIGKILL this process when its parent dies (Linux ``prctl``); leave at
    once if the parent is already gone (it died between ``fork`` and here)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


RELEASED = Outcome(False, reason="released: worker shutting down")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class JobProcess:
    """A forked child that runs jobs one at a time, sent as JSON lines over a pipe; it answers
    with progress lines ``{"progress": f, "stage": s}`` and one ``{"outcome": {...}}``.

    It stays alive for up to ``jobs_per_child`` jobs, so what a bake warms up (OpenCL
    programs, imported libraries, caches) is paid once, while a crash takes down only the
    child. The slot never initialises OpenCL or threads, so forking is safe.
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
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # child
            code = 0
            try:
                die_with_parent(parent)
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

    def run(self, rec: JobRecord, stage: Path, renew, config,
            stopping=lambda: False) -> Outcome | None:
        """Run one job while renewing the lease; None if the lease was lost, ``RELEASED`` if
        the worker was asked to stop (the child is killed either way)."""
        if not self.pid:
            self._start()
        try:
            _write_all(self._to_child, json.dumps({"rec": rec.to_dict(),
                                                   "stage": str(stage)}).encode() + b"\n")
        except BrokenPipeError:
            pass  # the child is gone: reported below as a crash
        self.used += 1
        started = time.monotonic()
        next_beat = started + config.heartbeat_s
        progress = (0.0, "")
        while True:
            while b"\n" in self._buf:
                line, _, self._buf = self._buf.partition(b"\n")
                data = json.loads(line)
                if "outcome" in data:
                    if self.used >= self.jobs_per_child:
                        self.close()  # bounded reuse: what a bake leaks never piles up
                    return Outcome(**data["outcome"])
                progress = (data["progress"], data["stage"])
            ready, _, _ = select.select([self._from_child], [], [], 0.2)
            if ready:
                chunk = os.read(self._from_child, 1 << 16)
                if not chunk:  # the child died mid-job
                    status = self._reap()
                    if os.WIFSIGNALED(status):
                        sig = signal.Signals(os.WTERMSIG(status)).name
                        return Outcome(False, reason=f"job process crashed ({sig})")
                    return Outcome(False, reason="job process exited with code "
                                   f"{os.WEXITSTATUS(status)} and no result")
                self._buf += chunk  # progress lines arrive often: still renew below
            now = time.monotonic()
            if stopping():
                self._kill()
                return RELEASED
            if now >= next_beat:
                next_beat = now + config.heartbeat_s
                if not renew(*progress):
                    self._kill()
                    return None
            if config.job_timeout_s and now - started > config.job_timeout_s:
                self._kill()
                return Outcome(False, reason=f"timed out after {config.job_timeout_s:g} s")


def _child_loop(r_job: int, w_res: int) -> None:
    """In the job process: read job lines, run each, answer with progress and outcome lines."""
    reader = os.fdopen(r_job, "rb")
    for line in reader:
        msg = json.loads(line)
        last = [-1.0, ""]

        def progress(fraction: float, stage: str) -> None:
            if fraction - last[0] >= 0.01 or stage != last[1]:  # at most ~100 lines a job
                last[:] = [fraction, stage]
                _write_all(w_res, json.dumps({"progress": round(fraction, 4),
                                              "stage": stage}).encode() + b"\n")

        out = run_kind(JobRecord(**msg["rec"]), Path(msg["stage"]), progress)
        _write_all(w_res, json.dumps({"outcome": out.to_dict()}).encode() + b"\n")


def run_in_process(rec: JobRecord, stage: Path, renew, config,
                    stopping=lambda: False) -> Outcome | None:
    stop = threading.Event()
    lost = threading.Event()
    progress = [0.0, ""]

    def beat():
        while not stop.wait(config.heartbeat_s):
            if not renew(*progress):
                lost.set()
                return

    def report(fraction, stage_name):
        progress[:] = [round(fraction, 4), stage_name]

    thread = threading.Thread(target=beat, name="heartbeat", daemon=True)
    thread.start()
    try:
        out = run_kind(rec, stage, report)
    finally:
        stop.set()
        thread.join()
    return None if lost.is_set() else out
