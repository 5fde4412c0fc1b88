"""Procedural example plants made by the project itself (deterministic for a seed).

``generate_plant(kind, seed=0, size=None) -> Plant`` and ``write_example(kind, path, seed=0,
size=None) -> Path`` (OBJ+MTL+PNG or GLB by suffix). Kinds:

* ``broadleaf``: 6-10 m tree, trunk and two branch levels as tapered tubes, alpha-cut leaf
  cards (generator-drawn RGBA leaf texture).
* ``conifer``: 8-12 m, straight trunk, whorls of drooping branches, needle-spray cards.
* ``shrub``: 1-2 m, several stems from the base, small rounder leaves.
* ``grass``: ~0.5 m tuft of curved alpha-cut blades, double-sided, no bark.

``size`` is the target triangle count (100 .. 5e6; default per kind): branch count and tube
resolution grow with it (bark takes ~30 %), leaf cards fill the rest (2 triangles each), and
leaves shrink as they multiply so the crown keeps its look. Everything is vectorised numpy.
Origin at the base of the plant, Y up, metres. Tube seams duplicate vertices (u = 0 and 1) and
every card has its own 4 vertices, as plant exporters do; cleanup welds the seams.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.examples import leaf_texture
from pipeline.examples.glb import float_bits, glb_bytes, png_bytes, unique_rows
from pipeline.color import srgb_to_linear
from pipeline.errors import SettingsError
from pipeline.model import Material, Plant
from pipeline.load.dispatch import LoadSettings, decide_material
from pipeline.load.obj import obj_rows

KINDS = ("broadleaf", "conifer", "shrub", "grass")
DEFAULT_SIZE = {"broadleaf": 20000, "conifer": 20000, "shrub": 10000, "grass": 4000}
MIN_SIZE, MAX_SIZE = 100, 5_000_000
UP = np.array([0.0, 1.0, 0.0])


# ---------------------------------------------------------------------------------------------
# geometry building blocks


@dataclass
class Branches:
    """K branches with analytic centrelines c(s) = start + length * (s * dir + s^2 * bend),
    s in [0, 1]; radius tapers linearly from r0 to r1."""

    start: np.ndarray  # (K, 3)
    dir: np.ndarray  # (K, 3) unit
    length: np.ndarray  # (K,)
    bend: np.ndarray  # (K, 3)
    r0: np.ndarray  # (K,)
    r1: np.ndarray  # (K,)

    def __len__(self) -> int:
        return len(self.length)

    def point(self, s: np.ndarray, k: np.ndarray | None = None) -> np.ndarray:
        """s (K, n) or (n,) with k (n,) branch ids -> points (..., 3)."""
        if k is None:
            s3 = s[..., None]
            return self.start[:, None] + self.length[:, None, None] * (
                s3 * self.dir[:, None] + s3 * s3 * self.bend[:, None])
        s3 = s[:, None]
        return self.start[k] + self.length[k, None] * (s3 * self.dir[k] + s3 * s3 * self.bend[k])

    def tangent(self, s: np.ndarray, k: np.ndarray) -> np.ndarray:
        t = self.dir[k] + 2.0 * s[:, None] * self.bend[k]
        return t / np.linalg.norm(t, axis=1, keepdims=True)

    def radius(self, s: np.ndarray, k: np.ndarray) -> np.ndarray:
        return self.r0[k] + (self.r1[k] - self.r0[k]) * s


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _perpendicular(t: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each row of t."""
    ref = np.where(np.abs(t[:, 1:2]) < 0.9, UP, np.array([1.0, 0.0, 0.0]))
    return _unit(np.cross(t, ref))


def tubes(br: Branches, sides: int, segments: int):
    """Tapered open tubes along the branches -> positions (K*(S+1)*(R+1), 3), faces, vertex uv.
    Ring j = 0 and j = R are duplicates (the UV seam)."""
    K, R, S = len(br), sides, segments
    s = np.linspace(0.0, 1.0, S + 1)
    centre = br.point(np.broadcast_to(s, (K, S + 1)))  # (K, S+1, 3)
    tan = br.dir[:, None] + 2.0 * s[None, :, None] * br.bend[:, None]
    tan = _unit(tan)
    n0 = _perpendicular(br.dir)  # one reference per tube, projected per ring
    nrm = _unit(n0[:, None] - np.sum(n0[:, None] * tan, axis=2, keepdims=True) * tan)
    bin_ = np.cross(tan, nrm)
    rad = br.r0[:, None] + (br.r1 - br.r0)[:, None] * s[None]
    theta = np.linspace(0.0, 2 * np.pi, R + 1)
    ring = np.cos(theta)[None, None, :, None] * nrm[:, :, None] + np.sin(theta)[None, None, :, None] * bin_[:, :, None]
    pos = centre[:, :, None] + rad[:, :, None, None] * ring  # (K, S+1, R+1, 3)
    uv = np.stack(np.broadcast_arrays((theta / (2 * np.pi))[None, :], s[:, None]), axis=-1)
    uv = np.broadcast_to(uv, (K, S + 1, R + 1, 2))
    i, j = np.meshgrid(np.arange(S), np.arange(R), indexing="ij")
    a = i * (R + 1) + j
    b = a + 1
    c = a + (R + 1) + 1
    d = a + (R + 1)
    quad = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2).reshape(-1, 3)
    offs = (np.arange(K) * (S + 1) * (R + 1))[:, None, None]
    faces = (quad[None] + offs).reshape(-1, 3)
    return pos.reshape(-1, 3), faces, uv.reshape(-1, 2).astype(np.float32)


def cards(anchor, direction, normal_hint, length, width):
    """Leaf cards: stem at ``anchor``, extending ``length`` along ``direction``, facing
    ``normal_hint``. -> positions (4L, 3), faces (2L, 3), vertex uv (4L, 2); uv (0,0) and (1,0)
    at the stem, v along the leaf."""
    d = _unit(direction)
    side = _unit(np.cross(d, normal_hint))
    bad = np.linalg.norm(np.cross(d, normal_hint), axis=1) < 1e-6
    if bad.any():
        side[bad] = _perpendicular(d[bad])
    hw = (0.5 * width)[:, None] * side
    tip = length[:, None] * d
    pos = np.stack([anchor - hw, anchor + hw, anchor + hw + tip, anchor - hw + tip], axis=1)
    L = len(anchor)
    base = (np.arange(L) * 4)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    uv = np.tile(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32), (L, 1))
    return pos.reshape(-1, 3), faces, uv


def spawn(parent: Branches, n_per: int, s_lo: float, s_hi: float, angle_deg, rng,
          length_frac, radius_frac: float, up_bias: float, droop: float) -> Branches:
    """n_per children per parent branch, attached at s in [s_lo, s_hi], leaving the parent at
    ``angle_deg`` (lo, hi) with a random roll (golden-angle spaced)."""
    K = len(parent)
    k = np.repeat(np.arange(K), n_per)
    n = len(k)
    s = s_lo + (s_hi - s_lo) * (np.tile((np.arange(n_per) + rng.uniform(0.2, 0.8, n_per)) / n_per, K))
    s = np.clip(s + rng.uniform(-0.03, 0.03, n), 0.0, 1.0)
    t = parent.tangent(s, k)
    nv = _perpendicular(t)
    bv = np.cross(t, nv)
    roll = np.arange(n) * 2.39996 + rng.uniform(-0.4, 0.4, n)
    ang = np.radians(rng.uniform(angle_deg[0], angle_deg[1], n))
    out = np.cos(roll)[:, None] * nv + np.sin(roll)[:, None] * bv
    d = _unit(np.cos(ang)[:, None] * t + np.sin(ang)[:, None] * out + up_bias * UP)
    length = parent.length[k] * length_frac(s) * rng.uniform(0.8, 1.15, n)
    r0 = parent.radius(s, k) * radius_frac
    bend = np.zeros((n, 3))
    bend[:, 1] = -droop * rng.uniform(0.5, 1.5, n)
    return Branches(parent.point(s, k), d, length, bend, r0, r0 * 0.2)


def _bark_resolution(counts, base_res, budget: int):
    """Largest common scale f of (sides, segments) per level so the bark stays within budget."""
    def res(f):
        return [(max(3, round(r * f)), max(1, round(s * f))) for r, s in base_res]

    def tris(f):
        return sum(k * 2 * r * s for k, (r, s) in zip(counts, res(f)))

    lo, hi = 0.01, 64.0
    for _ in range(40):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if tris(mid) <= budget else (lo, mid)
    return res(lo)


def _leaf_points(br: Branches, n: int, s_lo: float, rng):
    """n points spread over the branches in proportion to their length, s in [s_lo, 1]."""
    w = br.length / br.length.sum()
    k = rng.choice(len(br), size=n, p=w)
    s = rng.uniform(s_lo, 1.0, n)
    return br.point(s, k), br.tangent(s, k), k, s


# ---------------------------------------------------------------------------------------------
# materials


def _materials(kind: str, seed: int) -> list[Material]:
    if kind == "conifer":
        tex, name = leaf_texture.needle_spray(seed), "needles"
    elif kind == "grass":
        tex, name = leaf_texture.grass_blade(seed), "grass_blade"
    elif kind == "shrub":
        tex, name = leaf_texture.broad_leaf(seed, roundness=0.95, color=(0.20, 0.40, 0.14)), "leaf"
    else:
        tex, name = leaf_texture.broad_leaf(seed, roundness=0.85), "leaf"
    leaf = Material(name=name, texture=tex, texture_path=f"{name}.png", alpha_mode="MASK",
                    alpha_cutoff=0.5, double_sided=True)
    bark_rgb = {"conifer": (0.30, 0.22, 0.16), "shrub": (0.35, 0.28, 0.20)}.get(kind, (0.36, 0.29, 0.22))
    bark = Material(name="bark", base_color=np.array(list(srgb_to_linear(np.asarray(bark_rgb, np.float64))) + [1.0], np.float32))
    settings = LoadSettings()
    mats = [] if kind == "grass" else [decide_material(bark, True, settings)]
    return mats + [decide_material(leaf, True, settings)]


# ---------------------------------------------------------------------------------------------
# the plants


def _tree(kind: str, rng, size: int):
    """Trees and shrubs: returns list of (positions, faces, vertex_uv, material_index)."""
    q = size / 1000.0
    if kind == "broadleaf":
        height = rng.uniform(6.0, 10.0)
        r_base = 0.03 * height
        trunk = Branches(np.zeros((1, 3)), _unit(np.array([[rng.uniform(-0.05, 0.05), 1.0, rng.uniform(-0.05, 0.05)]])),
                         np.array([height]), np.array([[rng.uniform(-0.03, 0.03), 0.0, rng.uniform(-0.03, 0.03)]]),
                         np.array([r_base]), np.array([r_base * 0.25]))
        n1 = int(np.clip(round(5 * q ** 0.3), 4, 60))
        n2 = int(np.clip(round(3 * q ** 0.25), 2, 25))
        lvl1 = spawn(trunk, n1, 0.35, 0.92, (40, 65), rng, lambda s: 0.55 * (1.0 - 0.6 * (s - 0.35) / 0.6),
                     0.55, 0.25, 0.15)
        lvl2 = spawn(lvl1, n2, 0.25, 0.95, (35, 60), rng, lambda s: 0.45 * (1.0 - 0.4 * s), 0.6, 0.3, 0.1)
        levels = [trunk, lvl1, lvl2]
        base_res = [(10, 12), (6, 6), (4, 3)]
        leaf_on, leaf_s0 = [lvl2, lvl1], (0.15, 0.6)
        leaf_len0, aspect = 0.5, 0.5
    elif kind == "conifer":
        height = rng.uniform(8.0, 12.0)
        r_base = 0.025 * height
        trunk = Branches(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), np.array([height]), np.zeros((1, 3)),
                         np.array([r_base]), np.array([r_base * 0.1]))
        n1 = int(np.clip(round(14 * q ** 0.3), 10, 150))
        n2 = int(np.clip(round(2 * q ** 0.25), 2, 16))
        lvl1 = spawn(trunk, n1, 0.12, 0.97, (75, 95), rng, lambda s: 0.32 * (1.0 - s) ** 0.9 + 0.03,
                     0.35, 0.0, 0.12)
        lvl2 = spawn(lvl1, n2, 0.2, 0.9, (40, 55), rng, lambda s: 0.35 * (1.0 - 0.5 * s), 0.5, 0.0, 0.05)
        levels = [trunk, lvl1, lvl2]
        base_res = [(8, 16), (4, 4), (3, 2)]
        leaf_on, leaf_s0 = [lvl1, lvl2], (0.1, 0.1)
        leaf_len0, aspect = 0.45, 0.6
    else:  # shrub
        height = rng.uniform(1.0, 2.0)
        n0 = int(np.clip(round(5 * q ** 0.2), 4, 14))
        az = np.arange(n0) * 2.39996 + rng.uniform(-0.3, 0.3, n0)
        tilt = np.radians(rng.uniform(10, 35, n0))
        d = np.stack([np.sin(tilt) * np.cos(az), np.cos(tilt), np.sin(tilt) * np.sin(az)], axis=1)
        start = np.stack([0.05 * np.cos(az), np.zeros(n0), 0.05 * np.sin(az)], axis=1)
        length = height * rng.uniform(0.75, 1.1, n0)
        bend = np.zeros((n0, 3))
        bend[:, 1] = -0.1
        stems = Branches(start, d, length, bend, np.full(n0, 0.02 * height), np.full(n0, 0.005 * height))
        n2 = int(np.clip(round(4 * q ** 0.25), 3, 25))
        lvl2 = spawn(stems, n2, 0.2, 0.95, (35, 60), rng, lambda s: 0.45 * (1.0 - 0.4 * s), 0.6, 0.2, 0.08)
        levels = [stems, lvl2]
        base_res = [(6, 8), (4, 3)]
        leaf_on, leaf_s0 = [lvl2, stems], (0.05, 0.4)
        leaf_len0, aspect = 0.25, 0.6

    counts = [len(b) for b in levels]
    res = _bark_resolution(counts, base_res, int(0.3 * size))
    parts = []
    for br, (r, s) in zip(levels, res):
        p, f, uv = tubes(br, r, s)
        parts.append((p, f, uv, 0))
    bark_tris = sum(len(p[1]) for p in parts)
    n_leaves = max(1, (size - bark_tris) // 2)
    # leaves shrink as they multiply so the crown keeps roughly its look
    leaf_len = float(np.clip(leaf_len0 * (n_leaves / 300.0) ** -0.33, 0.04 * leaf_len0 / 0.5, leaf_len0 * 1.2))
    n_main = int(round(0.8 * n_leaves))
    anchors, tangents, lens = [], [], []
    for br, s0, n in zip(leaf_on, leaf_s0, (n_main, n_leaves - n_main)):
        if n == 0:
            continue
        pt, tg, _, _ = _leaf_points(br, n, s0, rng)
        anchors.append(pt)
        tangents.append(tg)
    anchor = np.concatenate(anchors)
    tangent = np.concatenate(tangents)
    n = len(anchor)
    # leaves leave the twig sideways and a little up; facing mostly up/out
    out = _unit(np.cross(tangent, _unit(rng.standard_normal((n, 3)))))
    lean = 0.35 if kind != "conifer" else 0.15
    direction = _unit(0.6 * tangent + out + lean * UP + 0.2 * rng.standard_normal((n, 3)))
    normal_hint = _unit(UP + 0.8 * rng.standard_normal((n, 3)))
    if kind == "conifer":
        direction = _unit(tangent + 0.25 * rng.standard_normal((n, 3)))
        normal_hint = _unit(UP + 0.3 * rng.standard_normal((n, 3)))
    length = leaf_len * rng.uniform(0.75, 1.25, n)
    p, f, uv = cards(anchor, direction, normal_hint, length, aspect * length)
    parts.append((p, f, uv, 1))
    return parts


def _grass(rng, size: int):
    k = int(np.clip(round(4 * (size / 1000.0) ** 0.2), 4, 16))  # segments per blade
    n = max(1, size // (2 * k))
    height = rng.uniform(0.35, 0.6, n) * (1.0 - 0.3 * rng.random(n) ** 2)
    r = 0.08 * np.sqrt(rng.random(n))
    az = rng.uniform(0, 2 * np.pi, n)
    root = np.stack([r * np.cos(az), np.zeros(n), r * np.sin(az)], axis=1)
    lean_az = az + rng.uniform(-0.6, 0.6, n)
    lean = np.radians(rng.uniform(5, 40, n)) * (0.4 + r / 0.08)
    out = np.stack([np.cos(lean_az), np.zeros(n), np.sin(lean_az)], axis=1)
    width = rng.uniform(0.006, 0.012, n)
    t = np.linspace(0.0, 1.0, k + 1)
    # blade spine bends over with height (quadratic in t); side vector horizontal, across
    ang = lean[:, None] * (0.4 + 1.2 * t[None])  # (n, k+1) angle from vertical
    step = height[:, None] / k
    dirs = np.sin(ang)[..., None] * out[:, None] + np.cos(ang)[..., None] * UP
    spine = root[:, None] + np.concatenate([np.zeros((n, 1, 3)), np.cumsum(dirs[:, :-1] * step[..., None], axis=1)], axis=1)
    side = _unit(np.cross(out, UP))
    twist = rng.uniform(-0.5, 0.5, n)
    side = _unit(side + twist[:, None] * out)
    hw = (0.5 * width)[:, None, None] * side[:, None]
    pos = np.stack([spine - hw, spine + hw], axis=2)  # (n, k+1, 2, 3)
    uv = np.stack(np.broadcast_arrays(np.array([0.0, 1.0])[None, :], t[:, None]), axis=-1)  # (k+1, 2, 2)
    uv = np.broadcast_to(uv, (n, k + 1, 2, 2)).astype(np.float32)
    i = np.arange(k)
    a, b, c, d = 2 * i, 2 * i + 1, 2 * i + 3, 2 * i + 2
    quad = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], 1).reshape(-1, 3)
    faces = (quad[None] + (np.arange(n) * 2 * (k + 1))[:, None, None]).reshape(-1, 3)
    return [(pos.reshape(-1, 3), faces, uv.reshape(-1, 2), 0)]


def generate_plant(kind: str, seed: int = 0, size: int | None = None) -> Plant:
    """A deterministic procedural plant of about ``size`` triangles (see module docstring)."""
    if kind not in KINDS:
        raise SettingsError(f"unknown example kind {kind!r} (choose from {', '.join(KINDS)})")
    size = DEFAULT_SIZE[kind] if size is None else size
    if not isinstance(size, (int, np.integer)) or not (MIN_SIZE <= size <= MAX_SIZE):
        raise SettingsError(f"--size must be an integer triangle count in [{MIN_SIZE}, {MAX_SIZE}], not {size!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SettingsError(f"--seed must be a non-negative integer, not {seed!r}")
    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    parts = _grass(rng, int(size)) if kind == "grass" else _tree(kind, rng, int(size))
    materials = _materials(kind, int(seed))
    positions, faces, uvs, fmat = [], [], [], []
    off = 0
    for p, f, uv, m in parts:
        positions.append(p)
        faces.append(f + off)
        uvs.append(uv[f])
        fmat.append(np.full(len(f), m, np.int32))
        off += len(p)
    pos = np.concatenate(positions)
    pos[:, 1] -= min(0.0, pos[:, 1].min())  # nothing below the ground plane y = 0
    return Plant(
        name=f"{kind}_s{seed}",
        positions=pos.astype(np.float64),
        faces=np.concatenate(faces).astype(np.int32),
        uvs=np.concatenate(uvs).astype(np.float32),
        face_material=np.concatenate(fmat),
        materials=materials,
    )


# ---------------------------------------------------------------------------------------------
# writers


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "material"


OBJ_POSITION_DIGITS = 7  # significant digits of an example OBJ's ``v`` lines (float32's, ~1e-7)


def write_obj(plant: Plant, path: Path, digits: int = OBJ_POSITION_DIGITS) -> dict[Path, bytes]:
    """OBJ + MTL + one PNG per textured material (``map_Kd`` and ``map_d`` name the same PNG),
    positions printed with ``digits`` significant digits. Returns {path: bytes} (written by the
    caller atomically)."""
    path = Path(path)
    stem = path.stem
    files: dict[Path, bytes] = {}
    mtl = [f"# plantbake example {plant.name}"]
    for m in plant.materials:
        kd = np.asarray(m.base_color, np.float64)
        mtl += [f"newmtl {m.name}", f"Kd {kd[0]:.6f} {kd[1]:.6f} {kd[2]:.6f}", f"d {kd[3]:.6f}"]
        if m.texture is not None:
            png = f"{stem}_{_safe_name(m.name)}.png"
            files[path.with_name(png)] = png_bytes(m.texture)
            mtl += [f"map_Kd {png}", f"map_d {png}"]
    files[path.with_suffix(".mtl")] = ("\n".join(mtl) + "\n").encode()

    corner_uv = plant.uvs.reshape(-1, 2)
    first, vt_index = unique_rows(float_bits(corner_uv))
    vt = corner_uv[first]
    order = np.argsort(plant.face_material, kind="stable")
    v = plant.positions
    chunks = [f"# plantbake example {plant.name}: {plant.n_faces} triangles\nmtllib {stem}.mtl\n"]
    d = int(digits)
    chunks.append(obj_rows(f"v %.{d}g %.{d}g %.{d}g\n", v))
    chunks.append(obj_rows("vt %.7g %.7g\n", vt.astype(np.float64)))
    fv = plant.faces.astype(np.int64) + 1
    ft = vt_index.reshape(-1, 3) + 1
    fm = plant.face_material[order]
    bounds = np.flatnonzero(np.diff(fm)) + 1
    for run in np.split(order, bounds):
        if len(run) == 0:
            continue
        chunks.append(f"usemtl {plant.materials[plant.face_material[run[0]]].name}\n")
        inter = np.stack([fv[run], ft[run]], axis=2).reshape(len(run), 6)
        chunks.append(obj_rows("f %d/%d %d/%d %d/%d\n", inter))
    files[path] = "".join(chunks).encode()
    return files


def write_glb(plant: Plant, path: Path) -> dict[Path, bytes]:
    """Binary glTF (``pipeline.examples.glb``): one primitive per material, alphaMode MASK +
    cutoff for cut-out materials, doubleSided from the material, textures embedded as PNG; the
    node's translation is ``node_origin`` (float32 positions relative to the plant)."""
    return {Path(path): glb_bytes(plant.positions, plant.faces, plant.face_material, plant.materials,
                                  uvs=plant.uvs, name=plant.name, generator="plantbake examples",
                                  origin=node_origin(plant))}


def node_origin(plant: Plant) -> np.ndarray | None:
    """(3,) the bounds' centre rounded to a multiple of 2^ceil(log2(diameter)), or None where that
    is 0 (a plant about the origin). Positions relative to it keep float32's precision relative
    to the plant's size (at 1e4 m float32 itself is a 1e-3 m grid), and a float32 source is
    written back exactly: its values and the origin are multiples of the positions' ulp, and
    their difference is no larger than they are."""
    lo, hi = plant.bounds()
    d = float(np.linalg.norm(hi - lo))
    if not (d > 0 and np.isfinite(d)):
        return None
    step = 2.0 ** math.ceil(math.log2(d))
    origin = np.round(0.5 * (lo + hi) / step) * step
    return origin if np.any(origin != 0) else None


def write_plant(plant: Plant, path: str | Path, obj_digits: int = OBJ_POSITION_DIGITS) -> Path:
    """Write a Plant as OBJ (+MTL+PNG; positions with ``obj_digits`` significant digits) or GLB
    (float32) by the suffix of ``path``; all files appear atomically (temporary names, then
    rename) so a failure leaves nothing behind."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        files = write_obj(plant, path, obj_digits)
    elif suffix == ".glb":
        files = write_glb(plant, path)
    else:
        raise SettingsError(f"{path}: output must end in .obj or .glb, not {suffix or '(no suffix)'!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = {}
    try:
        for p, data in files.items():
            t = p.with_name(f".{p.name}.tmp{os.getpid()}")
            t.write_bytes(data)
            tmp[p] = t
        for p, t in tmp.items():
            os.replace(t, p)
    finally:
        for t in tmp.values():
            if t.exists():
                t.unlink()
    return path


def write_example(kind: str, path: str | Path, seed: int = 0, size: int | None = None) -> Path:
    """Generate a plant and write it (OBJ+MTL+PNG or GLB by suffix). Returns ``path``."""
    path = Path(path)
    if path.suffix.lower() not in (".obj", ".glb"):
        raise SettingsError(f"{path}: output must end in .obj or .glb, not {path.suffix or '(no suffix)'!r}")
    return write_plant(generate_plant(kind, seed, size), path)
