"""``plantbake view`` as a user runs it, under a real X server (Xvfb) with real key presses
(xdotool, XTEST): the window opens, an arrow key orbits and redraws, the frame time it shows is
within 1.5x of the passes' time, and q quits with exit code 0."""
from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time

import pytest

from pipeline.export.usd_asset import ExportSettings, export_asset
from pipeline.model import EffectPlan
from renderer.synthetic import bush


@pytest.fixture(scope="module")
def display():
    for tool in ("Xvfb", "xdotool"):
        assert shutil.which(tool), f"{tool} missing: install the xvfb and xdotool packages (.ci/run does)"
    num = next(n for n in range(90, 200) if not os.path.exists(f"/tmp/.X{n}-lock")
               and not os.path.exists(f"/tmp/.X11-unix/X{n}"))
    x = subprocess.Popen(["Xvfb", f":{num}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(200):
        if os.path.exists(f"/tmp/.X11-unix/X{num}") or x.poll() is not None:
            break
        time.sleep(0.05)
    assert x.poll() is None, "Xvfb did not start"
    yield f":{num}"
    x.terminate()
    x.wait(10)


def _lines(proc, q):
    for line in proc.stdout:
        q.put(line)


def _next_frame(q, timeout, proc=None):
    end, seen = time.monotonic() + timeout, []
    while time.monotonic() < end and not (proc is not None and proc.poll() is not None and q.empty()):
        try:
            line = q.get(timeout=1.0)
        except queue.Empty:
            continue
        if line.startswith("frame "):
            return line
        seen.append(line)
    raise AssertionError(f"no frame reported in {timeout} s; the viewer said: {''.join(seen)[-2000:]}")


def _xdotool(env, *args):
    return subprocess.run(["xdotool", *args], env=env, capture_output=True, text=True, timeout=60)


def test_view_orbits_redraws_and_quits(display, tmp_path):
    pl, tr, cl, bk = bush(30, seed=7)
    asset = export_asset(pl, tr, cl, bk, EffectPlan(), ExportSettings(name="bush"), tmp_path / "bush")
    env = {**os.environ, "DISPLAY": display}
    env.pop("WAYLAND_DISPLAY", None)
    proc = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "view", str(asset), "--log"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    q: queue.Queue = queue.Queue()
    threading.Thread(target=_lines, args=(proc, q), daemon=True).start()
    try:
        first = _next_frame(q, 120, proc)
        assert "az 30 " in first
        found = _xdotool(env, "search", "--sync", "--name", "plantbake view")
        wid = found.stdout.split()[0]
        _xdotool(env, "windowfocus", "--sync", wid)
        frames = []
        for _ in range(2):  # two orbits: the second shows the steady redraw cost
            _xdotool(env, "key", "--clearmodifiers", "Right")
            frames.append(_next_frame(q, 60, proc))
        assert "az 40 " in frames[0] and "az 50 " in frames[1], frames
        m = re.search(r"frame (\d+) ms \(passes (\d+) ms", frames[1])
        frame_ms, passes_ms = int(m.group(1)), int(m.group(2))
        assert 0 < frame_ms <= 1.5 * max(passes_ms, 1), frames[1]
        _xdotool(env, "key", "q")
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
