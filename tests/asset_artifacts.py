"""Small hand-made pipeline artifacts (plant, transfer, cloud, baked textures, plan) for the
export / usd_read tests: every field filled with values a round trip can get wrong."""
from __future__ import annotations

import numpy as np
import trimesh

from pipeline.model import (
    BOUNCE_COEFFS,
    SUN_CHANNELS,
    Atlas,
    AtlasPlacement,
    BakedTextures,
    BarkMesh,
    Billboard,
    BillboardCloud,
    EffectPlan,
    Material,
    Plant,
    Transfer,
)


def _card(center, u, v):
    c, u, v = (np.asarray(x, np.float64) for x in (center, u, v))
    p = np.stack([c - u - v, c + u - v, c + u + v, c - u + v])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], np.float32)
    return p, f, uv


def make_plant(seed: int = 0) -> Plant:
    """Three leaf cards (two on one plane) and a bark cylinder; leaf texture 8x8 RGBA."""
    rng = np.random.default_rng(seed)
    cards = [_card((0.0, 1.0, 0.0), (0.2, 0, 0), (0, 0.2, 0)),
             _card((0.5, 1.2, 0.0), (0.2, 0, 0), (0, 0.2, 0)),
             _card((0.0, 1.5, 0.3), (0.2, 0, 0), (0, 0, 0.2))]
    cyl = trimesh.creation.cylinder(radius=0.05, height=1.0, sections=8)
    cyl.apply_translation((0, 0.5, 0))
    positions, faces, uvs, leaf_id = [], [], [], []
    off = 0
    for i, (p, f, uv) in enumerate(cards):
        positions.append(p)
        faces.append(f + off)
        uvs.append(uv)
        leaf_id += [i, i]
        off += len(p)
    positions.append(np.asarray(cyl.vertices, np.float64) + rng.normal(0, 1e-9, cyl.vertices.shape))
    faces.append(np.asarray(cyl.faces) + off)
    uvs.append(rng.uniform(0, 1, (len(cyl.faces), 3, 2)).astype(np.float32))
    leaf_id += [-1] * len(cyl.faces)
    nleaf = 6
    face_material = np.r_[np.zeros(nleaf, np.int32), np.ones(len(cyl.faces), np.int32)]
    tex = rng.integers(0, 256, (8, 8, 4), dtype=np.uint8)
    tex[..., 3] = np.where(rng.uniform(size=(8, 8)) > 0.3, 255, 0)
    leaf = Material("leaf green", base_color=np.array([0.9, 1.0, 0.8, 1.0], np.float32),
                    texture=tex, alpha_mode="MASK", alpha_cutoff=0.4, double_sided=True,
                    role="leaf", reflectance=np.array([0.05, 0.13, 0.03], np.float32),
                    transmittance=np.array([0.04, 0.14, 0.02], np.float32))
    bark = Material("bark", base_color=np.array([0.3, 0.2, 0.1, 1.0], np.float32))
    plant = Plant(name="test plant", positions=np.concatenate(positions),
                  faces=np.concatenate(faces).astype(np.int32),
                  uvs=np.concatenate(uvs).astype(np.float32), face_material=face_material,
                  materials=[leaf, bark], leaf_id=np.array(leaf_id, np.int32),
                  source_sha256="ab" * 32, cleanup_report={"merged_twins": 3},
                  warnings=["test warning"])
    return plant


def make_transfer(plant: Plant, bands: int = 3, sides: int = 2, channels: int = 3,
                  seed: int = 1) -> Transfer:
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(0, 0.3, (plant.n_vertices, sides, channels, bands * bands)).astype(np.float32)
    bounce = rng.normal(0, 0.05, (plant.n_vertices, sides, channels, BOUNCE_COEFFS)).astype(np.float32)
    return Transfer(coeffs=coeffs, bands=bands, effects=["shadowing", "translucency", "interreflection"],
                    samples=64, seed=seed, backend="numpy", stats={"rays": 1234}, bounce=bounce)


def make_cloud(plant: Plant, transfer: Transfer) -> BillboardCloud:
    leaf = np.flatnonzero(plant.is_leaf_face())
    bark = np.flatnonzero(~plant.is_leaf_face()).astype(np.int32)
    bbs = []
    for faces, n, u in ((leaf[:4], (0, 0, 1.0), (1.0, 0, 0)), (leaf[4:], (1.0, 0, 0), (0, 0, -1.0))):
        n, u = np.array(n), np.array(u)
        v = np.cross(n, u)
        pts = plant.positions[plant.faces[faces].reshape(-1)]
        pu, pv = pts @ u, pts @ v
        off = float(np.mean(pts @ n))
        origin = n * off + u * pu.min() + v * pv.min()
        bbs.append(Billboard(normal=n, offset=off, origin=origin, axis_u=u, axis_v=v,
                             size=np.array([np.ptp(pu), np.ptp(pv)]), faces=faces.astype(np.int32),
                             max_error=float(np.abs(pts @ n - off).max()), coverage=0.6))
    used = np.unique(plant.faces[bark])
    remap = np.full(plant.n_vertices, -1, np.int64)
    remap[used] = np.arange(len(used))
    bark_mesh = BarkMesh(positions=plant.positions[used], faces=remap[plant.faces[bark]].astype(np.int32),
                         uvs=plant.uvs[bark], face_material=plant.face_material[bark],
                         coeffs=transfer.coeffs[used])
    return BillboardCloud(billboards=bbs, bark_faces=bark, bark_mesh=bark_mesh, epsilon=0.01,
                          stats={"billboards": 2, "max_error": max(b.max_error for b in bbs)})


def make_atlas(size: int, sides: int, kc: int, rng, channels: int = 3) -> Atlas:
    color, sh = [], [[] for _ in range(sides)]
    sun, bounce = [[] for _ in range(sides)], [[] for _ in range(sides)]
    s = size
    while s >= 1:
        c = rng.uniform(0, 1, (s, s, 4)).astype(np.float32)
        c[..., 3] = (rng.uniform(size=(s, s)) > 0.5).astype(np.float32)
        color.append(c)
        for side in range(sides):
            sh[side].append(rng.normal(0, 0.5, (s, s, kc)).astype(np.float32))
            sun[side].append(rng.normal(0, 0.5, (s, s, SUN_CHANNELS)).astype(np.float32))
            if s < size:  # the bounce chain starts at the SH chain's level 1 (model.Atlas)
                bounce[side].append(rng.normal(0, 0.1, (s, s, channels * BOUNCE_COEFFS)).astype(np.float32))
        s //= 2
    return Atlas(color=color, sh=sh, coverage_threshold=0.4, sun=sun, bounce=bounce)


def make_baked(cloud: BillboardCloud, transfer: Transfer, seed: int = 2) -> BakedTextures:
    rng = np.random.default_rng(seed)
    k, c = transfer.channels, transfer.bands ** 2
    atlases = [make_atlas(16, transfer.sides, k * c, rng, k), make_atlas(8, transfer.sides, k * c, rng, k)]
    placements = [AtlasPlacement(0, 2, 1, 12, 10), AtlasPlacement(1, 1, 2, 6, 5)]
    return BakedTextures(atlases=atlases, placements=placements[:len(cloud.billboards)],
                         texels_per_meter=40.0, bands=transfer.bands, sides=transfer.sides,
                         channels=k, gutter=2, stats={"texels": 320})


def make_plan() -> EffectPlan:
    return EffectPlan(bands=3, samples=64, reasons={"bands": "3 bands: test"}, forced=["samples"])


def make_all(seed: int = 0):
    plant = make_plant(seed)
    transfer = make_transfer(plant)
    cloud = make_cloud(plant, transfer)
    baked = make_baked(cloud, transfer)
    return plant, transfer, cloud, baked, make_plan()


def assert_same(a, b, where: str = "artifact", float32_ok: bool = False) -> None:
    """Recursive equality of artifacts: dataclasses field by field, arrays by value."""
    import dataclasses
    from pathlib import Path

    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}", float32_ok)
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, f"{where}: shape {a.shape} != {b.shape}"
        if float32_ok and a.dtype.kind == "f":
            assert np.allclose(a, b, rtol=0, atol=1e-6 * max(1.0, float(np.abs(a).max(initial=0)))), where
        else:
            assert np.array_equal(a, b), f"{where}: values differ"
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]", float32_ok)
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]", float32_ok)
    elif isinstance(a, Path) or isinstance(b, Path):
        assert str(a) == str(b), f"{where}: {a} != {b}"
    elif isinstance(a, float) or isinstance(b, float):
        assert float(a) == float(b), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"
