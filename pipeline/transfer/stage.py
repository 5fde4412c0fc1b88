"""Monte Carlo SH transfer of the original plant (Sloan et al. 2002), per vertex.

Entry point: ``compute_transfer(plant, settings) -> Transfer``; ``transfer_at_points`` does the
same for arbitrary points (the bake's per-texel mode).

What is estimated (pipeline/model.py ``Transfer``): for a sample point with geometric normal n,

    A_c = 1/N sum_j V(+d_j) Y_c(+d_j),      B_c = 1/N sum_j V(-d_j) Y_c(-d_j)

with d_j cosine-weighted about +n (pdf cos/pi, so A is the projection of V max(0, n.w)/pi), and

    front[k] = A + r_k B  (+ bounce terms),   back[k] = B + r_k A  (+ bounce terms)

where r_k = transmittance_k / reflectance_k of the point's leaf material (0 for bark or with
translucency off). Interreflection (K bounces, per RGB channel): every ray that hits a surface
gathers albedo_k * T_prev of the side it sees, interpolated barycentrically over the hit face
(the classic PRT interreflection pass); front += IA + r IB, back += IB + r IA.

Ray budget: ``samples`` = N rays per sample point in all. A point that needs the back
hemisphere (a double-sided *leaf* face, or a translucent leaf) casts N/2 cosine-weighted rays
about +n and the same set negated about -n (its own stratified set of N/2); every other point
casts N about +n. Bark is one-sided even when its material says doubleSided (the willow's glTF
marks all materials so): it is opaque and its back is inside the branch, so it gets no back
hemisphere, no back-side transfer and no back-face bounce light (S = 1 when no face has a back).

Robustness: the plant is moved into a local frame (bounds centre at the origin, half diagonal 1)
before anything is cast, so translated or scaled plants give the same transfer; every backend
follows the ray rules of pipeline/transfer/rays.py (origins offset along the normal by a fixed fraction of
the plant's size, a vertex's rays ignore its one-ring, an interior point's rays its face; one alpha
rule) and is held ray for ray to the brute-force oracle of pipeline/transfer/oracle.py; degenerate faces
are left out of the BVH; zero normals fall back to the largest adjacent face or +Y; every output
is finite. Backends implement the protocol of pipeline/transfer/backends/base.py (docs/transfer.md).

Sample points (``point_layout="covered"``, the default): on leaf faces, points where the texture
passes the alpha test; the vertices of such faces are fitted to them, weighted by how much of each
the camera sees (pipeline/transfer/covered.py): the transfer of the leaf as seen, not of the
card's transparent corners; elsewhere the vertices, as below. ``point_layout="lattice"`` (the layout
before): every vertex (normal = area-weighted geometric normal of its faces; on a flat leaf
card the card's), plus, on leaf triangles larger than ``(extra_spacing * diameter)^2``, the
points of a g-fold barycentric subdivision (g = ceil(sqrt(area) / spacing), at most 4) without
the corners, at most ``extra_max_ratio`` x V of them (the spacing grows until they fit); the
cleaned willow and the generated 500k broadleaf (cards ~1 % of the diameter) get none. Vertex
values then solve min sum_v |x_v - t_v|^2 + sum_e |sum_i w_ei x_i - t_e|^2 (w = barycentric
weights of extra point e), so interpolated vertex values match the card's interior samples.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable

import numpy as np

from pipeline import sh
from pipeline.transfer import covered, sampling
from pipeline.errors import InputError, SettingsError
from pipeline.leaf_model import alpha_cutoff, bounce_albedo, transmission_ratio
from pipeline.limits import check_int
from pipeline.model import BOUNCE_COEFFS, EffectPlan, Plant, Transfer, effect_names
from pipeline.transfer.backends.base import PointBatch, RaySets
from pipeline.transfer.backends.embree import EmbreeBackend
from pipeline.transfer.backends.opencl import OpenCLBackend
from pipeline.transfer.bvh import morton_codes
from pipeline.transfer.points import (SamplePoints, back_side_faces, fit_vertices, sample_points, two_sided_faces,
                                      vertex_normals)
from pipeline.transfer.rays import TMAX, corner_position_ids, offset_origins

EFFECTS = ("shadowing", "translucency", "interreflection")
BACKENDS = ("opencl", "embree")
BOUNCE_SAMPLES_DIVISOR = 8  # gather rays per point: samples // 8 ...
MIN_BOUNCE_SAMPLES = 64  # ... but at least this many (or samples, when fewer)
BOUNCE_SEED_OFFSET = 7919  # the gathers' sample sets: seed + this (a prime), independent of the direct set
__all__ = ["TMAX", "RaySets", "SamplePoints", "TransferSettings", "compute_transfer", "fit_vertices",
           "sample_points", "transfer_at_points", "two_sided_faces", "back_side_faces", "vertex_normals",
           "bounce_part"]


@dataclass
class TransferSettings:
    """How the transfer is computed.

    backend: "opencl" (kernels/, PoCL on this machine) or "embree" (embreex reference).
    samples: rays per sample point in all: a point that needs both hemispheres (a two-sided or
    translucent leaf) casts samples // 2 about +n and as many about -n, every other point casts
    ``samples`` about +n. bands: SH bands (1..10; C = bands**2).
    shadowing / translucency / interreflection with ``bounces``: the effects (without shadowing
    the direct transfer is the analytic clamped cosine, no ray is cast; translucency sets the
    back-hemisphere ratio; interreflection runs the bounce kernel). two_sided: back-side transfer for double-sided leaf faces (bark is
    one-sided even where its material says doubleSided: its back is inside the branch).
    seed: sample set and per-point rotations. extra_points / extra_spacing: leaf-card interior points
    (spacing: of the diameter); covered_density: covered points per vertex they replace
    (pipeline/transfer/covered.py). chunk_points: points per launch. threads: Embree threads.
    """

    backend: str = "opencl"
    samples: int = 1024
    bands: int = 3
    shadowing: bool = True
    translucency: bool = True
    interreflection: bool = False
    bounces: int = 0
    # Rays per point for each interreflection gather (None: samples // 8, >= 64 / covered_density). Indirect
    # light is smooth and ~20-30 % of the total in green, so an eighth of the direct rays keeps
    # its noise near the direct term's while a bounce costs ~15 % of the direct pass, not 100 %
    # (pine, 1024 samples: +14 % with 128 gather rays, +122 % with 1024).
    bounce_samples: int | None = None
    two_sided: bool = True
    seed: int = 0
    sampling: str = "stratified"
    extra_points: bool = True
    # "covered": leaf-card points where the texture passes the alpha test, their vertices fitted
    # (pipeline/transfer/covered.py); "lattice": the vertices plus a subdivision of large cards
    point_layout: str = "covered"
    covered_density: int = 1
    extra_spacing: float = 0.05
    extra_max_ratio: float = 0.5
    chunk_points: int = 8192
    threads: int = 2
    progress: Callable[[float, str], None] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_plan(cls, plan: EffectPlan, **overrides) -> "TransferSettings":
        """Settings that compute exactly what the plan asks for; ``overrides`` win."""
        kw = dict(shadowing=plan.shadowing, translucency=plan.translucency,
                  interreflection=bool(plan.interreflection and plan.bounces > 0),
                  bounces=int(plan.bounces) if plan.interreflection else 0,
                  two_sided=plan.two_sided, bands=plan.bands, samples=plan.samples, covered_density=plan.covered_density)
        names = {f.name for f in fields(cls)}
        bad = set(overrides) - names
        if bad:
            raise SettingsError(f"unknown transfer setting(s): {', '.join(sorted(bad))}")
        kw.update(overrides)
        return cls(**kw)

    @property
    def bounce_count(self) -> int:
        return int(self.bounces) if self.interreflection else 0

    def effects(self) -> list[str]:
        return effect_names(self.shadowing, self.translucency, self.bounce_count > 0)

    def validate(self) -> "TransferSettings":
        if self.backend not in BACKENDS:
            raise SettingsError(f"backend must be {' or '.join(BACKENDS)}, not {self.backend!r}")
        check_int("samples", int(self.samples))
        check_int("bands", int(self.bands))
        check_int("bounces", int(self.bounces)), check_int("covered_density", int(self.covered_density))
        if self.sampling not in ("stratified", "hammersley", "uniform"):
            raise SettingsError(f"unknown sampling {self.sampling!r}")
        if self.point_layout not in ("covered", "lattice"):
            raise SettingsError(f"point_layout must be covered or lattice, not {self.point_layout!r}")
        if not (self.extra_spacing > 0 and math.isfinite(self.extra_spacing)):
            raise SettingsError("extra_spacing must be a positive number")
        if self.chunk_points < 1:
            raise SettingsError("chunk_points must be >= 1")
        return self


# ----------------------------------------------------------------------------------------------
# Scene preparation (shared by both backends)


@dataclass
class Scene:
    """The plant in its local frame, with everything the kernels need.

    centre (3,), scale: local = (world - centre) / scale. tri (F, 3, 3) float32 local vertices.
    face_normal (F, 3) float64 unit (world orientation). mat_alpha_offset/w/h/tested/cutoff per
    material; alpha (n,) uint8 packed masks. albedo (M, 3) linear bounce albedo (leaf_model.bounce_albedo: the reflectance); ratio (M, 3) tau/rho.
    face_back (F,) bool: the back of the face reflects/transmits light (bounces).
    vertex_id (V,) and corners (F, 3) int32: welded vertex ids by local position (source exclusion,
    pipeline/transfer/rays.py). The backends (pipeline/transfer/backends/base.py) own everything they build from it.
    """

    plant: Plant
    centre: np.ndarray
    scale: float
    tri: np.ndarray
    face_normal: np.ndarray
    face_area: np.ndarray
    uv: np.ndarray
    mat_info: np.ndarray
    mat_cutoff: np.ndarray
    alpha: np.ndarray
    albedo: np.ndarray
    ratio: np.ndarray
    face_back: np.ndarray
    any_alpha: bool
    vertex_id: np.ndarray
    corners: np.ndarray

    def to_local(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, np.float64) - self.centre) / self.scale


def validate_plant(plant: Plant) -> None:
    path = plant.source
    pos = np.asarray(plant.positions)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise InputError("positions must be (V, 3)", path)
    if len(pos) == 0 or len(plant.faces) == 0:
        raise InputError("plant has no geometry", path)
    if not np.all(np.isfinite(pos)):
        raise InputError("plant positions contain NaN or Inf", path)
    f = np.asarray(plant.faces)
    if f.min() < 0 or f.max() >= len(pos):
        raise InputError("face index out of range", path)
    if plant.uvs is not None and not np.all(np.isfinite(plant.uvs)):
        raise InputError("plant UVs contain NaN or Inf", path)


def prepare_scene(plant: Plant, settings: TransferSettings) -> Scene:
    validate_plant(plant)
    lo, hi = plant.bounds()
    centre = 0.5 * (lo + hi)
    scale = 0.5 * float(np.linalg.norm(hi - lo))
    if not (scale > 0 and math.isfinite(scale)):
        scale = 1.0
    local = (plant.positions - centre) / scale
    tri = local[plant.faces].astype(np.float32)
    fn = plant.face_normals()
    area = plant.face_areas()
    uv = np.asarray(plant.uvs, np.float32) if plant.uvs is not None else np.zeros((plant.n_faces, 3, 2), np.float32)
    mats = plant.materials
    nm = max(len(mats), 1)
    mat_info = np.zeros((nm, 4), np.int32)
    cutoff = np.zeros(nm, np.float32)
    albedo = np.zeros((nm, 3), np.float64)
    ratio = np.zeros((nm, 3), np.float64)
    chunks, off = [], 0
    for i, m in enumerate(mats):
        cutoff[i] = alpha_cutoff(m)
        tex = m.texture
        if tex is not None and tex.ndim == 3 and tex.shape[0] > 0 and tex.shape[1] > 0:
            h, w = tex.shape[:2]
            a = tex[..., 3] if tex.shape[2] >= 4 else np.full((h, w), 255, np.uint8)
            if m.alpha_tested:
                mat_info[i] = (off, w, h, 1)
                chunks.append(np.ascontiguousarray(a, np.uint8).ravel())
                off += h * w
        # light scattered onward uses the bounce albedo of the leaf model (the material's
        # reflectance), not the visible colour: the texture is what the camera sees
        albedo[i] = bounce_albedo(m)[0]
        ratio[i] = transmission_ratio(m, settings.translucency)
    albedo = np.clip(np.nan_to_num(albedo), 0.0, 1.0)
    alpha = np.concatenate(chunks) if chunks else np.zeros(16, np.uint8)
    face_back = back_side_faces(plant, ratio, settings.two_sided)
    vid, corners = corner_position_ids(local, plant.faces)
    return Scene(plant, centre, scale, tri, fn, area, uv, mat_info, cutoff, alpha, albedo, ratio,
                 face_back, bool(chunks), vid, corners)


# ----------------------------------------------------------------------------------------------
# The estimator


def ray_origins(local_pos: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Ray origins of the ray rules (pipeline/transfer/rays.py offset_origins): (N,3),(N,3) -> (N,3) float32."""
    return offset_origins(local_pos, normal)


def point_batch(scene: Scene, pts: SamplePoints, settings: TransferSettings, sets: RaySets) -> PointBatch:
    """The backends' view of the sample points (pipeline/transfer/backends/base.py PointBatch)."""
    lpos = scene.to_local(pts.pos)
    frames = sampling.tangent_frames(pts.normal, settings.seed, pts.key).astype(np.float32)
    n = frames[:, 2]
    return PointBatch(offset_origins(lpos, n), offset_origins(lpos, -n), frames, point_flags(pts.back),
                      pts.skip(), _morton_order(lpos), sets)


def make_backend(scene: Scene, settings: TransferSettings):
    """The TransferBackend of ``settings.backend`` for this scene (pipeline/transfer/backends/base.py)."""
    if settings.backend == "embree":
        return EmbreeBackend(scene, settings)
    return OpenCLBackend(scene, settings)


def _channels(settings: TransferSettings, pts: SamplePoints) -> int:
    if settings.bounce_count > 0:
        return 3
    r = pts.ratio
    if settings.translucency and np.any(np.abs(r - r[:, :1]) > 0):
        return 3
    return 1


def _morton_order(p: np.ndarray) -> np.ndarray:
    if len(p) < 2:
        return np.arange(len(p))
    return np.argsort(morton_codes(p), kind="stable")


def bounce_ray_sets(settings: TransferSettings) -> RaySets:
    """The interreflection gathers' (smaller) sample sets, another seed: errors apart from the direct pass's."""
    n = settings.bounce_samples
    if n is None:
        floor = MIN_BOUNCE_SAMPLES // max(int(settings.covered_density), 1)  # N x the points: 1/N each
        n = max(min(int(settings.samples), floor), int(settings.samples) // BOUNCE_SAMPLES_DIVISOR)
    return ray_sets(replace(settings, samples=max(int(n), 1), seed=int(settings.seed) + BOUNCE_SEED_OFFSET))


def ray_sets(settings: TransferSettings) -> RaySets:
    n = int(settings.samples)
    return RaySets(sampling.local_sample_set(n, settings.seed, settings.sampling),
                   sampling.local_sample_set(max(n // 2, 1), settings.seed, settings.sampling))


def point_flags(back: np.ndarray) -> np.ndarray:
    """(P,) int32 kernel flags: bit 0 cast +n (always), bit 1 cast -n."""
    return (1 | (np.asarray(back, np.int32) << 1)).astype(np.int32)


def _estimate(plant: Plant, scene: Scene, backend, pts: SamplePoints, settings: TransferSettings,
              stats: dict) -> tuple[np.ndarray, int, np.ndarray]:
    """(P, 2, K, C) float64 transfer (both sides) at the sample points, K, and its direct part
    (P, 2, K, C) (total - direct = what the bounces gathered)."""
    bands = int(settings.bands)
    c = bands * bands
    P = len(pts.pos)
    # the rows that cast rays (a covered layout fits leaf vertices instead: pipeline/transfer/covered.py)
    ci = pts.cast_rows()
    sub = pts if len(ci) == P else pts.rows(ci)
    Pc = len(ci)
    local_dirs = ray_sets(settings)
    batch = point_batch(scene, sub, settings, local_dirs)
    flags = batch.flags
    K = _channels(settings, pts)
    t0 = time.perf_counter()
    rays = 0
    if settings.shadowing:
        res = backend.direct(batch)
        a, b, vis = res.a, res.b, res.vis
        rays += local_dirs.rays(flags)
        stats["seconds_kernel"] = float(res.seconds_kernel)
        # Monte Carlo standard error (i.i.d. bound; stratification does better) of the DC term
        per = local_dirs.per_hemisphere(flags).astype(np.float64)
        frac = vis[:, 0] / per
        se = np.sqrt(np.maximum(frac * (1 - frac), 0) / per)
        mean_vis = float(frac.mean()) if Pc else 0.0
        stats["visible_fraction"] = mean_vis
        stats["standard_error_dc"] = float(np.sqrt(np.mean(se ** 2)) * sh.sh_basis(np.array([0, 0, 1.0]), 1)[0]) if Pc else 0.0
        stats["standard_error_relative"] = float(np.sqrt(np.mean(se ** 2)) / max(mean_vis, 1e-12)) if Pc else 0.0
    else:
        a = sh.clamped_cosine_coeffs(sub.normal, bands)
        b = np.where(sub.back[:, None], sh.clamped_cosine_coeffs(-sub.normal, bands), 0.0)
        stats["standard_error_dc"] = 0.0
        stats["standard_error_relative"] = 0.0
    r = sub.ratio[:, :K] if K == 3 else sub.ratio[:, :1]
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    direct = np.zeros((P, 2, K, c))  # rows that cast nothing stay 0 (the fit ignores them)
    direct[ci, 0] = a[:, None, :] + r[:, :, None] * b[:, None, :]
    direct[ci, 1] = b[:, None, :] + r[:, :, None] * a[:, None, :]
    if settings.shadowing:  # how much of each covered point is seen: its fit weights
        covered.note_seen(pts, a[:, 0], b[:, 0], sub.back)
    stats["seconds_direct"] = time.perf_counter() - t0
    total = direct
    nb = settings.bounce_count
    if nb > 0:
        t1 = time.perf_counter()
        faces = np.asarray(plant.faces, np.int64)
        gather = replace(batch, sets=bounce_ray_sets(settings))
        for bounce in range(nb):
            prev_v = fit_vertices(total, pts, faces).astype(np.float32)
            g = backend.bounce(gather, prev_v, K)
            ia, ib = g.ia, g.ib
            rays += gather.sets.rays(flags)
            total = direct.copy()
            total[ci, 0] += ia + r[:, :, None] * ib
            total[ci, 1] += ib + r[:, :, None] * ia
            if settings.progress:
                settings.progress((bounce + 1) / nb, f"bounce {bounce + 1}/{nb}")
        stats["seconds_bounces"] = time.perf_counter() - t1
    stats["rays"] = rays
    return total, K, direct


def _sides(scene: Scene, settings: TransferSettings) -> int:
    """2 where a face has a back (double-sided or translucent leaf; not double-sided alone: the
    flower bushes' backs, docs/accuracy/ground-truth.md), else 1; 1 with the one-sided knob."""
    return 2 if settings.two_sided and bool(np.any(scene.face_back)) else 1


def _finite32(x: np.ndarray) -> np.ndarray:
    return np.nan_to_num(np.asarray(x, np.float64), nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)


def compute_transfer(plant: Plant, settings: TransferSettings | None = None) -> Transfer:
    """Per-vertex SH transfer of ``plant``. Returns Transfer with coeffs (V, S, K, C) float32."""
    settings = (settings or TransferSettings()).validate()
    t0 = time.perf_counter()
    c0 = time.process_time()
    stats: dict[str, Any] = {}
    scene = prepare_scene(plant, settings)
    backend = make_backend(scene, settings)
    pts = sample_points(plant, scene, settings)
    values, K, direct = _estimate(plant, scene, backend, pts, settings, stats)
    coeffs = fit_vertices(values, pts, plant.faces)
    coeffs[~pts.used] = 0.0
    S = _sides(scene, settings)
    bounce = None
    if settings.bounce_count > 0:
        # the fit is linear: fit(total) - fit(direct) = fit(what the bounces gathered)
        gathered = coeffs - fit_vertices(direct, pts, plant.faces)
        gathered[~pts.used] = 0.0
        bounce = _finite32(bounce_part(gathered[:, :S]))
    coeffs = _finite32(coeffs[:, :S])
    total = time.perf_counter() - t0
    n_cast = len(pts.cast_rows())
    stats.update(_common_stats(scene, backend, settings, total, n_cast, len(pts.extra_face)))
    stats["vertices_fitted_only"] = len(pts.pos) - n_cast  # covered layout: leaf vertices not cast
    # CPU seconds of this process (all kernel threads): on a shared machine the wall time
    # depends on the load, this much less (idle 2-core estimate ~ seconds_cpu / 2)
    stats["seconds_cpu"] = time.process_time() - c0
    return Transfer(coeffs=coeffs, bands=int(settings.bands), effects=settings.effects(),
                    samples=int(settings.samples), seed=int(settings.seed), backend=settings.backend,
                    stats=stats, bounce=bounce)


def bounce_part(coeffs: np.ndarray) -> np.ndarray:
    """(..., C) SH -> (..., BOUNCE_COEFFS): its first bands (0 and 1), zero padded (model.py)."""
    c = np.asarray(coeffs)
    out = np.zeros(c.shape[:-1] + (BOUNCE_COEFFS,), c.dtype)
    n = min(BOUNCE_COEFFS, c.shape[-1])
    out[..., :n] = c[..., :n]
    return out


def _common_stats(scene: Scene, backend, settings: TransferSettings, total: float, n_points: int,
                  n_extra: int) -> dict:
    return {"seconds_bvh": float(backend.build_seconds), "seconds_total": total, "points": n_points,
            "extra_points": n_extra, "triangles": int(scene.plant.n_faces), "effects": settings.effects(),
            "bands": int(settings.bands), "samples": int(settings.samples), "backend": settings.backend,
            "device": backend.device(), "covered_density": int(settings.covered_density)}


def transfer_at_points(plant: Plant, points: np.ndarray, normals: np.ndarray,
                       settings: TransferSettings | None = None, faces: np.ndarray | None = None,
                       vertex_transfer: Transfer | None = None) -> np.ndarray:
    """Transfer at arbitrary world points (N, 3) with unit normals (N, 3) -> (N, S, K, C) float32.

    faces (N,) optional source face per point (skipped by its rays; gives the material for the
    translucency ratio); without it the nearest face centroid is used for the material and no face
    is skipped. With interreflection the last bounce gathers from ``vertex_transfer`` (computed
    with compute_transfer when not given). S, K as compute_transfer would give for this plant.
    """
    settings = (settings or TransferSettings()).validate()
    pts_in = np.asarray(points, np.float64).reshape(-1, 3)
    nrm_in = np.asarray(normals, np.float64).reshape(-1, 3)
    if len(pts_in) != len(nrm_in):
        raise SettingsError("points and normals differ in length")
    if not (np.all(np.isfinite(pts_in)) and np.all(np.isfinite(nrm_in))):
        raise InputError("points or normals contain NaN or Inf", plant.source)
    scene = prepare_scene(plant, settings)
    backend = make_backend(scene, settings)
    fmat = np.asarray(plant.face_material, np.int64)
    if faces is None:
        from scipy.spatial import cKDTree

        cent = plant.positions[plant.faces].mean(1)
        near = cKDTree(cent).query(pts_in)[1] if len(pts_in) else np.zeros(0, np.int64)
        src = np.full(len(pts_in), -1, np.int64)
    else:
        near = np.asarray(faces, np.int64).reshape(-1)
        src = near
    ratio = scene.ratio[fmat[near]] if len(near) else np.zeros((0, 3))
    back = scene.face_back[near] if len(near) else np.zeros(0, bool)
    full = sample_points(plant, scene, replace(settings, extra_points=False))
    pts = SamplePoints(pts_in, nrm_in, src, ratio, back, 0, np.zeros(0, np.int64), np.zeros((0, 3)),
                       np.zeros(0, bool))
    stats: dict[str, Any] = {}
    if settings.bounce_count > 0:
        # the vertices' transfer after bounces-1 bounces, then one gather at the points
        prev = vertex_transfer
        if prev is None or prev.coeffs.shape[0] != plant.n_vertices:
            prev = compute_transfer(plant, replace(settings, bounces=settings.bounce_count - 1,
                                                   interreflection=settings.bounce_count > 1, extra_points=True))
        values, _, _ = _estimate(plant, scene, backend, pts, replace(settings, interreflection=False, bounces=0), stats)
        values = np.broadcast_to(values, values.shape[:2] + (3,) + values.shape[3:]).copy() if values.shape[2] == 1 else values
        pc = prev.coeffs.astype(np.float32)
        if pc.shape[2] == 1:
            pc = np.repeat(pc, 3, axis=2)
        if pc.shape[1] == 1:
            pc = np.concatenate([pc, np.zeros_like(pc)], axis=1)
        if prev.bands != settings.bands:
            raise SettingsError("vertex_transfer bands differ from settings")
        g = backend.bounce(point_batch(scene, pts, settings, bounce_ray_sets(settings)), pc, 3)
        r = pts.ratio
        values[:, 0] += g.ia + r[:, :, None] * g.ib
        values[:, 1] += g.ib + r[:, :, None] * g.ia
    else:
        values, K, _ = _estimate(plant, scene, backend, pts, settings, stats)
        k_full = _channels(settings, full)
        if k_full == 3 and K == 1:
            values = np.repeat(values, 3, axis=2)
        elif k_full == 1 and K == 3:
            values = values[:, :, :1]
    S = _sides(scene, settings)
    return _finite32(values[:, :S])
