"""``plantbake bench queue --kills N``: SIGKILL workers N times during a batch and count what
the queue lost, ran twice or left behind.

A batch of ``jobs`` sleep jobs (``seconds`` each) is queued; a `plantbake worker -c 2` (its own
process group) is started and SIGKILLed, whole group, at a random moment, N times; then one
worker finishes the batch. Counted: jobs not done (lost), outputs published twice or missing,
attempts beyond one per job (the re-runs a kill costs), stage leftovers, and processes of a
killed worker still alive after its kill (orphans).
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from jobs.queue import open_queue

LEASE = ("--lease", "1.5", "--heartbeat", "0.3", "--retry-delay", "0.1")


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", *args]


def _family(pid: int) -> list[int]:
    todo, seen = [pid], []
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            seen += kids
            todo += kids
    return seen


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def kill_run(tmp: Path, target: str | None, kills: int, jobs: int = 24,
             seconds: float = 0.4, seed: int = 7) -> dict:
    """Run the kill experiment on ``target`` (None: the embedded queue in the OUTDIR)."""
    rng = random.Random(seed)
    lib, out = tmp / "lib", tmp / "out"
    lib.mkdir(parents=True)
    for i in range(jobs):
        (lib / f"k{i:03d}.obj").write_text(f"v 0 0 {i}\n")
    queue_target = target or str(out)
    subprocess.run(_cli("batch", str(lib), "-o", str(out), "--no-work", "--kind", "sleep",
                        "--set", f"seconds={seconds}", "--max-attempts", str(kills + 3))
                   + (["--queue", target] if target else []), check=True, capture_output=True)
    orphans = 0
    t0 = time.perf_counter()
    for _ in range(kills):
        w = subprocess.Popen(_cli("worker", "--queue", queue_target, "-c", "2", *LEASE),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        time.sleep(rng.uniform(0.8, 2.0))
        family = _family(w.pid)
        os.kill(w.pid, signal.SIGKILL)            # the supervisor only: the kernel does the rest
        w.wait(10)
        time.sleep(0.5)
        orphans += sum(_alive(p) for p in family)
        for p in family:                          # never leave one behind, even when counted
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    subprocess.run(_cli("worker", "--queue", queue_target, "-c", "2", "--burst", *LEASE),
                   check=True, capture_output=True, timeout=600)
    seconds_total = time.perf_counter() - t0
    with open_queue(queue_target) as queue:
        recs = queue.ledger.jobs()
    published = [p for p in out.iterdir() if not p.name.startswith(".")]
    stage = out / ".plantbake" / "stage"
    return {"jobs": jobs, "kills": kills, "done": sum(r.state == "done" for r in recs),
            "lost": sum(r.state != "done" for r in recs),
            "published": len(published), "extra_attempts": sum(r.attempts for r in recs) - jobs,
            "stage_leftovers": len(list(stage.iterdir())) if stage.exists() else 0,
            "orphans": orphans, "seconds": seconds_total}
