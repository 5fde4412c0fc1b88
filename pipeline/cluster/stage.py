"""Cluster stage: a plant -> a billboard cloud (textured planes with an error bound, no face lost).

Entry point ``cluster_plant(plant, settings) -> BillboardCloud``.

1. Faces are split into *leaf cards* (all faces of one ``leaf_id`` >= 0, kept whole unless curved:
   a card whose face normals stray more than half the angle bound from its mean plane is split
   into its triangles, ``split_curved_cards``), *bark to
   billboard* (one element per triangle) and *bark kept as a mesh* (``settings.bark``; ``auto``
   keeps branches thicker than min(eps, bark_radius), ``pipeline.cluster.bark``). When the plant has no leaf ids yet
   (cleanup not run) leaf-role faces are grouped into cards by shared vertex positions.
   An asset holding separate plants (``pipeline.cluster.parts``) is searched part by part, each
   with eps taken from its own diameter.
2. Elements are clustered onto planes (``pipeline.cluster.planes``: ``greedy`` Décoret-style plane-space
   search, default, or ``kmeans`` over planes). A face is carried by a plane only if all its
   vertices lie within eps = epsilon * diameter (bounding-box diagonal); a card that is itself
   thicker than 2 eps gets its own best plane and its error is reported (``stats.oversize``).
3. Per billboard: the slab is centred (minimax offset), oriented so that most carried area faces
   its front, framed by the minimum-area rectangle of the projected faces (``pipeline.cluster.rect``;
   axis_u along the longer side) and its coverage estimated from a rasterised mask.

``--billboards K`` (``settings.billboards``): ``greedy`` bisects epsilon (log scale) for the
smallest tolerance whose cloud has <= K billboards; ``kmeans`` runs k-planes with K planes and
reports the error it reaches.

Determinism: elements are processed in a canonical geometric order (``planes.build_elements``),
the only randomness (k-means seeding) comes from ``settings.seed``, no threads. The search runs
in plant-centred coordinates (bounds centre at the origin; the billboards are moved back), so an
exact translation does not change the cloud; a rounding of the coordinates still can (the greedy's
choices are discrete: docs/transfer.md, conditioning).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from pipeline.cluster import planes as pl
from pipeline.cluster.bark import face_radius, simplify_bark
from pipeline.cluster.cards import leaf_groups, split_curved_cards
from pipeline.cluster.parts import element_parts, face_parts, greedy_by_part
from pipeline.errors import InputError, SettingsError
from pipeline.model import Billboard, BillboardCloud, Plant
from pipeline.cluster.rect import min_area_rect
from pipeline.plan.effects import QUALITY_PRESETS

BarkMode = Literal["auto", "billboard", "mesh"]
Method = Literal["greedy", "kmeans"]

# the default quality preset's bound (what `plantbake bake` and `plantbake cluster` use): 1.5 %
# of the bounding-box diagonal (Décoret: ~1 %, Lacewell: 4-10 %)
DEFAULT_EPSILON = QUALITY_PRESETS["default"].epsilon
# the stage's own default when a caller names none (2 %, the default preset's until it went to 1.5 %
# against the path tracer; the stage's defaults stay the cheaper cloud, as its 45-degree angle bound)
STAGE_EPSILON = 0.02


@dataclass
class ClusterSettings:
    """How to build the billboard cloud.

    epsilon: error bound relative to the plant's bounding-sphere diameter (bbox diagonal);
        default ``STAGE_EPSILON`` (0.02; the default quality preset's is ``DEFAULT_EPSILON``, 0.015).
        With ``billboards`` only where the count search starts.
    billboards: target count K instead of an error bound (the smallest error that fits follows).
    split_curved: split the curved leaf cards into triangles (``split_curved_cards``, at half
        ``max_angle``); only with an angle bound (< 90, greedy, no ``billboards``).
    count_tolerance: with ``billboards`` the search stops when the smallest error known to fit
        is within this factor of the largest known not to (each step is a full clustering).
    bark: 'auto' (branches with radius > min(eps, bark_radius) * diameter kept as a mesh,
        thin twigs billboarded),
        'billboard' (all bark on planes) or 'mesh' (all bark kept as a mesh).
    bark_triangles: triangle budget of the decimated bark mesh.
    bark_radius: 'auto' keeps bark thicker than this fraction of the diameter as a mesh even when
        it would fit eps (a billboarded trunk looks flat); default 0.003 (0.3 %: on the ez-tree oak
        and the Sapling willow that keeps the thickest ~20 % of the bark area).
    texels_per_meter: texel density for the texture-area statistic.
    method: 'greedy' (Décoret plane-space greedy) or 'kmeans' (Huang k-means over planes).
    directions: normal directions of the greedy's discretised plane space (hemisphere).
    penalty: Décoret's miss-penalty weight (0 disables it).
    max_angle: degrees (greedy): a plane carries only elements whose normal lies within this
        angle of its own; 90 disables the bound (Décoret's distance bound alone). Not applied
        with ``billboards`` (a count: the count decides).
    per_part: (greedy, no ``billboards``) an asset holding separate plants is clustered part by
        part, each with epsilon times its own diameter, bark radius likewise
        (``pipeline.cluster.parts``); a single plant is one part, unchanged.
    coverage_resolution: longer side, in pixels, of the mask used to estimate coverage.
    seed: RNG seed (k-means seeding).
    """

    epsilon: float = STAGE_EPSILON
    billboards: int | None = None
    bark: BarkMode = "auto"
    bark_triangles: int = 2000
    bark_radius: float = 0.003
    texels_per_meter: float = 128.0
    method: Method = "greedy"
    directions: int = 250
    penalty: float = 1.0
    max_angle: float = 45.0
    split_curved: bool = True
    per_part: bool = True
    count_tolerance: float = 1.04
    coverage_resolution: int = 128
    seed: int = 0

    def validate(self) -> None:
        if not (np.isfinite(self.epsilon) and 0 < self.epsilon <= 0.5):
            raise SettingsError(f"epsilon must be in (0, 0.5] (fraction of the diameter), got {self.epsilon}")
        if self.billboards is not None and int(self.billboards) < 1:
            raise SettingsError(f"billboards must be >= 1, got {self.billboards}")
        if self.bark not in ("auto", "billboard", "mesh"):
            raise SettingsError(f"bark must be auto, billboard or mesh, got {self.bark!r}")
        if self.method not in ("greedy", "kmeans"):
            raise SettingsError(f"method must be greedy or kmeans, got {self.method!r}")
        if int(self.bark_triangles) < 4:
            raise SettingsError(f"bark_triangles must be >= 4, got {self.bark_triangles}")
        if not (np.isfinite(self.bark_radius) and self.bark_radius > 0):
            raise SettingsError(f"bark_radius must be > 0, got {self.bark_radius}")
        if not (np.isfinite(self.texels_per_meter) and self.texels_per_meter > 0):
            raise SettingsError(f"texels_per_meter must be > 0, got {self.texels_per_meter}")
        if not (3 <= int(self.directions) <= 20000):
            raise SettingsError(f"directions must be in [3, 20000], got {self.directions}")
        if not (np.isfinite(self.penalty) and self.penalty >= 0):
            raise SettingsError(f"penalty must be >= 0, got {self.penalty}")
        if not (np.isfinite(self.max_angle) and 5.0 <= self.max_angle <= 90.0):
            raise SettingsError(f"max_angle must be in [5, 90] degrees, got {self.max_angle}")
        if not (np.isfinite(self.count_tolerance) and 1.0 < self.count_tolerance <= 4.0):
            raise SettingsError(f"count_tolerance must be in (1, 4], got {self.count_tolerance}")
        if not (4 <= int(self.coverage_resolution) <= 4096):
            raise SettingsError(f"coverage_resolution must be in [4, 4096], got {self.coverage_resolution}")


def cluster_plant(plant: Plant, settings: ClusterSettings | None = None,
                  reuse: dict | None = None) -> BillboardCloud:
    """Cluster ``plant`` into a billboard cloud (see module docstring). Every face ends up in
    exactly one billboard's ``faces`` or in ``bark_faces``.

    reuse: a dict kept between calls on the same plant (the job's cluster and lod stages): the
    bark radii and the elements of each bark split are computed once (the main cloud and its 4x
    coarser level split the bark alike; so do all the clusterings of a ``billboards`` search).
    A dict last used with another plant (other arrays) is cleared first."""
    settings = settings or ClusterSettings()
    settings.validate()
    t0 = time.perf_counter()
    _check_plant(plant)
    cache = _reuse_for(plant, reuse)
    diameter = plant.bounding_sphere_diameter()
    lo, hi = plant.bounds()
    origin = 0.5 * (lo + hi)
    groups = leaf_groups(plant)
    if settings.split_curved and settings.billboards is None and settings.method == "greedy" \
            and settings.max_angle < 90.0:
        groups = split_curved_cards(plant, groups, 0.5 * float(settings.max_angle))
    # The plane search (float32 extents, rho bins) runs in plant-centred coordinates, so a plant
    # far from the origin (translated by 1e4 m) is clustered as the same plant at the origin;
    # the billboards are moved back at the end.
    world, plant = plant, replace(plant, positions=np.asarray(plant.positions, np.float64) - origin)
    center = np.zeros(3)

    if settings.billboards is None:
        eps_rel = float(settings.epsilon)
        planes, el, bb_faces, bark_faces = _solve(plant, groups, settings, eps_rel, diameter, center, cache)
        searched = None
    else:
        eps_rel, planes, el, bb_faces, bark_faces, searched = _solve_for_count(
            plant, groups, settings, diameter, center, cache)
    t_planes = time.perf_counter() - t0

    billboards, errors_face = _assemble(plant, planes, el, bb_faces, settings.coverage_resolution)
    billboards = [_moved(b, origin) for b in billboards]
    bark_mesh = None
    if len(bark_faces):
        bark_mesh = simplify_bark(world, bark_faces, int(settings.bark_triangles))
    t_total = time.perf_counter() - t0

    eps_abs = eps_rel * diameter
    areas = plant.face_areas()
    max_err = max((b.max_error for b in billboards), default=0.0)
    carried = np.concatenate([b.faces for b in billboards]) if billboards else np.zeros(0, np.int64)
    mean_err = float(np.average(errors_face[carried], weights=np.maximum(areas[carried], 1e-300))) if len(carried) else 0.0
    parts = _parts(plant, settings, diameter, cache, None) if searched is None else None
    eps_face = np.full(plant.n_faces, eps_abs) if parts is None else eps_rel * parts[1][parts[0]]
    oversize = [i for i, b in enumerate(billboards)
                if b.max_error > float(eps_face[b.faces].min()) * (1 + 1e-9)]
    rect_area = float(sum(b.size[0] * b.size[1] for b in billboards))
    bark_tris = int(len(bark_mesh.faces)) if bark_mesh is not None else 0
    stats = {
        "method": settings.method,
        "max_angle": float(settings.max_angle),
        "bark": settings.bark,
        "billboards": len(billboards),
        "triangles_in": plant.n_faces,
        "triangles_out": 2 * len(billboards) + bark_tris,
        "bark_faces_in": int(len(bark_faces)),
        "bark_triangles_out": bark_tris,
        "elements": int(el.n) if el is not None else 0,
        "diameter_m": diameter,
        "epsilon": eps_rel,
        "epsilon_m": eps_abs,
        "max_error_m": float(max_err),
        "max_error": float(max_err / diameter),
        "mean_error_m": mean_err,
        "mean_error": mean_err / diameter,
        "oversize": oversize,
        "parts": 1 if parts is None else len(parts[1]),
        "epsilon_m_parts": [eps_abs] if parts is None else [float(eps_rel * d) for d in parts[1]],
        "texels_per_meter": float(settings.texels_per_meter),
        "texture_area_m2": rect_area,
        "texture_texels": float(rect_area * settings.texels_per_meter ** 2),
        "mean_coverage": float(np.mean([b.coverage for b in billboards])) if billboards else 0.0,
        "seconds": t_total,
        "seconds_planes": t_planes,
    }
    if searched is not None:
        stats["target_billboards"] = int(settings.billboards)
        stats["epsilon_search"] = searched
    return BillboardCloud(billboards=billboards, bark_faces=np.asarray(bark_faces, np.int32),
                          bark_mesh=bark_mesh, epsilon=eps_rel, stats=stats)


# -- internals -------------------------------------------------------------------------------

def _check_plant(plant: Plant) -> None:
    src = plant.source or plant.name
    if plant.n_faces == 0:
        raise InputError("plant has no faces", src)
    if not np.all(np.isfinite(plant.positions)):
        raise InputError("plant has non-finite vertex positions", src)
    f = np.asarray(plant.faces)
    if f.min() < 0 or f.max() >= plant.n_vertices:
        raise InputError("face indices out of range", src)
    if plant.bounding_sphere_diameter() <= 0:
        raise InputError("plant has zero extent", src)
    if plant.leaf_id is None or len(plant.leaf_id) != plant.n_faces:
        raise InputError("leaf_id does not match the face count", src)


def _reuse_for(plant: Plant, reuse: dict | None) -> dict:
    """The reuse dict for ``plant`` (cluster_plant's docstring), emptied when it was
    filled for other arrays; a fresh dict when None."""
    if reuse is None:
        return {}
    key = (plant.positions, plant.faces, plant.leaf_id)
    old = reuse.get("plant")
    if old is None or len(old) != 3 or any(a is not b for a, b in zip(old, key)):
        reuse.clear()
        reuse["plant"] = key
    return reuse


def _elements(plant, bb, keys, cache):
    """pl.build_elements of the faces ``bb`` grouped by ``keys``, once per distinct split in
    ``cache`` (plant-centred positions: the same shift for every call on one plant)."""
    for cbb, ckeys, el in cache.setdefault("elements", []):
        if np.array_equal(cbb, bb) and np.array_equal(ckeys, keys):
            return el
    el = pl.build_elements(plant.positions, plant.faces[bb], keys)
    cache["elements"].append((bb, keys, el))
    return el


def _split_bark(plant, groups, mode, radius_abs, radius_cache=None):
    """(billboarded face indices, group keys), bark faces kept as mesh.

    radius_abs: 'auto' keeps bark faces whose local radius exceeds this (m) as a mesh.
    radius_cache: dict reused across calls (cluster_plant's ``reuse``) for the face radii.
    """
    bark = np.flatnonzero(groups < 0)
    if mode == "billboard" or len(bark) == 0:
        keep_mesh = np.zeros(len(bark), bool)
    elif mode == "mesh":
        keep_mesh = np.ones(len(bark), bool)
    else:
        cache = radius_cache if radius_cache is not None else {}
        if "r" not in cache:
            cache["r"] = face_radius(plant.positions, plant.faces[bark])
        keep_mesh = cache["r"] > radius_abs
    mesh_faces = bark[keep_mesh]
    bb = np.flatnonzero(groups >= 0)
    bb = np.sort(np.concatenate([bb, bark[~keep_mesh]]))
    # Group keys: cards keep their id; each billboarded bark triangle is its own element.
    keys = groups[bb].copy()
    top = int(groups.max()) + 1 if len(groups) else 0
    single = keys < 0
    keys[single] = top + bb[single]
    return bb, keys, mesh_faces


def _parts(plant, settings, diameter, cache, max_planes):
    """(face labels (F,), part diameters (P,), centres (P, 3)) when the cloud is searched part by part (several
    parts, ``per_part``, greedy with an error bound); None otherwise."""
    if not settings.per_part or settings.method != "greedy" or max_planes is not None:
        return None
    if "parts" not in cache:
        cache["parts"] = face_parts(plant.positions, plant.faces, diameter)
    parts = cache["parts"]
    return parts if len(parts[1]) > 1 else None


def _solve(plant, groups, settings, eps_rel, diameter, center, cache, max_planes=None):
    eps_abs = eps_rel * diameter
    parts = _parts(plant, settings, diameter, cache, max_planes)
    radius_abs = min(eps_rel, settings.bark_radius) * diameter
    if parts is not None:  # each bark face against its own part's size
        radius_abs = min(eps_rel, settings.bark_radius) * parts[1][parts[0][groups < 0]]
    bb, keys, bark_faces = _split_bark(plant, groups, settings.bark, radius_abs, cache)
    if len(bb) == 0:
        return [], None, bb, bark_faces
    el = _elements(plant, bb, keys, cache)
    if parts is not None:
        planes = greedy_by_part(el, element_parts(el, bb, parts[0]), eps_rel * parts[1], parts[1], parts[2],
                                directions=int(settings.directions), penalty=float(settings.penalty),
                                max_angle=float(settings.max_angle))
    elif settings.method == "greedy":
        planes = pl.greedy_planes(el, eps_abs, center, 0.5 * diameter,
                                  directions=int(settings.directions), penalty=float(settings.penalty),
                                  max_planes=max_planes, max_angle=float(settings.max_angle))
    else:
        planes = pl.kmeans_planes(el, eps_abs, seed=int(settings.seed))
    return planes, el, bb, bark_faces


def _solve_for_count(plant, groups, settings, diameter, center, cache):
    """Smallest eps whose cloud has <= K billboards (greedy: log bisection; kmeans: k-planes).
    The count decides alone: no angle bound (a handful of cards cannot honour one)."""
    settings = replace(settings, max_angle=90.0)
    k = int(settings.billboards)
    if settings.method == "kmeans":
        # Bark classification needs an eps: use the default bound for it.
        radius_abs = min(settings.epsilon, settings.bark_radius) * diameter
        bb, keys, bark_faces = _split_bark(plant, groups, settings.bark, radius_abs, cache)
        if len(bb) == 0:
            return settings.epsilon, [], None, bb, bark_faces, []
        el = _elements(plant, bb, keys, cache)
        planes = pl.kmeans_planes(el, None, k_fixed=k, seed=int(settings.seed))
        err = 0.0
        for n, m in planes:
            _, e = pl.centred_plane(el, m, n)
            err = max(err, e)
        return err / diameter, planes, el, bb, bark_faces, [{"k": k, "epsilon": err / diameter}]
    searched = []

    def count(e):
        """Billboards at eps e, stopping early once over K (then the cloud is incomplete)."""
        res = _solve(plant, groups, settings, e, diameter, center, cache, max_planes=k)
        n = len(res[0])
        searched.append({"epsilon": e, "billboards": n if n <= k else f">{k}"})
        return n <= k, res

    # Bracket around the default epsilon by doubling / halving, then bisect in log scale.
    e = float(settings.epsilon)
    fits, res = count(e)
    if fits:
        hi_e, best = e, (e, res)
        lo_e = e
        while fits and lo_e > 1e-4:
            lo_e = max(lo_e / 2, 1e-4)
            fits, res = count(lo_e)
            if fits:
                hi_e, best = lo_e, (lo_e, res)
        if fits:  # even the smallest tolerance fits
            lo_e = hi_e
    else:
        lo_e, hi_e = e, e
        while not fits:
            hi_e = min(hi_e * 2, 0.5)
            fits, res = count(hi_e)
            if not fits:
                lo_e = hi_e
            if hi_e >= 0.5 and not fits:
                raise SettingsError(f"no cloud of {k} billboards found up to epsilon 0.5")
        best = (hi_e, res)
    while hi_e / lo_e > float(settings.count_tolerance):
        mid = float(np.sqrt(lo_e * hi_e))
        fits, res = count(mid)
        if fits:
            hi_e, best = mid, (mid, res)
        else:
            lo_e = mid
    e, (planes, el, bb, bark_faces) = best[0], best[1]
    return e, planes, el, bb, bark_faces, searched


def _assemble(plant, planes, el, bb_faces, resolution):
    """Billboards from (normal, element ids); returns (billboards, per-face error (F,))."""
    err_face = np.zeros(plant.n_faces)
    if not planes:
        return [], err_face
    face_elem = el.face_elem
    order = np.argsort(face_elem, kind="stable")
    starts = np.searchsorted(face_elem[order], np.arange(el.n + 1))
    fn = plant.face_normals()
    fa = plant.face_areas()
    diameter = plant.bounding_sphere_diameter()  # once: a pass over every vertex (6.7 s of the
    # willow's bake at 500 billboards when it was taken per billboard)
    out = []
    for n, members in planes:
        faces = np.sort(bb_faces[np.concatenate([order[starts[e]:starts[e + 1]] for e in members])])
        pts = plant.positions[plant.faces[faces]]  # (n,3,3)
        n = np.asarray(n, float) / np.linalg.norm(n)
        # Front: the side most carried area faces (area-weighted normal agreement).
        agree = float(np.sum(fa[faces] * (fn[faces] @ n)))
        if agree < 0:
            n = -n
        d = pts.reshape(-1, 3) @ n
        rho = 0.5 * (d.max() + d.min())
        dist = np.abs(pts @ n - rho)  # (n,3)
        err_face[faces] = dist.max(1)
        e1, e2 = _plane_basis(n)
        uv = np.stack([pts.reshape(-1, 3) @ e1, pts.reshape(-1, 3) @ e2], 1)
        o2, au2, size = min_area_rect(uv)
        axis_u = au2[0] * e1 + au2[1] * e2
        axis_u /= np.linalg.norm(axis_u)
        axis_v = np.cross(n, axis_u)
        origin = rho * n + o2[0] * e1 + o2[1] * e2
        size = np.asarray(size, float)
        # Degenerate extents (collinear slivers, single points): a tiny positive size, centred.
        tiny = 1e-6 * max(float(size.max()), diameter)
        for k, ax in ((0, axis_u), (1, axis_v)):
            if size[k] < tiny:
                origin = origin - ax * 0.5 * (tiny - size[k])
                size[k] = tiny
        local = np.stack([(pts.reshape(-1, 3) - origin) @ axis_u, (pts.reshape(-1, 3) - origin) @ axis_v], 1)
        coverage = _coverage(local.reshape(-1, 3, 2), size, resolution)
        out.append(Billboard(normal=n, offset=float(rho), origin=origin, axis_u=axis_u, axis_v=axis_v,
                             size=size, faces=faces.astype(np.int32), max_error=float(dist.max()),
                             coverage=coverage))
    return out, err_face


def _moved(b: Billboard, shift: np.ndarray) -> Billboard:
    """The billboard translated by ``shift`` (3,) m (plant-centred -> world coordinates)."""
    return replace(b, origin=b.origin + shift, offset=float(b.offset + np.dot(b.normal, shift)))


def _plane_basis(n):
    """Deterministic in-plane basis (e1, e2) with cross(e1, e2) = n."""
    ref = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, n)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _coverage(tri_uv: np.ndarray, size: np.ndarray, resolution: int) -> float:
    """Fraction of the rectangle covered by (n,3,2) triangles in rectangle coordinates (metres),
    estimated on a mask whose longer side has ``resolution`` pixels: a pixel is covered when its
    centre is inside a triangle, and every triangle marks at least the pixel of its centroid (so
    sub-pixel leaves are not lost). Small triangles are tested vectorised, large ones drawn."""
    scale = resolution / max(float(size.max()), 1e-300)
    w = max(1, int(np.ceil(size[0] * scale)))
    h = max(1, int(np.ceil(size[1] * scale)))
    mask = np.zeros((h, w), bool)
    px = tri_uv * scale  # x to the right, y up (row = y)
    cen = px.mean(1)
    mask[np.clip(cen[:, 1].astype(np.int64), 0, h - 1), np.clip(cen[:, 0].astype(np.int64), 0, w - 1)] = True
    x0 = np.floor(px[..., 0].min(1) - 0.5).astype(np.int64) + 1
    y0 = np.floor(px[..., 1].min(1) - 0.5).astype(np.int64) + 1
    x1 = np.floor(px[..., 0].max(1) - 0.5).astype(np.int64)
    y1 = np.floor(px[..., 1].max(1) - 0.5).astype(np.int64)
    nx, ny = x1 - x0 + 1, y1 - y0 + 1
    box = 8
    # a triangle whose box holds no pixel centre (nx or ny <= 0: most leaves of a big card at
    # this resolution) marks only its centroid's pixel, done above
    fits = (nx <= box) & (ny <= box)
    span = np.maximum(nx, ny)
    lo_span = 0
    for b in (1, 2, 4, box):  # pixel boxes of b x b, so a 1-pixel leaf tests 1 centre, not 64
        small = fits & (span > lo_span) & (span <= b) & (nx > 0) & (ny > 0)
        lo_span = b
        if not small.any():
            continue
        t = px[small]
        gx = x0[small, None] + np.tile(np.arange(b), b)[None]
        gy = y0[small, None] + np.repeat(np.arange(b), b)[None]
        inside = (gx <= x1[small, None]) & (gy <= y1[small, None])
        cx, cy = gx + 0.5, gy + 0.5
        edge = []
        for i in range(3):
            a, c = t[:, i], t[:, (i + 1) % 3]
            edge.append((c[:, 0, None] - a[:, 0, None]) * (cy - a[:, 1, None])
                        - (c[:, 1, None] - a[:, 1, None]) * (cx - a[:, 0, None]))
        e = np.stack(edge)
        inside &= np.all(e >= 0, axis=0) | np.all(e <= 0, axis=0)
        inside &= (gx >= 0) & (gx < w) & (gy >= 0) & (gy < h)
        mask[gy[inside], gx[inside]] = True
    big = np.flatnonzero(~fits)
    if len(big):
        from PIL import Image, ImageDraw

        img = Image.new("1", (w, h), 0)
        draw = ImageDraw.Draw(img)
        for tri in px[big].tolist():
            draw.polygon([(x - 0.5, y - 0.5) for x, y in tri], fill=1)
        mask |= np.asarray(img, bool)
    return float(mask.mean())
