"""OpenCL backend of the transfer (kernels/transfer.cl): BVH build, scene upload, launches in chunks.

``OpenCLBackend(scene, settings)`` implements pipeline/transfer/backends/base.py's TransferBackend and owns its
BVH and device buffers. The points of one pass are uploaded once, in Morton order, and the kernel
is launched over chunks of them with a global offset (for progress), the results read back once
at the end. Kernel variants come from the table in pipeline/transfer/backends/variants.py; a traversal that
would overflow its stack sets a status flag and the backend raises.
"""
from __future__ import annotations

import time

import numpy as np

from pipeline.transfer.backends import opencl_runtime as opencl
from pipeline.transfer.backends.base import BounceResult, DirectResult, PointBatch, backend_alpha_test, no_skip
from pipeline.transfer.bvh import build_wide_bvh, kernel_layout, traversal_stack_size
from pipeline.transfer.rays import TMAX

LOCAL_SIZE = 8  # work-items per group (PoCL: rays of one point per work-item, 8 best here)
RAY_LOCAL_SIZE = 64  # work-items per group of the explicit-ray kernels (one ray each)
LEAF_SIZE = 8  # triangles per BVH leaf: 8 (two packets) measured ~10 % faster than 4


def _float4(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 4) float32, w = 0: the kernels read points and rays as float4."""
    v = np.asarray(v, np.float32).reshape(-1, 3)
    out = np.zeros((len(v), 4), np.float32)
    out[:, :3] = v
    return out


def _round_up(n: int, k: int = LOCAL_SIZE) -> int:
    return ((n + k - 1) // k) * k


class OpenCLBackend:
    """TransferBackend on the OpenCL kernels; owns the BVH and the scene's device buffers."""

    name = "opencl"

    def __init__(self, scene, settings, alpha_test: bool | None = None):
        self.scene = scene
        self.settings = settings
        self.alpha_test = backend_alpha_test(scene, alpha_test)
        t0 = time.perf_counter()
        self.bvh = build_wide_bvh(scene.tri, leaf_size=LEAF_SIZE)
        self.build_seconds = time.perf_counter() - t0
        fmat = np.asarray(scene.plant.face_material, np.int32)
        tested = scene.mat_info[fmat, 3] != 0 if self.alpha_test else None
        nodes, packets = kernel_layout(self.bvh, scene.tri, tested)
        uv = scene.uv.astype(np.float32) if self.alpha_test else np.zeros((1, 3, 2), np.float32)
        self._scene_args = [opencl.to_device(nodes.reshape(-1)), opencl.to_device(packets.reshape(-1)),
                            opencl.to_device(uv.reshape(-1)), opencl.to_device(fmat),
                            opencl.to_device(scene.mat_info.astype(np.int32).reshape(-1)),
                            opencl.to_device(scene.mat_cutoff.astype(np.float32)),
                            opencl.to_device(scene.alpha.astype(np.uint8)),
                            opencl.to_device(np.asarray(scene.corners, np.int32).reshape(-1))]
        # the float32 corners for the alpha test's double path (kernels/traverse.cl alpha_passes)
        pos = np.ascontiguousarray(scene.tri, np.float32) if self.alpha_test else np.zeros(9, np.float32)
        self._scene_args.append(opencl.to_device(pos.reshape(-1)))
        self.nbytes = int(nodes.nbytes + packets.nbytes + uv.nbytes + pos.nbytes)

    def device(self) -> str:
        return opencl.device_name()

    def variant(self, back: bool, channels: int = 1) -> dict:
        """This scene's kernel variant (names from pipeline/transfer/backends/variants.py VARIANTS)."""
        return {"PB_BANDS": int(self.settings.bands), "PB_STACK": traversal_stack_size(self.bvh.depth),
                "PB_ALPHA_TEST": bool(self.alpha_test), "PB_FP64": bool(self.alpha_test) and opencl.has_fp64(),
                "PB_BACK": bool(back), "PB_CHANNELS": int(channels)}

    def _kernel(self, name, back, channels=1):
        import pyopencl as cl

        return cl.Kernel(opencl.program(self.variant(back, channels)), name)

    @staticmethod
    def _status():
        return opencl.to_device_rw(np.zeros(1, np.int32))

    @staticmethod
    def _check(status) -> None:
        if opencl.read(status, np.int32, (1,))[0]:
            raise RuntimeError("BVH traversal stack overflow (bvh.traversal_stack_size is wrong)")

    def _point_args(self, batch: PointBatch):
        """Point data in launch order (uploaded once per pass) and the sample buffer."""
        o = batch.order
        f4 = np.zeros((len(o), 3, 4), np.float32)
        f4[:, :, :3] = batch.frames[o]
        s = np.concatenate([batch.sets.full, batch.sets.half])
        return [opencl.to_device(_float4(batch.origin_front[o])), opencl.to_device(_float4(batch.origin_back[o])),
                opencl.to_device(f4), opencl.to_device(batch.flags[o].astype(np.int32)),
                opencl.to_device(np.ascontiguousarray(batch.skip[o], np.int32)),
                opencl.to_device(_float4(s)), np.int32(len(batch.sets.full)), np.int32(len(batch.sets.half)),
                np.int32(len(o)), np.float32(TMAX)]

    def _launch(self, knl, P, what):
        """Run ``knl`` over P points in chunks (global offset); returns kernel seconds."""
        import pyopencl as cl

        _, queue = opencl.context_queue()
        chunk = _round_up(max(int(self.settings.chunk_points), LOCAL_SIZE))
        t0 = time.perf_counter()
        for s0 in range(0, P, chunk):
            n = min(chunk, P - s0)
            cl.enqueue_nd_range_kernel(queue, knl, (_round_up(n),), (LOCAL_SIZE,), global_work_offset=(s0,))
            if self.settings.progress:
                queue.finish()
                self.settings.progress(min(1.0, (s0 + n) / P), what)
        queue.finish()
        return time.perf_counter() - t0

    def direct(self, batch: PointBatch) -> DirectResult:
        """A (P, C), B (P, C) float64 and vis (P, 2) int: see pipeline/transfer/stage.py."""
        c = int(self.settings.bands) ** 2
        P = len(batch)
        a, b = np.zeros((P, c)), np.zeros((P, c))
        vis = np.zeros((P, 2), np.int64)
        if P == 0:
            return DirectResult(a, b, vis, 0.0)
        knl = self._kernel("transfer_direct", bool(np.any(batch.flags & 2)))
        oa, ob, ov = opencl.empty(P * c * 4), opencl.empty(P * c * 4), opencl.empty(P * 8)
        status = self._status()
        args = self._point_args(batch)
        knl.set_args(*self._scene_args, *args, oa, ob, ov, status)
        secs = self._launch(knl, P, "direct")
        self._check(status)
        o = batch.order
        a[o] = opencl.read(oa, np.float32, (P, c))
        b[o] = opencl.read(ob, np.float32, (P, c))
        vis[o] = opencl.read(ov, np.int32, (P, 2))
        return DirectResult(a, b, vis, secs)

    def bounce(self, batch: PointBatch, prev: np.ndarray, channels: int) -> BounceResult:
        """IA, IB (P, K, C) float64: one interreflection gather from ``prev`` (V, 2, K, C)."""
        K = int(channels)
        c = int(self.settings.bands) ** 2
        P = len(batch)
        ia, ib = np.zeros((P, K, c)), np.zeros((P, K, c))
        if P == 0:
            return BounceResult(ia, ib, 0.0)
        knl = self._kernel("transfer_bounce", bool(np.any(batch.flags & 2)), K)
        prev = np.ascontiguousarray(prev, np.float32)
        if prev.shape[1] == 1:
            prev = np.concatenate([prev, np.zeros_like(prev)], axis=1)
        if prev.shape[2] != K:
            prev = np.ascontiguousarray(np.broadcast_to(prev[:, :, :1], prev.shape[:2] + (K, c)))
        sc = self.scene
        alb = np.zeros((len(sc.albedo), 4), np.float32)
        alb[:, :3] = sc.albedo
        if K == 1:
            alb[:, 0] = sc.albedo.mean(1)
        ng = np.zeros((sc.plant.n_faces, 4), np.float32)
        ng[:, :3] = sc.face_normal
        extra = [opencl.to_device(np.asarray(sc.plant.faces, np.int32).reshape(-1)), opencl.to_device(ng),
                 opencl.to_device(sc.face_back.astype(np.uint8)), opencl.to_device(alb),
                 opencl.to_device(prev.reshape(-1))]
        oa, ob = opencl.empty(P * K * c * 4), opencl.empty(P * K * c * 4)
        status = self._status()
        args = self._point_args(batch)
        knl.set_args(*self._scene_args, *args, *extra, oa, ob, status)
        secs = self._launch(knl, P, "bounce")
        self._check(status)
        o = batch.order
        ia[o] = opencl.read(oa, np.float32, (P, K, c))
        ib[o] = opencl.read(ob, np.float32, (P, K, c))
        return BounceResult(ia, ib, secs)

    def _rays(self, name, origins, dirs, skip, outs):
        """Explicit rays through kernel ``name``; returns kernel seconds."""
        import pyopencl as cl

        _, queue = opencl.context_queue()
        n = len(origins)
        skip = no_skip(n) if skip is None else np.ascontiguousarray(skip, np.int32).reshape(n, 4)
        bufs = [opencl.to_device(_float4(origins)), opencl.to_device(_float4(dirs)), opencl.to_device(skip)]
        status = self._status()
        knl = self._kernel(name, False)
        knl.set_args(*self._scene_args, *bufs, np.int32(n), np.float32(TMAX), *outs, status)
        t0 = time.perf_counter()
        cl.enqueue_nd_range_kernel(queue, knl, (_round_up(max(n, 1), RAY_LOCAL_SIZE),), (RAY_LOCAL_SIZE,))
        queue.finish()
        secs = time.perf_counter() - t0
        self._check(status)
        return secs

    def occluded(self, origins, dirs, skip=None) -> np.ndarray:
        """(N,) bool occluded for explicit local-frame rays (benchmarks, oracle comparison)."""
        n = len(origins)
        out = opencl.empty(n)
        self._rays("occlusion_rays", origins, dirs, skip, [out])
        return opencl.read(out, np.uint8, (n,)).astype(bool)

    def closest(self, origins, dirs, skip=None):
        """Closest hits of explicit local-frame rays: face (N,) int (-1 none), t, u, v (N,) float32."""
        n = len(origins)
        prim, tuv = opencl.empty(4 * n), opencl.empty(16 * n)
        self._rays("closest_rays", origins, dirs, skip, [prim, tuv])
        h = opencl.read(tuv, np.float32, (n, 4))
        return opencl.read(prim, np.int32, (n,)), h[:, 0], h[:, 1], h[:, 2]
