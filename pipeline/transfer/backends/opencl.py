"""OpenCL backend of the transfer (kernels/transfer.cl): scene upload, launches in point chunks.

Same interface as pipeline/transfer_embree.py: ``direct(...) -> (A, B, vis)`` and
``bounce(...) -> (IA, IB)``; see pipeline/transfer.py for what they estimate.

The scene (BVH nodes, triangle packets, UVs, alpha masks) is uploaded once per scene; the points
of one pass are uploaded once, in Morton order, and the kernel is launched over chunks of them
with a global offset (for progress), the results read back once at the end.
"""
from __future__ import annotations

import time

import numpy as np

from pipeline.transfer.backends import opencl_runtime as opencl

LOCAL_SIZE = 8  # work-items per group (PoCL: rays of one point per work-item, 8 best here)
BUILD_FLAGS = ("-cl-mad-enable",)


def scene_buffers(scene) -> dict:
    """Device buffers of the scene (uploaded once, cached on the scene)."""
    bufs = getattr(scene, "_cl_buffers", None)
    if bufs is not None:
        return bufs
    from pipeline.transfer.bvh import kernel_layout

    fmat = np.asarray(scene.plant.face_material, np.int32)
    tested = scene.mat_info[fmat, 3] != 0 if scene.any_alpha else None
    nodes, packets = kernel_layout(scene.bvh, scene.tri, tested)
    uv = scene.uv.astype(np.float32) if scene.any_alpha else np.zeros((1, 3, 2), np.float32)
    bufs = {
        "nodes": opencl.to_device(nodes.reshape(-1)),
        "packets": opencl.to_device(packets.reshape(-1)),
        "tri_uv": opencl.to_device(uv.reshape(-1)),
        "face_mat": opencl.to_device(fmat),
        "mat_info": opencl.to_device(scene.mat_info.astype(np.int32).reshape(-1)),
        "mat_cutoff": opencl.to_device(scene.mat_cutoff.astype(np.float32)),
        "alpha": opencl.to_device(scene.alpha.astype(np.uint8)),
        "nbytes": int(nodes.nbytes + packets.nbytes + uv.nbytes),
    }
    scene._cl_buffers = bufs
    return bufs


def scene_args(scene):
    b = scene_buffers(scene)
    return [b["nodes"], b["packets"], b["tri_uv"], b["face_mat"], b["mat_info"], b["mat_cutoff"], b["alpha"]]


def defines(scene, settings, back: bool, channels: int = 1) -> dict:
    return {
        "PB_BANDS": int(settings.bands),
        "PB_STACK": 7 * int(scene.bvh.depth) + 9,
        "PB_ALPHA_TEST": bool(scene.any_alpha),
        "PB_SHADOWING": bool(settings.shadowing),
        "PB_BACK": bool(back),
        "PB_CHANNELS": int(channels),
    }


def _kernel(name, scene, settings, back, channels=1):
    import pyopencl as cl

    prg = opencl.program(defines(scene, settings, back, channels), BUILD_FLAGS)
    return cl.Kernel(prg, name)


def _point_buffers(lpos, frames, flags, src, order):
    """Point data in launch order (uploaded once per pass)."""
    p4 = np.zeros((len(order), 4), np.float32)
    p4[:, :3] = lpos[order]
    f4 = np.zeros((len(order), 3, 4), np.float32)
    f4[:, :, :3] = frames[order]
    return [opencl.to_device(p4), opencl.to_device(f4), opencl.to_device(flags[order].astype(np.int32)),
            opencl.to_device(src[order].astype(np.int32))]


def _samples_buffer(sets):
    """One buffer: the full set, then the half set (kernels/transfer.cl sample_range)."""
    s = np.concatenate([sets.full, sets.half])
    s4 = np.zeros((len(s), 4), np.float32)
    s4[:, :3] = s
    return opencl.to_device(s4), np.int32(len(sets.full)), np.int32(len(sets.half))


def _round_up(n: int, k: int | None = None) -> int:
    k = LOCAL_SIZE if k is None else k
    return ((n + k - 1) // k) * k


def _launch(knl, P, settings, what):
    """Run ``knl`` over P points in chunks (global offset); returns kernel seconds."""
    import pyopencl as cl

    _, queue = opencl.context_queue()
    chunk = _round_up(max(int(settings.chunk_points), LOCAL_SIZE))
    t0 = time.perf_counter()
    for s0 in range(0, P, chunk):
        n = min(chunk, P - s0)
        cl.enqueue_nd_range_kernel(queue, knl, (_round_up(n),), (LOCAL_SIZE,), global_work_offset=(s0,))
        if settings.progress:
            queue.finish()
            settings.progress(min(1.0, (s0 + n) / P), what)
    queue.finish()
    return time.perf_counter() - t0


def direct(scene, lpos, frames, flags, src, sets, order, settings):
    """A (P, C), B (P, C) float64 and vis (P, 2) int: see pipeline/transfer.py."""
    back = bool(np.any(flags & 2))
    knl = _kernel("transfer_direct", scene, settings, back)
    c = int(settings.bands) ** 2
    P = len(lpos)
    a = np.zeros((P, c))
    b = np.zeros((P, c))
    vis = np.zeros((P, 2), np.int64)
    if P == 0:
        direct.last_kernel_seconds = 0.0
        return a, b, vis
    sbuf, n_full, n_half = _samples_buffer(sets)
    pbufs = _point_buffers(lpos, frames, flags, src, order)
    oa, ob, ov = opencl.empty(P * c * 4), opencl.empty(P * c * 4), opencl.empty(P * 8)
    knl.set_args(*scene_args(scene), *pbufs, sbuf, n_full, n_half, np.int32(P), np.float32(1.0e4), oa, ob, ov)
    direct.last_kernel_seconds = _launch(knl, P, settings, "direct")
    a[order] = opencl.read(oa, np.float32, (P, c))
    b[order] = opencl.read(ob, np.float32, (P, c))
    vis[order] = opencl.read(ov, np.int32, (P, 2))
    return a, b, vis


def bounce(scene, lpos, frames, flags, src, sets, order, settings, prev, channels):
    """IA, IB (P, K, C) float64: one interreflection gather from ``prev`` (V, 2, K, C)."""
    K = int(channels)
    c = int(settings.bands) ** 2
    knl = _kernel("transfer_bounce", scene, settings, bool(np.any(flags & 2)), K)
    prev = np.ascontiguousarray(prev, np.float32)
    if prev.shape[1] == 1:
        prev = np.concatenate([prev, np.zeros_like(prev)], axis=1)
    if prev.shape[2] != K:
        prev = np.ascontiguousarray(np.broadcast_to(prev[:, :, :1], prev.shape[:2] + (K, c)))
    plant = scene.plant
    alb = np.zeros((len(scene.albedo), 4), np.float32)
    alb[:, :3] = scene.albedo
    if K == 1:
        alb[:, 0] = scene.albedo.mean(1)
    ng = np.zeros((plant.n_faces, 4), np.float32)
    ng[:, :3] = scene.face_normal
    extra = [opencl.to_device(np.asarray(plant.faces, np.int32).reshape(-1)), opencl.to_device(ng),
             opencl.to_device(scene.face_back.astype(np.uint8)),
             opencl.to_device(alb), opencl.to_device(prev.reshape(-1))]
    P = len(lpos)
    ia = np.zeros((P, K, c))
    ib = np.zeros((P, K, c))
    if P == 0:
        return ia, ib
    sbuf, n_full, n_half = _samples_buffer(sets)
    pbufs = _point_buffers(lpos, frames, flags, src, order)
    oa, ob = opencl.empty(P * K * c * 4), opencl.empty(P * K * c * 4)
    knl.set_args(*scene_args(scene), *pbufs, sbuf, n_full, n_half, np.int32(P), np.float32(1.0e4),
                 *extra, oa, ob)
    _launch(knl, P, settings, "bounce")
    ia[order] = opencl.read(oa, np.float32, (P, K, c))
    ib[order] = opencl.read(ob, np.float32, (P, K, c))
    return ia, ib


class _RaySettings:
    bands = 1
    shadowing = True


def _float4(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 4) float32, w = 0: the kernels read rays as float4."""
    out = np.zeros((len(v), 4), np.float32)
    out[:, :3] = v
    return out


def occlusion_rays(scene, origins, dirs, settings=None, local_size=64):
    """(N,) bool occluded for explicit local-frame rays (benchmarks, cross-checks)."""
    import pyopencl as cl

    _, queue = opencl.context_queue()
    knl = _kernel("occlusion_rays", scene, settings or _RaySettings, False)
    n = len(origins)
    o4, d4 = _float4(origins), _float4(dirs)
    out = opencl.empty(n)
    obuf, dbuf = opencl.to_device(o4), opencl.to_device(d4)  # keep references alive while queued
    knl.set_args(*scene_args(scene), obuf, dbuf, np.int32(n), np.float32(1.0e4), out)
    t0 = time.perf_counter()
    cl.enqueue_nd_range_kernel(queue, knl, (_round_up(n, local_size),), (local_size,))
    queue.finish()
    occlusion_rays.last_seconds = time.perf_counter() - t0
    return opencl.read(out, np.uint8, (n,)).astype(bool)


def closest_rays(scene, origins, dirs, settings=None, local_size=64):
    """Closest hits of explicit local-frame rays: face (N,) int (-1 none), t, u, v (N,) float32."""
    import pyopencl as cl

    _, queue = opencl.context_queue()
    knl = _kernel("closest_rays", scene, settings or _RaySettings, False)
    n = len(origins)
    o4, d4 = _float4(origins), _float4(dirs)
    prim, tuv = opencl.empty(4 * n), opencl.empty(16 * n)
    obuf, dbuf = opencl.to_device(o4), opencl.to_device(d4)
    knl.set_args(*scene_args(scene), obuf, dbuf, np.int32(n), np.float32(1.0e4), prim, tuv)
    cl.enqueue_nd_range_kernel(queue, knl, (_round_up(n, local_size),), (local_size,))
    queue.finish()
    h = opencl.read(tuv, np.float32, (n, 4))
    return opencl.read(prim, np.int32, (n,)), h[:, 0], h[:, 1], h[:, 2]
