"""The sun table's gain per angle between camera and sun, fitted against the original plant.

A billboard cloud flattens each leaf onto its plane, and from a camera it shows surface the
plant hides: on the pine and the oak only 55-60 % of what the billboards show is seen on the
plant itself, the rest lies deeper in the crown, where it is darker. A texel's sun table
(``pipeline.bake.sun_table``) holds the lit fraction of its own surface, so the billboards show
too little lit surface, most of all from the sun's side, where the plant shows what the sun
lights (the hot spot; docs/accuracy/ground-truth.md, "The hot spot, seen").

The bake measures that on the plant it has: from each table direction below CAMERA_MAX_ELEVATION
as a camera (orthographic, CAMERA_RAYS x CAMERA_RAYS rays over the bounding sphere), the lit
fraction of the plant's own first hits on leaves (of ORIGINAL_HITS first hits drawn, a ray
toward every table direction as a sun; computed once per plant and kept for the coarser levels
of detail), over the table's mean at the first hits on the flattened cloud (each
billboard's faces projected onto its plane, the alpha rule unchanged); both summed in
SUN_GAIN_BINS bins of the angle between camera and sun. The renderer multiplies the table by
the gain read at its own camera's angle to the sun (capped at 1; the billboard shader's
``own_sun`` times ``gain_at``). Leaves only: the bark mesh keeps the shadow map.
"""
from __future__ import annotations

import numpy as np

from pipeline.bake.sun_table import grid_directions, sun_occluded
from pipeline.model import SUN_GAIN_BINS, BillboardCloud, Plant
from pipeline.transfer.stage import TransferSettings, make_backend, prepare_scene

# table directions below this elevation (degrees) are the cameras of the fit
CAMERA_MAX_ELEVATION = 50.0
# rays per side of each camera's orthographic grid
CAMERA_RAYS = 64
# the plant's first hits per camera whose rays toward every table direction give its lit fraction
ORIGINAL_HITS = 400


def flattened(plant: Plant, cloud: BillboardCloud) -> tuple[Plant, np.ndarray]:
    """(the plant with each billboard's faces projected onto its plane, three vertices a face and
    the same face order, materials and alpha; (F,) int64 billboard of each face, -1 for bark)."""
    tri = plant.positions[plant.faces].copy()
    owner = np.full(plant.n_faces, -1, np.int64)
    for i, bb in enumerate(cloud.billboards):
        f = np.asarray(bb.faces, np.int64)
        n = np.asarray(bb.normal, np.float64)
        tri[f] -= ((tri[f] @ n) - bb.offset)[..., None] * n
        owner[f] = i
    flat = Plant(name=f"{plant.name} flattened", positions=tri.reshape(-1, 3),
                 faces=np.arange(3 * plant.n_faces, dtype=np.int32).reshape(-1, 3), uvs=plant.uvs,
                 face_material=plant.face_material, materials=plant.materials,
                 double_sided=plant.double_sided, leaf_id=plant.leaf_id)
    return flat, owner


def first_hits(plant: Plant, scene, backend, v: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """First alpha-tested hits (world points (M, 3), faces (M,) int64) of size x size parallel
    rays coming from direction v (unit, toward the camera) over the plant's bounding sphere."""
    lo, hi = plant.positions.min(0), plant.positions.max(0)
    c, r = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    v = np.asarray(v, np.float64)
    up = np.array([0.0, 1.0, 0.0]) if abs(v[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    u = np.cross(up, v)
    u /= np.linalg.norm(u)
    w = np.cross(v, u)
    g = np.linspace(-r, r, size)
    x, y = np.meshgrid(g, g)
    o = c + 2 * r * v + x.reshape(-1, 1) * u + y.reshape(-1, 1) * w
    d = np.broadcast_to((-v).astype(np.float32), o.shape).copy()
    face, t, _, _ = backend.closest(scene.to_local(o).astype(np.float32), d, None)
    hit = face >= 0
    return o[hit] - (t[hit, None] * scene.scale) * v, face[hit].astype(np.int64)


def bin_centres(bins: int = SUN_GAIN_BINS) -> np.ndarray:
    """(bins,) float64 degrees: the centres of the gain's angle bins over 0-180."""
    return (np.arange(bins) + 0.5) * 180.0 / bins


def gain_at(gain: np.ndarray, angle) -> np.ndarray:
    """The gain (bins,) read at angles (...) in degrees between camera and sun: linear between
    bin centres, the first and last centre's value beyond them (the shader's ``gain_at``)."""
    gain = np.asarray(gain, np.float64)
    return np.interp(np.asarray(angle, np.float64), bin_centres(len(gain)), gain)


def finish(orig: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(bins,) float32 gain from the binned sums of the plant's seen lit fraction and the table's;
    a bin without pairs takes its neighbours' value interpolated in angle (1 without any)."""
    orig, table = np.asarray(orig, np.float64), np.asarray(table, np.float64)
    centres = bin_centres(len(orig))
    ok = table > 1e-9
    if not ok.any():
        return np.ones(len(orig), np.float32)
    return np.interp(centres, centres[ok], orig[ok] / table[ok]).astype(np.float32)


def seen_lit(plant: Plant, scene, backend, v: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """The plant's own side of the fit from camera direction v: (faces (K,) of ORIGINAL_HITS of
    its first hits, lit (K, SUN_TABLE_DIRECTIONS) float32 toward each table direction). It
    depends on the plant only, not on the cloud."""
    dirs = grid_directions()
    p, f = first_hits(plant, scene, backend, v, CAMERA_RAYS)
    k = rng.choice(len(f), min(ORIGINAL_HITS, len(f)), replace=False)
    p, f = p[k], f[k]
    src = np.repeat(np.arange(len(f)), len(dirs))
    fn = plant.face_normals().astype(np.float64)
    occ = sun_occluded(scene, backend, p[src], fn[f[src]], f[src], np.tile(dirs, (len(f), 1)))
    return f, (1.0 - occ.reshape(len(f), len(dirs))).astype(np.float32)


def fit_gain(plant: Plant, cloud: BillboardCloud, scene, backend, table_at,
             settings: TransferSettings | None = None, seed: int = 0, bins: int = SUN_GAIN_BINS,
             cache: dict | None = None) -> np.ndarray:
    """The gain (bins,) float32 (module docstring). ``scene``/``backend``: the original plant's
    ray scene (the table's); ``table_at(billboard, side, points)`` -> (M, SUN_TABLE_DIRECTIONS)
    the baked table at world points on a billboard's plane, side 0 its front; ``settings``: the
    flattened cloud's ray backend (the table's). ``cache``: a dict shared by one plant's bakes
    (the level-of-detail chain's), which keeps the plant's own side (``seen_lit``) for the next."""
    dirs = grid_directions()
    flat, owner = flattened(plant, cloud)
    ts = settings or TransferSettings()
    fscene = prepare_scene(flat, ts)
    fbackend = make_backend(fscene, ts)
    cameras = dirs[np.degrees(np.arcsin(np.clip(dirs[:, 1], -1.0, 1.0))) < CAMERA_MAX_ELEVATION]
    own = cache.get("sun_gain_seen_lit") if cache is not None else None
    if own is None:
        rng = np.random.default_rng(seed)
        own = [seen_lit(plant, scene, backend, v, rng) for v in cameras]
        if cache is not None:
            cache["sun_gain_seen_lit"] = own
    orig_sum, table_sum = np.zeros(bins), np.zeros(bins)
    for v, (f, lit) in zip(cameras, own):
        leaf = owner[f] >= 0  # this cloud's billboarded faces (its bark mesh keeps the shadow map)
        q, g = first_hits(flat, fscene, fbackend, v, CAMERA_RAYS)
        shown = owner[g] >= 0
        if not leaf.any() or not shown.any():
            continue
        orig = lit[leaf].mean(0)
        q, g = q[shown], g[shown]
        tab = np.zeros(len(dirs))
        for b in np.unique(owner[g]):
            sel = owner[g] == b
            bb = cloud.billboards[int(b)]
            tab += table_at(int(b), 0 if v @ bb.normal >= 0 else 1, q[sel]).sum(0)
        tab /= len(g)
        ang = np.degrees(np.arccos(np.clip(dirs @ v, -1.0, 1.0)))
        idx = np.minimum((ang * bins / 180.0).astype(np.int64), bins - 1)
        orig_sum += np.bincount(idx, orig, bins)
        table_sum += np.bincount(idx, tab, bins)
    return finish(orig_sum, table_sum)
