"""Embree backend of the transfer (embreex + numpy): the reference for tests, the peer in benchmarks.

Same sample set and same float32 rays as the OpenCL kernels (pipeline/transfer.py builds them).
embreex has no filter callbacks and tnear is fixed at 0, so alpha-tested leaves and the skipped
source triangle are handled by re-casting: an occluded ray gets a closest-hit query; when that
hit is the source triangle or a cut-out texel, the ray restarts just past the hit (Wächter-Binder
offset to the far side) until it escapes or hits something opaque. Rays are split over
``settings.threads`` threads (EmbreeScene.run releases the GIL).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline import sh

MAX_RECASTS = 256


def embree_scene(scene):
    """(EmbreeScene, good triangle ids) for the scene (cached on it)."""
    cached = getattr(scene, "_embree", None)
    if cached is not None:
        return cached
    import time

    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    t0 = time.perf_counter()
    tri = scene.tri
    cr = np.cross(tri[:, 1].astype(np.float64) - tri[:, 0], tri[:, 2].astype(np.float64) - tri[:, 0])
    good = np.nonzero(np.linalg.norm(cr, axis=1) > 0)[0]
    es = rtcore_scene.EmbreeScene()
    if len(good):
        TriangleMesh(es, np.ascontiguousarray(tri[good], np.float32))
    scene._embree = (es, good)
    scene.bvh_seconds = time.perf_counter() - t0
    return scene._embree


def _alpha_passes(scene, face, u, v):
    """(n,) bool: hit (face, u, v) lies on a cut-out texel (alpha below the material cutoff)."""
    fmat = np.asarray(scene.plant.face_material, np.int64)[face]
    info = scene.mat_info[fmat]
    tested = info[:, 3] != 0
    out = np.zeros(len(face), bool)
    if not tested.any():
        return out
    uvs = scene.uv[face]  # (n, 3, 2) float32
    w0 = (np.float32(1) - u - v)[:, None]
    uv = w0 * uvs[:, 0] + u[:, None] * uvs[:, 1] + v[:, None] * uvs[:, 2]
    fu = uv[:, 0] - np.floor(uv[:, 0])
    fv = uv[:, 1] - np.floor(uv[:, 1])
    w, h = info[:, 1], info[:, 2]
    col = np.clip((fu * w.astype(np.float32)).astype(np.int64), 0, np.maximum(w - 1, 0))
    row = np.clip(((np.float32(1) - fv) * h.astype(np.float32)).astype(np.int64), 0, np.maximum(h - 1, 0))
    idx = info[:, 0].astype(np.int64) + row * w + col
    a = scene.alpha[np.where(tested, idx, 0)].astype(np.float32) * np.float32(1.0 / 255.0)
    return tested & (a < scene.mat_cutoff[fmat])


def _past_hit(scene, face, u, v, d):
    """Restart points just behind hits: barycentric hit position, offset to the far side."""
    from pipeline.transfer.stage import ray_origins

    tri = scene.tri[face]
    p = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    ng = scene.face_normal[face].astype(np.float32)
    side = np.where(np.sum(ng * d, axis=1) > 0, 1.0, -1.0).astype(np.float32)[:, None]
    return ray_origins(p, ng * side)


def _trace(scene, o, d, src, closest: bool):
    """One thread's rays: occluded (n,) bool, or with closest=True (face, u, v) of the first
    opaque hit (face -1 when none)."""
    es, good = embree_scene(scene)
    n = len(o)
    face = np.full(n, -1, np.int64)
    uu = np.zeros(n, np.float32)
    vv = np.zeros(n, np.float32)
    if len(good) == 0 or n == 0:
        return (face, uu, vv) if closest else np.zeros(n, bool)
    o = np.ascontiguousarray(o, np.float32)
    d = np.ascontiguousarray(d, np.float32)
    occl = np.zeros(n, bool)
    live = np.arange(n)
    if not closest:
        r = es.run(o, d, query="OCCLUDED")
        live = np.nonzero(r != -1)[0]
        if not scene.any_alpha and src is None:
            occl[live] = True
            return occl
    cur_o = o[live]
    for _ in range(MAX_RECASTS):
        if not len(live):
            break
        res = es.run(cur_o, d[live], output=True)
        pid = res["primID"]
        hit = pid != -1
        f = np.where(hit, good[np.maximum(pid, 0)], -1)
        u = res["u"].astype(np.float32)
        v = res["v"].astype(np.float32)
        passes = np.zeros(len(live), bool)
        if src is not None:
            passes |= hit & (f == src[live])
        if scene.any_alpha:
            passes[hit] |= _alpha_passes(scene, f[hit], u[hit], v[hit])
        stop = hit & ~passes
        if closest:
            face[live[stop]] = f[stop]
            uu[live[stop]] = u[stop]
            vv[live[stop]] = v[stop]
        else:
            occl[live[stop]] = True
        again = passes
        if not again.any():
            break
        cur_o = _past_hit(scene, f[again], u[again], v[again], d[live[again]])
        live = live[again]
    return (face, uu, vv) if closest else occl


def trace(scene, o, d, src=None, closest=False, threads=2):
    """Split rays over threads. Returns occluded (n,) or (face, u, v)."""
    n = len(o)
    threads = max(1, int(threads))
    if threads == 1 or n < 4096:
        return _trace(scene, o, d, src, closest)
    embree_scene(scene)
    bounds = np.linspace(0, n, threads + 1).astype(np.int64)
    parts = [(bounds[i], bounds[i + 1]) for i in range(threads)]
    with ThreadPoolExecutor(threads) as ex:
        res = list(ex.map(lambda ab: _trace(scene, o[ab[0]:ab[1]], d[ab[0]:ab[1]],
                                            None if src is None else src[ab[0]:ab[1]], closest), parts))
    if closest:
        return tuple(np.concatenate([r[i] for r in res]) for i in range(3))
    return np.concatenate(res)


def _chunk_rays(scene, lpos, frames, idx, local_dirs, hemi):
    from pipeline.transfer.stage import ray_origins, sample_directions

    f32 = frames[idx].astype(np.float32)
    dirs = sample_directions(f32, local_dirs.astype(np.float32))  # (n, N, 3)
    nrm = f32[:, 2]
    if hemi:
        dirs = -dirs
        nrm = -nrm
    orig = ray_origins(lpos[idx], nrm)
    n, N = dirs.shape[:2]
    o = np.repeat(orig, N, axis=0)
    return o, dirs.reshape(-1, 3), dirs


def _groups(idx, flags, sets):
    """(hemisphere, points, local set) of a chunk: one-sided points use the full set, points
    casting both hemispheres the half set (kernels/transfer.cl sample_range)."""
    both = (flags[idx] & 3) == 3
    for hemi in (0, 1):
        on = (flags[idx] & (1 << hemi)) != 0
        for sel, dirs in ((idx[on & ~both], sets.full), (idx[on & both], sets.half)):
            if len(sel):
                yield hemi, sel, dirs


def direct(scene, lpos, frames, flags, src, sets, order, settings):
    """A (P, C), B (P, C), vis (P, 2): the same estimator as the OpenCL kernel."""
    bands = int(settings.bands)
    c = bands * bands
    P = len(lpos)
    a = np.zeros((P, c))
    b = np.zeros((P, c))
    vis = np.zeros((P, 2), np.int64)
    chunk = max(1, min(int(settings.chunk_points), max(1, 2_000_000 // len(sets.full))))
    t_trace = 0.0
    for s0 in range(0, P, chunk):
        idx = order[s0:s0 + chunk]
        for hemi, sel, local_dirs in _groups(idx, flags, sets):
            N = len(local_dirs)
            o, d, dirs = _chunk_rays(scene, lpos, frames, sel, local_dirs, hemi)
            t0 = time.perf_counter()
            occ = trace(scene, o, d, np.repeat(src[sel], N), threads=settings.threads).reshape(len(sel), N)
            t_trace += time.perf_counter() - t0
            v = (~occ).astype(np.float64)
            y = sh.sh_basis(dirs.astype(np.float64), bands)  # (n, N, C) of the cast direction
            proj = np.einsum("nj,njc->nc", v, y) / N
            if hemi == 0:
                a[sel] = proj
            else:
                b[sel] = proj
            vis[sel, hemi] = (~occ).sum(1)
        if settings.progress:
            settings.progress(min(1.0, (s0 + len(idx)) / P), "direct")
    direct.last_kernel_seconds = t_trace
    return a, b, vis


def bounce(scene, lpos, frames, flags, src, sets, order, settings, prev, channels):
    """IA, IB (P, K, C): one interreflection gather from ``prev`` (V, 2, K, C)."""
    K = int(channels)
    c = int(settings.bands) ** 2
    prev = np.asarray(prev, np.float64)
    if prev.shape[1] == 1:
        prev = np.concatenate([prev, np.zeros_like(prev)], axis=1)
    if prev.shape[2] != K:
        prev = np.broadcast_to(prev[:, :, :1], prev.shape[:2] + (K, c))
    faces = np.asarray(scene.plant.faces, np.int64)
    fmat = np.asarray(scene.plant.face_material, np.int64)
    alb = scene.albedo if K == 3 else scene.albedo.mean(1, keepdims=True)
    P = len(lpos)
    ia = np.zeros((P, K, c))
    ib = np.zeros((P, K, c))
    chunk = max(1, min(int(settings.chunk_points), max(1, 1_000_000 // len(sets.full))))
    for s0 in range(0, P, chunk):
        idx = order[s0:s0 + chunk]
        for hemi, sel, local_dirs in _groups(idx, flags, sets):
            N = len(local_dirs)
            o, d, _ = _chunk_rays(scene, lpos, frames, sel, local_dirs, hemi)
            f, u, v = trace(scene, o, d, np.repeat(src[sel], N), closest=True, threads=settings.threads)
            hit = f >= 0
            fh = f[hit]
            ng = scene.face_normal[fh]
            side = (np.sum(ng * d[hit], axis=1) >= 0).astype(np.int64)
            ok = (side == 0) | scene.face_back[fh]
            w = np.stack([1 - u[hit] - v[hit], u[hit], v[hit]], axis=1).astype(np.float64)
            vals = np.einsum("rk,rkqc->rqc", w, prev[faces[fh], side[:, None].repeat(3, 1)])
            vals *= alb[fmat[fh]][:, :, None] * ok[:, None, None]
            contrib = np.zeros((len(sel) * N, K, c))
            contrib[hit] = vals
            s = contrib.reshape(len(sel), N, K, c).sum(1) / N
            if hemi == 0:
                ia[sel] = s
            else:
                ib[sel] = s
    return ia, ib
