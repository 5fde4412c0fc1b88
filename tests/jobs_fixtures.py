"""Fixtures and helpers for the jobs tests: a real redis-server, worker processes, libraries.

Import the fixtures into a test module (``from jobs_fixtures import redis_server``).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REDIS_PASSWORD = "pw-s3cr3t-Zq9"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def redis_server(tmp_path_factory):
    """A real redis-server on 127.0.0.1 and a free port, with a password; yields its URL.

    Started with ``--save "" --appendonly no --dir <tmp>``, polled with PING, stopped in a
    finally. Skips only when redis-server is not installed (``.ci/run`` installs it).
    """
    exe = shutil.which("redis-server")
    if exe is None:
        pytest.skip("redis-server is not installed (apt-get install redis-server)")
    import redis

    workdir = tmp_path_factory.mktemp("redis")
    for _ in range(3):  # a free port can be taken between probe and bind: retry
        port = _free_port()
        proc = subprocess.Popen(
            [exe, "--bind", "127.0.0.1", "--port", str(port), "--save", "", "--appendonly",
             "no", "--dir", str(workdir), "--requirepass", REDIS_PASSWORD],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        url = f"redis://:{REDIS_PASSWORD}@127.0.0.1:{port}/0"
        try:
            client = redis.Redis.from_url(url, socket_connect_timeout=0.5)
            deadline = time.monotonic() + 10
            while True:
                if proc.poll() is not None:
                    break
                try:
                    client.ping()
                    break
                except redis.RedisError:
                    if time.monotonic() > deadline:
                        raise RuntimeError("redis-server did not answer PING in 10 s")
                    time.sleep(0.05)
            if proc.poll() is not None:
                continue
            client.close()
            yield url
            return
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    pytest.fail("could not start redis-server on a free port")


# ---- processes ----------------------------------------------------------------------------

def plantbake(*args: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
    """Run the plantbake CLI in a subprocess and return the completed process."""
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"plantbake {' '.join(map(str, args))} exited {proc.returncode}:\n"
                             f"{proc.stdout}\n{proc.stderr}")
    return proc


def start_worker(queue: str, *extra: str, log_path: Path | None = None) -> subprocess.Popen:
    """A `plantbake worker` in its own process group (so a test can SIGKILL the group)."""
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL
    try:
        return subprocess.Popen([sys.executable, "-m", "pipeline.cli", "worker", "--queue",
                                 str(queue), *map(str, extra)], stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    finally:
        if log_path:
            out.close()


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the worker's whole process group (slots and job children), then reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(10)


def stop_all(procs) -> None:
    for p in procs:
        if p.poll() is None:
            kill_group(p)


def status_json(queue: str, batch: str | None = None) -> dict:
    args = ["status", "--queue", queue, "--json"] + (["--batch", batch] if batch else [])
    return json.loads(plantbake(*args).stdout)


def wait_until(predicate, timeout: float, poll: float = 0.1, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


# ---- libraries ----------------------------------------------------------------------------

def dummy_library(root: Path, n: int, nested: bool = True) -> Path:
    """``n`` small distinct plant-named files (for the noop/sleep kinds, never parsed)."""
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        sub = root / (f"group{i % 3}" if nested else "")
        sub.mkdir(parents=True, exist_ok=True)
        (sub / f"plant{i:03d}.obj").write_text(f"# dummy plant {i}\nv 0 0 {i}\n")
    return root


def bake_available() -> str | None:
    """None when the full bake chain imports, else why not (for skip reasons)."""
    try:
        import pipeline.bake.stage  # noqa: F401
        import pipeline.cleanup.meshlab  # noqa: F401
        import pipeline.cluster.stage  # noqa: F401
        import pipeline.examples.generate  # noqa: F401
        import pipeline.export.usd_asset  # noqa: F401
        import pipeline.job  # noqa: F401
        import pipeline.transfer.stage  # noqa: F401
    except ImportError as exc:
        return f"bake chain not available yet: {exc}"
    return None


#: a real but small bake (draft, few samples, small atlas) to keep the tests quick
TINY_BAKE = {"quality": "draft", "force": {"samples": 64},
             "bake": {"target_texels": 1 << 14, "max_atlas_size": 256, "supersample": 1,
                      "mip_levels": 2}}


def tiny_settings(folder: Path) -> Path:
    path = folder / "tiny-bake.json"
    path.write_text(json.dumps(TINY_BAKE))
    return path


def plant_library(root: Path, n_good: int, corrupt: bool = True, size: int = 1200) -> Path:
    """``n_good`` generated plants (OBJ and GLB, nested folders) and 3 corrupt files."""
    from pipeline.examples.generate import write_example

    kinds = ("broadleaf", "conifer", "shrub", "grass")
    for i in range(n_good):
        kind = kinds[i % len(kinds)]
        suffix = ".glb" if i % 2 else ".obj"
        write_example(kind, root / kind / f"{kind}_{i:02d}{suffix}", seed=i, size=size)
    if corrupt:
        bad = root / "bad"
        bad.mkdir(parents=True, exist_ok=True)
        (bad / "truncated.glb").write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 7)
        (bad / "garbage.obj").write_bytes(b"\x89not an obj\xff\xfe" * 40)
        (bad / "empty.ply").write_bytes(b"")
    return root
