"""OpenCL backend of the transfer (kernels/transfer.cl): scene upload, launches in point chunks.

Same interface as pipeline/transfer_embree.py: ``direct(...) -> (A, B, vis)`` and
``bounce(...) -> (IA, IB)``; see pipeline/transfer.py for what they estimate.
"""
from __future__ import annotations

import time

import numpy as np

from pipeline import opencl

LOCAL_SIZE = 8


def scene_buffers(scene) -> dict:
    """Device buffers of the scene (uploaded once, cached on the scene)."""
    bufs = getattr(scene, "_cl_buffers", None)
    if bufs is not None:
        return bufs
    bvh = scene.bvh
    order = bvh.prim_order.astype(np.int64)
    tv = scene.tri[order].astype(np.float32)
    tris = np.zeros((len(order), 3, 4), np.float32)
    tris[:, 0, :3] = tv[:, 0]
    tris[:, 1, :3] = tv[:, 1] - tv[:, 0]
    tris[:, 2, :3] = tv[:, 2] - tv[:, 0]
    fmat = np.asarray(scene.plant.face_material, np.int32)
    info = np.stack([order.astype(np.int32), fmat[order]], axis=1).astype(np.int32)
    uv = scene.uv[order].astype(np.float32) if scene.any_alpha else np.zeros((1, 3, 2), np.float32)
    bufs = {
        "nodes": opencl.to_device(bvh.boxes.reshape(-1)),
        "children": opencl.to_device(bvh.children.reshape(-1)),
        "tris": opencl.to_device(tris.reshape(-1)),
        "tri_info": opencl.to_device(info.reshape(-1)),
        "tri_uv": opencl.to_device(uv.reshape(-1)),
        "mat_info": opencl.to_device(scene.mat_info.astype(np.int32).reshape(-1)),
        "mat_cutoff": opencl.to_device(scene.mat_cutoff.astype(np.float32)),
        "alpha": opencl.to_device(scene.alpha.astype(np.uint8)),
    }
    scene._cl_buffers = bufs
    return bufs


def scene_args(scene):
    b = scene_buffers(scene)
    return [b["nodes"], b["children"], b["tris"], b["tri_info"], b["tri_uv"], b["mat_info"],
            b["mat_cutoff"], b["alpha"]]


def defines(scene, settings, back: bool, channels: int = 1) -> dict:
    return {
        "PB_BANDS": int(settings.bands),
        "PB_STACK": 7 * int(scene.bvh.depth) + 9,
        "PB_ALPHA_TEST": bool(scene.any_alpha),
        "PB_SHADOWING": bool(settings.shadowing),
        "PB_BACK": bool(back),
        "PB_CHANNELS": int(channels),
    }


def _point_buffers(lpos, frames, flags, src, idx):
    p4 = np.zeros((len(idx), 4), np.float32)
    p4[:, :3] = lpos[idx]
    f4 = np.zeros((len(idx), 3, 4), np.float32)
    f4[:, :, :3] = frames[idx]
    return (opencl.to_device(p4), opencl.to_device(f4), opencl.to_device(flags[idx].astype(np.int32)),
            opencl.to_device(src[idx].astype(np.int32)))


def _samples_buffer(local_dirs):
    s4 = np.zeros((len(local_dirs), 4), np.float32)
    s4[:, :3] = local_dirs
    return opencl.to_device(s4)


def _global_size(n: int) -> int:
    return ((n + LOCAL_SIZE - 1) // LOCAL_SIZE) * LOCAL_SIZE


def direct(scene, lpos, frames, flags, src, local_dirs, order, settings):
    """A (P, C), B (P, C) float64 and vis (P, 2) int: see pipeline/transfer.py."""
    import pyopencl as cl

    ctx, queue = opencl.context_queue()
    back = bool(np.any(flags & 2))
    prg = opencl.program(defines(scene, settings, back))
    knl = cl.Kernel(prg, "transfer_direct")
    c = int(settings.bands) ** 2
    P = len(lpos)
    a = np.zeros((P, c))
    b = np.zeros((P, c))
    vis = np.zeros((P, 2), np.int64)
    sbuf = _samples_buffer(local_dirs)
    chunk = int(settings.chunk_points)
    sargs = scene_args(scene)
    t_kernel = 0.0
    for s0 in range(0, P, chunk):
        idx = order[s0:s0 + chunk]
        n = len(idx)
        pbuf, fbuf, flbuf, srcbuf = _point_buffers(lpos, frames, flags, src, idx)
        oa, ob, ov = opencl.empty(n * c * 4), opencl.empty(n * c * 4), opencl.empty(n * 8)
        knl.set_args(*sargs, pbuf, fbuf, flbuf, srcbuf, sbuf, np.int32(len(local_dirs)), np.int32(n),
                     np.float32(1.0e4), oa, ob, ov)
        t0 = time.perf_counter()
        cl.enqueue_nd_range_kernel(queue, knl, (_global_size(n),), (LOCAL_SIZE,))
        queue.finish()
        t_kernel += time.perf_counter() - t0
        a[idx] = opencl.read(oa, np.float32, (n, c))
        b[idx] = opencl.read(ob, np.float32, (n, c))
        vis[idx] = opencl.read(ov, np.int32, (n, 2))
        if settings.progress:
            settings.progress(min(1.0, (s0 + n) / P), "direct")
    direct.last_kernel_seconds = t_kernel
    return a, b, vis


def bounce(scene, lpos, frames, flags, src, local_dirs, order, settings, prev, channels):
    """IA, IB (P, K, C) float64: one interreflection gather from ``prev`` (V, 2, K, C)."""
    import pyopencl as cl

    ctx, queue = opencl.context_queue()
    K = int(channels)
    c = int(settings.bands) ** 2
    prg = opencl.program(defines(scene, settings, bool(np.any(flags & 2)), K))
    knl = cl.Kernel(prg, "transfer_bounce")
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
    extra = [opencl.to_device(np.asarray(plant.faces, np.int32).reshape(-1)),
             opencl.to_device(np.asarray(plant.face_material, np.int32)),
             opencl.to_device(scene.face_back.astype(np.uint8)),
             opencl.to_device(alb), opencl.to_device(prev.reshape(-1))]
    P = len(lpos)
    ia = np.zeros((P, K, c))
    ib = np.zeros((P, K, c))
    sbuf = _samples_buffer(local_dirs)
    chunk = int(settings.chunk_points)
    sargs = scene_args(scene)
    for s0 in range(0, P, chunk):
        idx = order[s0:s0 + chunk]
        n = len(idx)
        pbuf, fbuf, flbuf, srcbuf = _point_buffers(lpos, frames, flags, src, idx)
        oa, ob = opencl.empty(n * K * c * 4), opencl.empty(n * K * c * 4)
        knl.set_args(*sargs, pbuf, fbuf, flbuf, srcbuf, sbuf, np.int32(len(local_dirs)), np.int32(n),
                     np.float32(1.0e4), *extra, oa, ob)
        cl.enqueue_nd_range_kernel(queue, knl, (_global_size(n),), (LOCAL_SIZE,))
        queue.finish()
        ia[idx] = opencl.read(oa, np.float32, (n, K, c))
        ib[idx] = opencl.read(ob, np.float32, (n, K, c))
    return ia, ib


def occlusion_rays(scene, origins, dirs, settings=None, local_size=64):
    """(N,) bool occluded for explicit local-frame rays (benchmarks, cross-checks)."""
    import pyopencl as cl

    ctx, queue = opencl.context_queue()

    class _S:
        bands = 1
        shadowing = True

    prg = opencl.program(defines(scene, settings or _S, False))
    knl = cl.Kernel(prg, "occlusion_rays")
    n = len(origins)
    o4 = np.zeros((n, 4), np.float32)
    o4[:, :3] = origins
    d4 = np.zeros((n, 4), np.float32)
    d4[:, :3] = dirs
    out = opencl.empty(n)
    obuf, dbuf = opencl.to_device(o4), opencl.to_device(d4)  # keep references alive while queued
    knl.set_args(*scene_args(scene), obuf, dbuf, np.int32(n), np.float32(1.0e4), out)
    gs = ((n + local_size - 1) // local_size) * local_size
    t0 = time.perf_counter()
    cl.enqueue_nd_range_kernel(queue, knl, (gs,), (local_size,))
    queue.finish()
    occlusion_rays.last_seconds = time.perf_counter() - t0
    return opencl.read(out, np.uint8, (n,)).astype(bool)
