"""Procedural example plants: determinism, size scaling, realistic shapes, files that load back."""
from __future__ import annotations

import time

import numpy as np
import pytest

from pipeline.errors import SettingsError
from pipeline.examples.generate import KINDS, generate_plant, write_example
from pipeline.load.dispatch import load_plant


@pytest.mark.parametrize("kind", KINDS)
def test_deterministic_for_a_seed(kind):
    a = generate_plant(kind, seed=3, size=3000)
    b = generate_plant(kind, seed=3, size=3000)
    c = generate_plant(kind, seed=4, size=3000)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.faces, b.faces)
    assert np.array_equal(a.uvs, b.uvs)
    assert all(np.array_equal(x.texture, y.texture) for x, y in zip(a.materials, b.materials) if x.texture is not None)
    assert a.positions.shape != c.positions.shape or not np.allclose(a.positions, c.positions)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("size", [1000, 30000])
def test_size_is_the_triangle_count(kind, size):
    p = generate_plant(kind, 0, size)
    assert abs(p.n_faces - size) <= 0.02 * size
    leaf = p.is_leaf_face()
    assert leaf.any()
    if kind != "grass":
        assert 0.1 < (~leaf).mean() < 0.45  # bark takes a fair but minor share


def test_cost_grows_with_size():
    small, big = generate_plant("broadleaf", 0, 2000), generate_plant("broadleaf", 0, 200000)
    assert big.n_faces > 50 * small.n_faces
    # more branches and more leaves, not just finer tubes
    assert big.is_leaf_face().sum() > 50 * small.is_leaf_face().sum()


@pytest.mark.parametrize("kind,lo,hi", [("broadleaf", 6, 10.5), ("conifer", 8, 12.5), ("shrub", 0.8, 2.5),
                                        ("grass", 0.3, 0.7)])
def test_realistic_size_origin_at_base_y_up(kind, lo, hi):
    for seed in (0, 1):
        p = generate_plant(kind, seed, 5000)
        (x0, y0, z0), (x1, y1, z1) = p.bounds()
        assert y0 == pytest.approx(0.0, abs=1e-9)
        assert lo <= y1 <= hi, (kind, y1)
        width = max(x1 - x0, z1 - z0)
        assert width < y1 * 1.6 + 1.0  # taller than wide-ish; Y is up
        assert abs(0.5 * (x0 + x1)) < 0.3 * y1 and abs(0.5 * (z0 + z1)) < 0.3 * y1


@pytest.mark.parametrize("kind", KINDS)
def test_leaf_texture_has_a_real_alpha_mask(kind):
    p = generate_plant(kind, 0, 1000)
    leaf = next(m for m in p.materials if m.role == "leaf")
    a = leaf.texture[..., 3]
    assert leaf.alpha_mode == "MASK" and leaf.double_sided
    assert 0.1 < (a == 0).mean() < 0.9 and (a == 255).mean() > 0.1
    # colour under transparent texels is the leaf colour, not black (no dark fringes)
    assert leaf.texture[a == 0][:, :3].mean() > 20


def test_trunk_faces_point_outwards():
    p = generate_plant("conifer", 0, 2000)  # straight trunk along +Y through the origin
    bark = np.flatnonzero(~p.is_leaf_face())
    c = p.positions[p.faces[bark]].mean(axis=1)
    n = p.face_normals()[bark]
    trunk = (np.hypot(c[:, 0], c[:, 2]) < 0.35) & (c[:, 1] < 2.0)
    radial = c[trunk] * [1, 0, 1]
    assert trunk.sum() > 10
    assert np.all(np.sum(n[trunk] * radial, axis=1) > 0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("suffix", [".obj", ".glb"])
def test_written_files_load_back(tmp_path, kind, suffix):
    src = generate_plant(kind, 2, 2500)
    path = write_example(kind, tmp_path / f"{kind}{suffix}", seed=2, size=2500)
    p = load_plant(path)
    assert p.n_faces == src.n_faces
    assert np.allclose(p.positions[p.faces], src.positions[src.faces], atol=1e-5)
    assert np.allclose(p.uvs, src.uvs, atol=1e-6)
    assert [(m.name, m.role, m.alpha_mode, m.double_sided) for m in p.materials] == \
        [(m.name, m.role, m.alpha_mode, m.double_sided) for m in src.materials]
    for a, b in zip(p.materials, src.materials):
        assert (a.texture is None) == (b.texture is None)
        if a.texture is not None:
            assert np.array_equal(a.texture, b.texture)
    if suffix == ".obj":
        assert (tmp_path / f"{kind}.mtl").exists()
        mtl = (tmp_path / f"{kind}.mtl").read_text()
        assert "map_Kd" in mtl and "map_d" in mtl


def test_bad_parameters():
    with pytest.raises(SettingsError):
        generate_plant("cactus")
    with pytest.raises(SettingsError):
        generate_plant("grass", size=10)
    with pytest.raises(SettingsError):
        generate_plant("grass", seed=-1)
    with pytest.raises(SettingsError):
        write_example("grass", "/tmp/nowhere/plant.fbx")


@pytest.mark.slow
def test_million_triangles_in_seconds():
    t = time.perf_counter()
    p = generate_plant("broadleaf", 0, 1_000_000)
    dt = time.perf_counter() - t
    assert abs(p.n_faces - 1_000_000) < 20_000
    assert dt < 30.0  # ~1 s on an idle core; generous for a shared CPU
