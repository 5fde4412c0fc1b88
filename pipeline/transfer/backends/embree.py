"""Embree backend of the transfer (embreex + numpy): the peer of the OpenCL kernels in benchmarks
and tests; both follow the ray rules of pipeline/transfer/rays.py and are held to the oracle
(pipeline/transfer/oracle.py).

embreex has no filter callbacks and tnear is fixed at 0, so alpha-tested leaves and the skipped
source faces are handled by re-casting along the *same line*: an occluded ray gets a closest-hit
query; the hit's t, u, v are recomputed in float64 from the original ray (the alpha lookup then
is the oracle's); when that hit is a skipped face or a cut-out texel, a backward query from
T + TIE_WINDOW finds a coincident card the forward query could not return, and the ray restarts
at o + (T + TIE_WINDOW) d (formed in float64 from the original origin, so the line does not
drift), until it escapes or hits something opaque. Rays are split over ``settings.threads`` threads (EmbreeScene.run
releases the GIL).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pipeline import sh
from pipeline.transfer.backends.base import BounceResult, DirectResult, PointBatch, backend_alpha_test, gather_hits, no_skip
from pipeline.transfer.rays import TMAX, skipped_faces

MAX_RECASTS = 256
TIE_WINDOW = 2e-6  # local units past a rejected hit searched backwards for a coincident card
RAYS_PER_CHUNK = 2_000_000  # direct pass: rays per host chunk (the (n, N, 3) directions, (n, N, C) SH)
BOUNCE_RAYS_PER_CHUNK = 1_000_000  # bounce pass: each ray also gathers K x C floats


def alpha_passes(scene, face, u, v):
    """(n,) bool: hit (face, u, v) lies on a cut-out texel (pipeline/transfer/rays.py alpha rule)."""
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


class EmbreeBackend:
    """TransferBackend (pipeline/transfer/backends/base.py) on embreex; owns its Embree scene."""

    name = "embree"

    def __init__(self, scene, settings, alpha_test: bool | None = None):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.scene = scene
        self.settings = settings
        self.alpha_test = backend_alpha_test(scene, alpha_test)
        t0 = time.perf_counter()
        tri = scene.tri
        cr = np.cross(tri[:, 1].astype(np.float64) - tri[:, 0], tri[:, 2].astype(np.float64) - tri[:, 0])
        self.good = np.nonzero(np.linalg.norm(cr, axis=1) > 0)[0]
        self.es = rtcore_scene.EmbreeScene(robust=True)  # RTC_SCENE_FLAG_ROBUST: no misses next to the origin
        if len(self.good):
            TriangleMesh(self.es, np.ascontiguousarray(tri[self.good], np.float32))
        self.build_seconds = time.perf_counter() - t0

    def device(self) -> str:
        import embreex

        return f"Embree (embreex {getattr(embreex, '__version__', '?')}), {self.settings.threads} threads"

    def _hit64(self, f, o, d):
        """t, u, v of rays (o, d) on faces f, float64 Moller-Trumbore from the *original* origin:
        the alpha lookup and the restart distance then match the oracle's, not Embree's float32."""
        tri = self.scene.tri[f].astype(np.float64)
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        dd = d.astype(np.float64)
        pv = np.cross(dd, e2)
        det = np.einsum("ij,ij->i", e1, pv)
        inv = 1.0 / np.where(det != 0, det, 1.0)
        sv = o.astype(np.float64) - tri[:, 0]
        q = np.cross(sv, e1)
        return (np.einsum("ij,ij->i", e2, q) * inv, np.einsum("ij,ij->i", sv, pv) * inv,
                np.einsum("ij,ij->i", dd, q) * inv)

    def _rejects(self, f, u, v, skip):
        """(n,) bool: hits the ray passes through (skipped faces, cut-out texels)."""
        out = skipped_faces(self.scene.corners, f, skip)
        if self.alpha_test:
            m = (f >= 0) & ~out
            out[m] |= alpha_passes(self.scene, f[m], u[m], v[m])
        return out

    def _query(self, org, d, tfar):
        res = self.es.run(np.ascontiguousarray(org, np.float32), np.ascontiguousarray(d, np.float32),
                          dists=np.asarray(tfar, np.float32), output=True)
        pid = res["primID"]
        return np.where(pid != -1, self.good[np.maximum(pid, 0)], -1)

    def _trace(self, o, d, skip, closest: bool):
        """One thread's rays: occluded (n,) bool, or with closest=True (face, t, u, v) of the
        first opaque hit (face -1 when none). A rejected hit at distance T is followed by a
        backward query from T + TIE_WINDOW (the farthest face in the window: a coincident or
        crossing card the forward query could not return), then the ray goes on from there."""
        n = len(o)
        face = np.full(n, -1, np.int64)
        tt = np.full(n, np.float32(TMAX), np.float32)
        uu = np.zeros(n, np.float32)
        vv = np.zeros(n, np.float32)
        if len(self.good) == 0 or n == 0:
            return (face, tt, uu, vv) if closest else np.zeros(n, bool)
        o = np.ascontiguousarray(o, np.float32)
        d = np.ascontiguousarray(d, np.float32)
        o64, d64 = o.astype(np.float64), d.astype(np.float64)
        occl = np.zeros(n, bool)
        live = np.arange(n)
        if not closest:
            r = self.es.run(o, d, query="OCCLUDED")
            live = np.nonzero(r != -1)[0]
            if not self.alpha_test and not np.any(skip >= 0):
                occl[live] = True
                return occl
        reach = np.zeros(len(live))  # distance along the ray reached so far (float64)

        def stop(rows, f, t, u, v):
            if closest:
                face[rows], tt[rows], uu[rows], vv[rows] = f, t, u, v
            else:
                occl[rows] = True

        for _ in range(MAX_RECASTS):
            if not len(live):
                break
            cur = o64[live] + reach[:, None] * d64[live]
            f = self._query(cur, d[live], TMAX - reach)
            hit = f >= 0
            live, reach, f = live[hit], reach[hit], f[hit]
            t, u, v = self._hit64(f, o[live], d[live])
            rej = self._rejects(f, u, v, skip[live])
            stop(live[~rej], f[~rej], t[~rej], u[~rej], v[~rej])
            live, t, f = live[rej], np.maximum(t[rej], reach[rej]), f[rej]
            if not len(live):
                break
            # the window just past a rejected hit: the farthest face in it, by a backward query
            end = t + TIE_WINDOW
            fb = self._query(o64[live] + end[:, None] * d64[live], -d[live], np.full(len(live), TIE_WINDOW))
            other = (fb >= 0) & (fb != f)
            if other.any():
                rows = np.nonzero(other)[0]
                tb, ub, vb = self._hit64(fb[rows], o[live[rows]], d[live[rows]])
                ok = ~self._rejects(fb[rows], ub, vb, skip[live[rows]])
                stop(live[rows[ok]], fb[rows[ok]], tb[ok], ub[ok], vb[ok])
                keep = np.ones(len(live), bool)
                keep[rows[ok]] = False
                live, end = live[keep], end[keep]
            reach = end
        return (face, tt, uu, vv) if closest else occl

    def _split(self, o, d, skip, closest):
        n = len(o)
        skip = no_skip(n) if skip is None else np.asarray(skip, np.int32).reshape(n, 4)
        threads = max(1, int(self.settings.threads))
        if threads == 1 or n < 4096:
            return self._trace(o, d, skip, closest)
        bounds = np.linspace(0, n, threads + 1).astype(np.int64)
        parts = [(bounds[i], bounds[i + 1]) for i in range(threads)]
        with ThreadPoolExecutor(threads) as ex:
            res = list(ex.map(lambda ab: self._trace(o[ab[0]:ab[1]], d[ab[0]:ab[1]], skip[ab[0]:ab[1]], closest),
                              parts))
        if closest:
            return tuple(np.concatenate([r[i] for r in res]) for i in range(4))
        return np.concatenate(res)

    def occluded(self, origins, dirs, skip=None) -> np.ndarray:
        return self._split(origins, dirs, skip, False)

    def closest(self, origins, dirs, skip=None):
        face, t, u, v = self._split(origins, dirs, skip, True)
        return face, t, u, v

    def _chunk(self, batch: PointBatch, what: str, budget: int):
        """(hemisphere, points, local set) over the batch in launch order, ``budget`` rays a chunk."""
        P = len(batch)
        chunk = max(1, min(int(self.settings.chunk_points), max(1, budget // len(batch.sets.full))))
        for s0 in range(0, P, chunk):
            idx = batch.order[s0:s0 + chunk]
            for hemi, sel, local in batch.groups(idx):
                yield hemi, sel, local
            if self.settings.progress:
                self.settings.progress(min(1.0, (s0 + len(idx)) / P), what)

    @staticmethod
    def _rays(batch, sel, hemi, local):
        orig, dirs = batch.hemisphere(sel, hemi, local)
        N = len(local)
        return np.repeat(orig, N, axis=0), dirs.reshape(-1, 3), np.repeat(batch.skip[sel], N, axis=0), dirs

    def direct(self, batch: PointBatch) -> DirectResult:
        """The same estimator as kernels/transfer.cl transfer_direct."""
        bands = int(self.settings.bands)
        c = bands * bands
        P = len(batch)
        a, b = np.zeros((P, c)), np.zeros((P, c))
        vis = np.zeros((P, 2), np.int64)
        t_trace = 0.0
        for hemi, sel, local in self._chunk(batch, "direct", RAYS_PER_CHUNK):
            N = len(local)
            o, d, sk, dirs = self._rays(batch, sel, hemi, local)
            t0 = time.perf_counter()
            occ = self.occluded(o, d, sk).reshape(len(sel), N)
            t_trace += time.perf_counter() - t0
            y = sh.sh_basis(dirs.astype(np.float64), bands)  # (n, N, C) of the cast direction
            proj = np.einsum("nj,njc->nc", (~occ).astype(np.float64), y) / N
            (a if hemi == 0 else b)[sel] = proj
            vis[sel, hemi] = (~occ).sum(1)
        return DirectResult(a, b, vis, t_trace)

    def bounce(self, batch: PointBatch, prev: np.ndarray, channels: int) -> BounceResult:
        """IA, IB (P, K, C): one interreflection gather from ``prev`` (V, 2, K, C)."""
        K = int(channels)
        c = int(self.settings.bands) ** 2
        prev = np.asarray(prev, np.float64)
        if prev.shape[1] == 1:
            prev = np.concatenate([prev, np.zeros_like(prev)], axis=1)
        if prev.shape[2] != K:
            prev = np.broadcast_to(prev[:, :, :1], prev.shape[:2] + (K, c))
        alb = self.scene.albedo if K == 3 else self.scene.albedo.mean(1, keepdims=True)
        P = len(batch)
        ia, ib = np.zeros((P, K, c)), np.zeros((P, K, c))
        t_trace = 0.0
        for hemi, sel, local in self._chunk(batch, "bounce", BOUNCE_RAYS_PER_CHUNK):
            N = len(local)
            o, d, sk, _ = self._rays(batch, sel, hemi, local)
            t0 = time.perf_counter()
            f, _, u, v = self.closest(o, d, sk)
            t_trace += time.perf_counter() - t0
            s = gather_hits(self.scene, prev, f, u, v, d, alb).reshape(len(sel), N, K, c).sum(1) / N
            (ia if hemi == 0 else ib)[sel] = s
        return BounceResult(ia, ib, t_trace)
