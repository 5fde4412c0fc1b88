"""Brute-force ray oracle of the transfer: every ray against every triangle, float64 numpy.

A reimplementation on purpose: it is the independent reference the OpenCL and Embree backends are
tested against, so it shares no traversal, no BVH and no float32 arithmetic with them, only the
ray rules of pipeline/transfer/rays.py (origins, t range, source exclusion, alpha rule).

Rays come per sample point: origins (P, 3), directions (P, N, 3), the point's skipped face and
skipped welded vertex. For one point every triangle is tested: a conservative cull (the
triangle's bounding sphere seen from the origin as a cone; one matrix product per block of
triangles gives the cosines of all N rays against all cone axes) keeps the pairs whose ray can
touch the triangle, then Moller-Trumbore in float64 decides them. The cull is exact (a ray that
hits a triangle passes through its bounding sphere); it only saves the arithmetic.

Besides the answer the oracle records, per ray, why a float32 backend could honestly differ
(``FRAGILE`` bits): a triangle edge, a texel edge of an alpha test, two hits at one t (coincident
or crossing cards), a hit next to the origin, a grazing hit. ``compare`` counts the rays where a
backend disagrees and names the cause of each from these bits ("unexplained" when none is set).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.transfer.rays import RAY_OFFSET, TMAX

# per-ray causes a float32 backend may legitimately decide the other way (bit, name)
EDGE, TEXEL, TIE, ORIGIN, GRAZE = 1, 2, 4, 8, 16
CAUSES = ((EDGE, "triangle edge"), (TEXEL, "alpha at texel edge"), (TIE, "coincident/crossing cards"),
          (ORIGIN, "hit next to the origin"), (GRAZE, "grazing hit"))
BLOCK = 32768  # triangles per cull block


@dataclass(frozen=True)
class Margins:
    """How close to a decision boundary a ray is fragile. The defaults are float32's reach (what
    a backend may decide either way); a conditioning check widens them to a perturbation's."""

    edge: float = 1e-5  # barycentric distance to a triangle edge
    texel: float = 1e-3  # texels: distance of an alpha lookup to a texel edge
    tie_dt: float = 1e-6  # local units: two hits this close in t are one tie
    origin_t: float = 10 * RAY_OFFSET  # hits this close to the origin
    graze_cos: float = 1e-4  # |cos| between ray and triangle normal below which a hit grazes


FLOAT32 = Margins()
# A move of ~1e-6 of the diameter (2e-6 of the half diagonal) shifts a leaf card's barycentrics by
# ~1e-3 (a pine needle's by more) and its texels by ~0.1: margins a few times that
PERTURBATION_1E6 = Margins(edge=5e-3, texel=0.35, tie_dt=1e-5, origin_t=1e-4, graze_cos=2e-3)


@dataclass
class OracleScene:
    """The scene as the oracle reads it (float64): v0, e1, e2, n (F, 3); centre (F, 3), radius
    (F,) bounding spheres; corner ids (F, 3) welded; uv (F, 3, 2); per-face alpha table rows."""

    v0: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    normal: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    good: np.ndarray
    corners: np.ndarray
    uv: np.ndarray
    face_mat: np.ndarray
    mat_info: np.ndarray
    mat_cutoff: np.ndarray
    alpha: np.ndarray


def oracle_scene(scene, corners: np.ndarray) -> OracleScene:
    """From a transfer Scene (pipeline/transfer/stage.py) and its (F, 3) welded corner ids."""
    t = np.asarray(scene.tri, np.float32).astype(np.float64)
    v0, e1, e2 = t[:, 0], t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    cr = np.cross(e1, e2)
    ln = np.linalg.norm(cr, axis=1)
    good = np.all(np.isfinite(t.reshape(len(t), -1)), axis=1) & (ln > 0)
    nrm = np.divide(cr, ln[:, None], out=np.zeros_like(cr), where=ln[:, None] > 0)
    c = t.mean(1)
    r = np.sqrt(((t - c[:, None]) ** 2).sum(2).max(1))
    return OracleScene(v0[good], e1[good], e2[good], nrm[good], c[good], r[good] * (1 + 1e-9) + 1e-12,
                       np.nonzero(good)[0], np.asarray(corners, np.int64)[good], np.asarray(scene.uv)[good],
                       np.asarray(scene.plant.face_material, np.int64)[good], np.asarray(scene.mat_info),
                       np.asarray(scene.mat_cutoff, np.float32), np.asarray(scene.alpha, np.uint8))


@dataclass
class OracleHits:
    """Per ray (P, N): occluded (any opaque hit), face (closest opaque hit, original id, -1 none),
    t, u, v of that hit, fragile (bits of CAUSES)."""

    occluded: np.ndarray
    face: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    fragile: np.ndarray


def _candidates(os_: OracleScene, o: np.ndarray, d: np.ndarray):
    """(ray, local triangle) pairs whose ray meets the triangle's bounding sphere ahead of o."""
    rays, tris = [], []
    for b0 in range(0, len(os_.centre), BLOCK):
        rel = os_.centre[b0:b0 + BLOCK] - o
        dist = np.linalg.norm(rel, axis=1)
        r = os_.radius[b0:b0 + BLOCK]
        inside = dist <= r
        axis = rel / np.where(dist > 0, dist, 1.0)[:, None]
        sin_a = np.where(inside, 1.0, r / np.where(dist > 0, dist, 1.0))
        cos_thr = np.where(inside, -2.0, np.sqrt(np.maximum(0.0, 1.0 - sin_a ** 2)) - 1e-12)
        hit = (d @ axis.T) >= cos_thr[None, :]
        ri, ti = np.nonzero(hit)
        rays.append(ri)
        tris.append(ti + b0)
    return np.concatenate(rays), np.concatenate(tris)


def _texel(os_: OracleScene, k: np.ndarray, u: np.ndarray, v: np.ndarray, margin: float):
    """Alpha rule of pipeline/transfer/rays.py for local triangles k at (u, v): (passes, near texel edge)."""
    fm = os_.face_mat[k]
    info = os_.mat_info[fm]
    tested = info[:, 3] != 0
    uvs = os_.uv[k].astype(np.float64)
    w0 = 1.0 - u - v
    uv = w0[:, None] * uvs[:, 0] + u[:, None] * uvs[:, 1] + v[:, None] * uvs[:, 2]
    fu, fv = uv[:, 0] - np.floor(uv[:, 0]), uv[:, 1] - np.floor(uv[:, 1])
    w, h = info[:, 1].astype(np.float64), info[:, 2].astype(np.float64)
    x, y = fu * w, (1.0 - fv) * h
    col = np.clip(np.floor(x).astype(np.int64), 0, np.maximum(info[:, 1] - 1, 0))
    row = np.clip(np.floor(y).astype(np.int64), 0, np.maximum(info[:, 2] - 1, 0))
    wi, hi = info[:, 1].astype(np.int64), info[:, 2].astype(np.int64)

    def cut(c, r):  # the alpha rule at texel (c, r); neighbours wrap like the uv does
        c = np.mod(c, np.maximum(wi, 1))
        r = np.mod(r, np.maximum(hi, 1))
        a = os_.alpha[np.where(tested, info[:, 0].astype(np.int64) + r * wi + c, 0)].astype(np.float32)
        return tested & (a * np.float32(1.0 / 255.0) < os_.mat_cutoff[fm])

    passes = cut(col, row)
    # fragile: within ``margin`` texels of a texel edge across which the alpha decision changes
    fx, fy = x - np.floor(x), y - np.floor(y)
    dc = np.where(fx < margin, -1, np.where(fx > 1 - margin, 1, 0))
    dr = np.where(fy < margin, -1, np.where(fy > 1 - margin, 1, 0))
    near = np.zeros(len(k), bool)
    for sc_, sr in ((1, 0), (0, 1), (1, 1)):
        m = tested & (((dc != 0) | (sc_ == 0)) & ((dr != 0) | (sr == 0)))
        if m.any():
            near[m] |= cut(col + sc_ * dc, row + sr * dr)[m] != passes[m]
    return passes, near


def trace_point(os_: OracleScene, o: np.ndarray, d: np.ndarray, skip: np.ndarray, margins: Margins = FLOAT32):
    """One point: origin (3,), directions (N, 3), skip rule (4,) (pipeline/transfer/rays.py) ->
    (occluded, face, t, u, v, fragile), each (N,)."""
    o = np.asarray(o, np.float32).astype(np.float64)
    d = np.asarray(d, np.float32).astype(np.float64)
    n = len(d)
    face = np.full(n, -1, np.int64)
    tt = np.full(n, np.inf)
    uu = np.zeros(n)
    vv = np.zeros(n)
    fragile = np.zeros(n, np.int64)
    ri, k = _candidates(os_, o, d)
    sk = np.asarray(skip, np.int64)
    keep = os_.good[k] != sk[0]
    if sk[1] >= 0:
        ring = np.any(os_.corners[k] == sk[1], axis=1)
        if sk[2] >= 0:
            ring &= np.any(os_.corners[k] == sk[2], axis=1)
        keep &= ~ring
    ri, k = ri[keep], k[keep]
    dr = d[ri]
    e1, e2 = os_.e1[k], os_.e2[k]
    pv = np.cross(dr, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    inv = 1.0 / np.where(det != 0, det, 1.0)
    s = o - os_.v0[k]
    u = np.einsum("ij,ij->i", s, pv) * inv
    q = np.cross(s, e1)
    v = np.einsum("ij,ij->i", dr, q) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    margin = np.minimum(np.minimum(u, v), 1.0 - u - v)
    live = (det != 0) & (t > 0) & (t < TMAX)
    on = live & (margin >= 0)
    near_edge = live & (np.abs(margin) < margins.edge)
    passes = np.zeros(len(k), bool)
    near_texel = np.zeros(len(k), bool)
    if on.any():
        passes[on], near_texel[on] = _texel(os_, k[on], u[on], v[on], margins.texel)
    opaque = on & ~passes
    # closest opaque hit per ray (smallest t, then smallest face id)
    if opaque.any():
        sel = np.nonzero(opaque)[0]
        order = np.lexsort((os_.good[k[sel]], t[sel], ri[sel]))
        sel = sel[order]
        first = np.ones(len(sel), bool)
        first[1:] = ri[sel[1:]] != ri[sel[:-1]]
        best = sel[first]
        face[ri[best]] = os_.good[k[best]]
        tt[ri[best]] = t[best]
        uu[ri[best]] = u[best]
        vv[ri[best]] = v[best]
    # fragility: only what lies before (or at) the decisive hit can change the answer
    before = live & (t <= tt[ri] + margins.tie_dt)
    graze = np.abs(np.einsum("ij,ij->i", dr, os_.normal[k])) < margins.graze_cos
    for bit, cond in ((EDGE, near_edge), (TEXEL, near_texel & on), (ORIGIN, (on | near_edge) & (t < margins.origin_t)),
                      (GRAZE, (on | near_edge) & graze)):
        m = before & cond
        if m.any():
            np.bitwise_or.at(fragile, ri[m], bit)
    # ties: another hit on the ray within TIE_DT of the decisive one
    hit_t = np.where(on & before, t, np.nan)
    near_best = on & before & (np.abs(hit_t - tt[ri]) < margins.tie_dt)
    cnt = np.bincount(ri[near_best], minlength=n)
    fragile[cnt > 1] |= TIE
    return face >= 0, face, tt, uu, vv, fragile


def trace(os_: OracleScene, origins: np.ndarray, dirs: np.ndarray, skip: np.ndarray,
          margins: Margins = FLOAT32) -> OracleHits:
    """origins (P, 3), dirs (P, N, 3) local float32; skip (P, 4) rules (pipeline/transfer/rays.py)."""
    P, N = dirs.shape[:2]
    out = [np.zeros((P, N), bool), np.full((P, N), -1, np.int64), np.full((P, N), np.inf),
           np.zeros((P, N)), np.zeros((P, N)), np.zeros((P, N), np.int64)]
    for p in range(P):
        res = trace_point(os_, origins[p], dirs[p], skip[p], margins)
        for arr, r in zip(out, res):
            arr[p] = r
    return OracleHits(*out)


def name_causes(fragile: np.ndarray) -> list[str]:
    """Cause names of each ray's fragile bits ("unexplained" when none)."""
    out = []
    for f in np.asarray(fragile).ravel():
        names = [nm for bit, nm in CAUSES if f & bit]
        out.append(", ".join(names) if names else "unexplained")
    return out


def compare(oracle: OracleHits, occluded: np.ndarray) -> dict:
    """Per-ray comparison of a backend's occlusion (P, N) with the oracle: counts and causes."""
    occ = np.asarray(occluded, bool).reshape(oracle.occluded.shape)
    diff = occ != oracle.occluded
    causes: dict[str, int] = {}
    for nm in name_causes(oracle.fragile[diff]):
        causes[nm] = causes.get(nm, 0) + 1
    n = diff.size
    return {"rays": int(n), "identical_fraction": 1.0 - float(diff.sum()) / max(n, 1),
            "different": int(diff.sum()), "causes": causes, "unexplained": int(causes.get("unexplained", 0)),
            "fragile_fraction": float(np.mean(oracle.fragile != 0))}


def check_backends(scene, batch, idx: np.ndarray, backends, closest: bool = True) -> dict:
    """Ray for ray: the rays of points ``idx`` of ``batch`` (pipeline/transfer/backends/base.py PointBatch, both
    hemispheres as the points cast them) through the oracle and every backend's ``occluded`` (and
    ``closest``: same face). Returns {backend name: compare() dict (+ closest_identical_fraction,
    closest_different)}, plus "oracle": rays, occluded and fragile fractions."""
    os_ = oracle_scene(scene, scene.corners)
    acc: dict = {be.name: {"occ": [], "face": []} for be in backends}
    ref_occ, ref_face, ref_frag = [], [], []
    for hemi, sel, local in batch.groups(np.asarray(idx)):
        o, d = batch.hemisphere(sel, hemi, local)
        sk = batch.skip[sel]
        ref = trace(os_, o, d, sk)
        ref_occ.append(ref.occluded.ravel())
        ref_face.append(ref.face.ravel())
        ref_frag.append(ref.fragile.ravel())
        N = d.shape[1]
        ro, rd, rs = np.repeat(o, N, axis=0), d.reshape(-1, 3), np.repeat(sk, N, axis=0)
        for be in backends:
            acc[be.name]["occ"].append(be.occluded(ro, rd, rs))
            if closest:
                acc[be.name]["face"].append(be.closest(ro, rd, rs)[0])
    ref = OracleHits(np.concatenate(ref_occ), np.concatenate(ref_face), None, None, None, np.concatenate(ref_frag))
    out = {"oracle": {"rays": int(len(ref.occluded)), "occluded_fraction": float(ref.occluded.mean()),
                      "fragile_fraction": float(np.mean(ref.fragile != 0))}}
    for name, a in acc.items():
        r = compare(ref, np.concatenate(a["occ"]))
        if closest:
            face = np.concatenate(a["face"]).astype(np.int64)
            diff = face != ref.face
            r["closest_identical_fraction"] = 1.0 - float(diff.mean())
            r["closest_causes"] = {}
            for nm in name_causes(ref.fragile[diff]):
                r["closest_causes"][nm] = r["closest_causes"].get(nm, 0) + 1
        out[name] = r
    return out
