"""How much a job needs, how much this machine has, and how many local workers fit.

A bake's peak memory grows with the plant's triangle count: about 2.1 GB for a 500,000-triangle
plant at the default quality (docs/benchmarks.md, "500k-triangle plant"), of which ~0.3 GB is the
interpreter, libraries and OpenCL runtime. Before a plant is loaded only its file size is
known, so the triangle count is estimated from bytes per triangle measured on the generated
examples (OBJ text ~62-78 bytes per triangle, GLB ~35-47): the estimate errs high.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

#: peak memory of a bake that holds (almost) no geometry, MB
BASE_MB = 300
#: measured: 500k triangles -> ~2,080 MB peak (BASE_MB included)
MB_PER_TRIANGLE = (2080 - BASE_MB) / 500_000
#: file bytes per triangle, low end of what the generated examples measure (estimate errs high)
BYTES_PER_TRIANGLE = {".obj": 60, ".usda": 60, ".ply": 30, ".glb": 35, ".gltf": 35,
                      ".usd": 35, ".usdc": 35, ".usdz": 35}
#: share of the free memory that local workers may plan to use
MEMORY_SHARE = 0.85


def estimate_mem_mb(paths: list[Path]) -> int:
    """Estimated peak memory (MB) of baking the plant whose files are ``paths`` (the input
    first, then its companions: an OBJ's MTL and textures, a glTF's buffers)."""
    main = paths[0]
    per_tri = BYTES_PER_TRIANGLE.get(main.suffix.lower(), 35)
    total = 0
    for p in paths:
        try:
            total += p.stat().st_size
        except OSError:
            pass
    return int(BASE_MB + MB_PER_TRIANGLE * total / per_tri)


def available_mb() -> int:
    """Memory this machine can give jobs now (MemAvailable), MB; total RAM as a fallback."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) // 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // (1 << 20)
    except (ValueError, OSError, AttributeError):
        return 4096


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def default_jobs(mem_needs_mb: list[int], memory_mb: int | None = None) -> tuple[int, str]:
    """(worker count, one line saying why) for jobs needing ``mem_needs_mb`` on this machine:
    one per core, fewer when that many of the largest jobs would not fit in memory, never more
    than there are jobs."""
    cores = cpu_count()
    budget = memory_mb if memory_mb is not None else int(available_mb() * MEMORY_SHARE)
    largest = max(mem_needs_mb, default=BASE_MB)
    by_memory = max(1, budget // max(1, largest))
    n = max(1, min(cores, by_memory, len(mem_needs_mb) or 1))
    why = (f"-j {n}: {cores} core(s), {budget / 1024:.1f} GB for jobs, largest plant needs "
           f"~{largest / 1024:.1f} GB, {len(mem_needs_mb)} to convert")
    return n, why


def parse_memory_gb(value: float | None) -> int | None:
    """``--memory-gb`` as MB (None: no limit given)."""
    if value is None:
        return None
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"--memory-gb must be a positive number, got {value}")
    return int(value * 1024)
