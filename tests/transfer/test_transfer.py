"""Monte Carlo transfer: analytic cases, convergence, backends agree, invariances, robustness."""
import math

import numpy as np
import pytest

from pipeline import sh
from pipeline.errors import InputError, SettingsError
from pipeline.transfer.stage import TransferSettings, compute_transfer, transfer_at_points

from transfer_scenes import cards_plant, leaf_material, quad_plant, sphere_plant


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def test_unoccluded_plane_gives_clamped_cosine():
    tr = compute_transfer(quad_plant(), TransferSettings(samples=1024, bands=4))
    assert tr.coeffs.shape == (4, 1, 1, 16)
    ref = sh.clamped_cosine_coeffs(np.array([0.0, 1.0, 0.0]), 4)
    np.testing.assert_allclose(tr.coeffs[:, 0, 0], np.broadcast_to(ref, (4, 16)), atol=3e-3)


def test_point_inside_closed_sphere_is_zero():
    pts = np.array([[0.0, 0.0, 0.0], [0.2, -0.3, 0.1]])
    nrm = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    out = transfer_at_points(sphere_plant(), pts, nrm, TransferSettings(samples=256, bands=3))
    assert out.shape == (2, 1, 1, 9)
    assert np.all(out == 0.0)


def half_space_reference(n, bands):
    return sh.project(lambda d: (d[:, 1] > 0) * np.maximum(0, d @ n) / math.pi, bands, 400000)


def half_space_points(k, tilt_deg=60.0):
    a = math.radians(tilt_deg)
    n = np.array([math.sin(a), math.cos(a), 0.0])
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(-1, 1, k), np.full(k, 1e-3), rng.uniform(-1, 1, k)], axis=1)
    return pts, np.tile(n, (k, 1)), n


@pytest.mark.parametrize("backend", ["opencl", "embree"])
def test_infinite_occluding_half_space(backend):
    ground = quad_plant(size=1e3)
    pts, nrm, n = half_space_points(32)
    out = transfer_at_points(ground, pts, nrm, TransferSettings(samples=1024, bands=3, backend=backend))
    ref = half_space_reference(n, 3)
    np.testing.assert_allclose(out[:, 0, 0].mean(0), ref, atol=2e-3)
    np.testing.assert_allclose(out[:, 0, 0], np.broadcast_to(ref, (32, 9)), atol=0.03)


def test_error_falls_at_the_expected_rate():
    ground = quad_plant(size=1e3)
    pts, nrm, n = half_space_points(200)
    ref = half_space_reference(n, 3)
    errs = []
    counts = [64, 256, 1024, 4096]
    for s in counts:
        out = transfer_at_points(ground, pts, nrm, TransferSettings(samples=s, bands=3))
        errs.append(np.sqrt(np.mean((out[:, 0, 0] - ref) ** 2)))
    slope = np.polyfit(np.log(counts), np.log(errs), 1)[0]
    # i.i.d. sampling gives -0.5; stratified sampling of a function with an edge about -0.75
    assert -1.1 < slope < -0.55, (errs, slope)
    iid = []
    for s in (64, 1024):
        out = transfer_at_points(ground, pts, nrm, TransferSettings(samples=s, bands=3, sampling="uniform"))
        iid.append(np.sqrt(np.mean((out[:, 0, 0] - ref) ** 2)))
    assert iid[1] < iid[0]
    assert errs[2] < 0.6 * iid[1]  # stratification beats i.i.d. sampling at the same count


def test_backends_agree_on_the_same_sample_set():
    plant = cards_plant(30, seed=1)
    s = TransferSettings(samples=1024, bands=3, seed=3)
    a = compute_transfer(plant, s)
    b = compute_transfer(plant, TransferSettings(samples=1024, bands=3, seed=3, backend="embree"))
    assert a.coeffs.shape == b.coeffs.shape == (plant.n_vertices, 2, 3, 9)
    assert rel_rms(a.coeffs, b.coeffs) < 1e-3
    assert a.stats["rays"] == b.stats["rays"] > 0


@pytest.mark.parametrize("offset,scale", [(1e4, 1.0), (0.0, 1e-3), (0.0, 1e3), (-1e4, 10.0)])
def test_translation_and_scale_invariance(offset, scale):
    plant = cards_plant(20, seed=2)
    s = TransferSettings(samples=256, bands=3)
    ref = compute_transfer(plant, s).coeffs
    moved = cards_plant(20, seed=2)
    moved.positions = moved.positions * scale + offset
    got = compute_transfer(moved, s).coeffs
    assert rel_rms(got, ref) < 1e-3


def test_deterministic_for_a_seed():
    plant = cards_plant(10, seed=4)
    a = compute_transfer(plant, TransferSettings(samples=128, seed=7)).coeffs
    b = compute_transfer(plant, TransferSettings(samples=128, seed=7)).coeffs
    c = compute_transfer(plant, TransferSettings(samples=128, seed=8)).coeffs
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_degenerate_geometry_stays_finite():
    p = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [0, 1, 0], [5, 5, 5]], float)  # last unused
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 3, 4], [0, 3, 1]], np.int32)  # collinear, ok, zero area, twin
    from pipeline.model import Material, Plant

    plant = Plant("bad", p, f, np.zeros((4, 3, 2), np.float32), np.zeros(4, np.int32), [Material("m")])
    for bands in (1, 8):
        tr = compute_transfer(plant, TransferSettings(samples=1, bands=bands))
        assert np.all(np.isfinite(tr.coeffs))
        assert tr.coeffs.shape == (6, 1, 1, bands * bands)
        assert np.all(tr.coeffs[5] == 0)


def test_rejects_bad_input_and_settings():
    plant = quad_plant()
    plant.positions[0, 1] = np.nan
    with pytest.raises(InputError):
        compute_transfer(plant)
    with pytest.raises(SettingsError):
        compute_transfer(quad_plant(), TransferSettings(bands=0))
    with pytest.raises(SettingsError):
        compute_transfer(quad_plant(), TransferSettings(backend="optix"))
    with pytest.raises(SettingsError):
        TransferSettings.from_plan(__import__("pipeline.model", fromlist=["EffectPlan"]).EffectPlan(), nonsense=1)


def test_from_plan_follows_the_plan():
    from pipeline.model import EffectPlan

    plan = EffectPlan(shadowing=True, translucency=False, interreflection=True, bounces=2, bands=4, samples=64)
    s = TransferSettings.from_plan(plan, seed=3)
    assert (s.bands, s.samples, s.bounce_count, s.translucency, s.seed) == (4, 64, 2, False, 3)
    assert s.effects() == ["shadowing", "interreflection"]


def test_extra_points_on_large_cards_fit_vertices():
    m = leaf_material(alpha=False)
    plant = quad_plant(material=m, double_sided=True)
    plant.leaf_id = np.zeros(2, np.int32)
    tr = compute_transfer(plant, TransferSettings(samples=256, extra_spacing=0.2))
    assert tr.stats["extra_points"] > 0
    ref = sh.clamped_cosine_coeffs(np.array([0.0, 1.0, 0.0]), 3)
    np.testing.assert_allclose(tr.coeffs[:, 0, 1], np.broadcast_to(ref, (4, 9)) + 0.14 / 0.13 * sh.clamped_cosine_coeffs(np.array([0.0, -1.0, 0.0]), 3), atol=0.03)


def test_cli_writes_npz(tmp_path):
    import json

    import trimesh
    from click.testing import CliRunner

    from pipeline.cli.transfer import transfer_cmd

    path = tmp_path / "box.obj"
    trimesh.creation.box().export(path)
    out = tmp_path / "t.npz"
    res = CliRunner().invoke(transfer_cmd, [str(path), "-o", str(out), "--samples", "16", "--bands", "2", "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    for key in ("rays", "seconds_bvh", "seconds_kernel", "seconds_total", "rays_per_second", "device",
                "effects", "standard_error_relative"):
        assert key in info
    data = np.load(out)
    assert data["coeffs"].shape[-1] == 4 and np.all(np.isfinite(data["coeffs"]))
    bad = CliRunner().invoke(transfer_cmd, [str(path), "-o", str(tmp_path / "x.npz"), "--effects", "glow"])
    assert bad.exit_code != 0 and not (tmp_path / "x.npz").exists()
