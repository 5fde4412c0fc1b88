"""Thin OpenCL launcher: device choice, one context/queue per process, programs cached by options.

Kernel sources live in ``kernels/*.cl`` and are concatenated in a fixed order (common helpers,
traversal, kernels), so no include paths are needed on any driver. Device choice: the env var
``PLANTBAKE_CL_DEVICE`` ("gpu", "cpu" or a substring of the device name) or the first GPU, else
the first CPU device (PoCL's pthread device here); of several candidates, the first whose driver
builds a probe kernel (docs/transfer.md, "When PoCL does not know the CPU").
"""
from __future__ import annotations

import os
import re
import threading
from importlib import resources

import numpy as np

from pipeline.transfer.backends import variants as kernel_variants
from pipeline.errors import PlantbakeError

SOURCES = ("common.cl", "traverse.cl", "transfer.cl")

_lock = threading.Lock()
_state: dict = {}
_programs: dict = {}


def _cl():
    import pyopencl as cl  # imported lazily: the CLI help stays fast

    return cl


def device():
    """The chosen pyopencl Device (cached)."""
    ctx, _ = context_queue()
    return ctx.devices[0]


def context_queue():
    """(Context, CommandQueue) for the chosen device, created once per process."""
    with _lock:
        if "ctx" in _state:
            return _state["ctx"], _state["queue"]
        cl = _cl()
        want = os.environ.get("PLANTBAKE_CL_DEVICE", "").lower()
        try:
            devices = [d for p in cl.get_platforms() for d in p.get_devices()]
        except cl.Error as exc:
            raise PlantbakeError(f"no OpenCL platform: {exc}") from exc
        if not devices:
            raise PlantbakeError("no OpenCL device found (install pyopencl[pocl])")

        def is_gpu(d):
            return bool(d.type & cl.device_type.GPU)

        if want == "gpu":
            pick = [d for d in devices if is_gpu(d)]
        elif want == "cpu":
            pick = [d for d in devices if d.type & cl.device_type.CPU]
        elif want:
            pick = [d for d in devices if want in d.name.lower()]
        else:
            pick = [d for d in devices if is_gpu(d)] or devices
        if not pick:
            raise PlantbakeError(f"no OpenCL device matches PLANTBAKE_CL_DEVICE={want!r}")
        if len(pick) > 1:  # two drivers (PyPI's PoCL beside a newer one): the first that compiles
            # (probed in order and no further: a driver's compiler costs ~300 MB once it starts)
            pick = next(([d] for d in pick if compile_error(cl, d) is None), pick)
        ctx = cl.Context([pick[0]])
        queue = cl.CommandQueue(ctx)
        _state["ctx"], _state["queue"] = ctx, queue
        return ctx, queue


def device_name() -> str:
    d = device()
    return f"{d.name.strip()} ({d.platform.name.strip()}, {d.max_compute_units} CU)"


def has_fp64() -> bool:
    """The chosen device has double precision (cl_khr_fp64) and ``PLANTBAKE_CL_FP64`` is not "0":
    the kernels' alpha test then takes the hit's texel in double (variants.py PB_FP64). The
    variable forces the float32 lookup, for a device whose double rate is a small fraction of
    its float rate, and for the benchmark's comparison (docs/transfer.md)."""
    if os.environ.get("PLANTBAKE_CL_FP64", "").strip() == "0":
        return False
    return "cl_khr_fp64" in device().extensions.split()


def kernel_source() -> str:
    parts = []
    for name in SOURCES:
        parts.append(f"// ---- {name}\n" + resources.files("kernels").joinpath(name).read_text())
    return "\n".join(parts)


def program(defines: dict):
    """Built program of the variant ``defines`` ({'PB_BANDS': 3, ...}, names from the table in
    pipeline/transfer/backends/variants.py), cached per process by its build options."""
    opts = kernel_variants.build_options(**defines)
    with _lock:
        prg = _programs.get(opts)
    if prg is not None:
        return prg
    cl = _cl()
    ctx, _ = context_queue()
    try:
        prg = cl.Program(ctx, kernel_source()).build(options=list(opts))
    except cl.RuntimeError as exc:
        line = _driver_error(ctx.devices[0], exc)
        if line:  # the driver's compiler, not the kernels: say what to do instead
            raise PlantbakeError(line) from exc
        raise RuntimeError(f"OpenCL build failed with {opts}: {exc}") from exc  # a bug: the log
    with _lock:
        _programs[opts] = prg
    return prg


# PoCL before 5.0 hands LLVM's host CPU name to its compiler unchecked; an LLVM older than the CPU
# names it "generic", which x86 clang rejects (PyPI's PoCL 3.0 has LLVM 14: AMD family 26, Zen 5,
# fails so). docs/transfer.md, "When PoCL does not know the CPU".
UNKNOWN_CPU = re.compile(r"unknown target CPU '([^']*)'")


def _driver_error(dev, exc: Exception) -> str | None:
    """``driver_cannot_target``'s line when ``exc`` is a compiler that does not know the CPU."""
    unknown = UNKNOWN_CPU.search(str(exc))
    return driver_cannot_target(dev, unknown.group(1)) if unknown else None


def driver_cannot_target(dev, cpu_name: str) -> str:
    """The one-line error for an OpenCL driver whose compiler does not know this machine's CPU."""
    version = dev.platform.version
    named = re.findall(r"(?:PoCL|LLVM) [0-9][\w.\-]*", version, re.IGNORECASE)
    platform = ", ".join(named) or version.strip()
    return (f"the OpenCL driver ({platform}) cannot compile for this CPU ({dev.name.strip()}: its "
            f"LLVM calls it {cpu_name!r}); use --backend embree, or a PoCL >= 5.0 (`bash .ci/pocl` "
            f"builds one on Debian 12; docs/transfer.md)")


PROBE_KERNEL = "__kernel void probe(__global float *a) { a[get_global_id(0)] = 1.0f; }"


def compile_error(cl, dev) -> str | None:
    """None when ``dev``'s driver builds a trivial kernel, else the one-line reason
    (``driver_cannot_target`` for a compiler that does not know the CPU). ``cl``: pyopencl."""
    try:
        cl.Program(cl.Context([dev]), PROBE_KERNEL).build()
    except Exception as exc:  # noqa: BLE001 - any driver failure is reported, not raised
        lines = [ln for ln in str(exc).splitlines() if ln.strip()]
        return _driver_error(dev, exc) or (
            f"{dev.name.strip()} cannot build a kernel: {lines[0] if lines else type(exc).__name__}")
    return None


def to_device(arr: np.ndarray):
    """Read-only device buffer holding ``arr`` (an empty array becomes a 16-byte dummy)."""
    cl = _cl()
    ctx, _ = context_queue()
    a = np.ascontiguousarray(arr)
    if a.nbytes == 0:
        a = np.zeros(16, np.uint8)
    return cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=a)


def to_device_rw(arr: np.ndarray):
    """Read-write device buffer initialised with ``arr`` (status flags the kernels set)."""
    cl = _cl()
    ctx, _ = context_queue()
    return cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(arr))


def empty(nbytes: int):
    cl = _cl()
    ctx, _ = context_queue()
    return cl.Buffer(ctx, cl.mem_flags.READ_WRITE, size=max(int(nbytes), 16))


def read(buf, dtype, shape) -> np.ndarray:
    cl = _cl()
    _, queue = context_queue()
    out = np.empty(shape, dtype)
    if out.nbytes:
        cl.enqueue_copy(queue, out, buf)
    return out
