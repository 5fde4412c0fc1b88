"""Effects compiled in or out: equivalences, what each effect adds, channel and side counts."""
import numpy as np
import pytest

from pipeline import sh

from pipeline.transfer.backends.opencl import OpenCLBackend
from pipeline.model import BOUNCE_COEFFS, Material, Plant
from pipeline.transfer.stage import TransferSettings, compute_transfer, prepare_scene, sample_points

from transfer_scenes import cards_plant, leaf_material, quad_plant


def test_translucency_with_zero_transmittance_equals_translucency_off():
    plant = cards_plant(20, seed=5, material=leaf_material(transmittance=(0, 0, 0)))
    on = compute_transfer(plant, TransferSettings(samples=256, translucency=True))
    off = compute_transfer(plant, TransferSettings(samples=256, translucency=False))
    assert on.coeffs.shape == off.coeffs.shape
    np.testing.assert_allclose(on.coeffs, off.coeffs, atol=1e-6, rtol=0)


@pytest.mark.parametrize("backend", ["opencl", "embree"])
def test_zero_bounces_equals_interreflection_off(backend):
    plant = cards_plant(15, seed=6)
    a = compute_transfer(plant, TransferSettings(samples=128, interreflection=True, bounces=0, backend=backend))
    b = compute_transfer(plant, TransferSettings(samples=128, interreflection=False, backend=backend))
    np.testing.assert_allclose(a.coeffs, b.coeffs, atol=1e-6, rtol=0)
    assert "interreflection" not in a.effects


def wall_and_floor():
    """A floor (facing +Y) and a white wall (facing -X toward the floor's centre)."""
    p = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1],
                  [1.05, 0, -1], [1.05, 2, -1], [1.05, 2, 1], [1.05, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]], np.int32)
    white = Material("white", reflectance=np.array([0.9, 0.5, 0.1], np.float32))
    return Plant("wall", p, f, np.zeros((4, 3, 2), np.float32), np.zeros(4, np.int32), [white])


@pytest.mark.parametrize("backend", ["opencl", "embree"])
def test_interreflection_adds_coloured_light(backend):
    plant = wall_and_floor()
    direct = compute_transfer(plant, TransferSettings(samples=256, backend=backend))
    one = compute_transfer(plant, TransferSettings(samples=256, interreflection=True, bounces=1, backend=backend))
    two = compute_transfer(plant, TransferSettings(samples=256, interreflection=True, bounces=2, backend=backend))
    assert direct.coeffs.shape[2] == 1 and one.coeffs.shape[2] == 3
    gain = one.coeffs[:, 0, :, 0] - direct.coeffs[:, 0, :, 0]  # DC per channel
    assert np.all(gain[[0, 3]] > -1e-7)  # floor corners away from the wall gain light
    assert np.all(gain[[1, 2]] > 1e-3)  # floor corners next to the wall gain more
    assert np.all(gain[[1, 2], 0] > gain[[1, 2], 2])  # red wall reflects more red than blue
    assert np.all(two.coeffs[:, 0, :, 0] >= one.coeffs[:, 0, :, 0] - 1e-6)


def test_interreflection_backends_agree():
    plant = wall_and_floor()
    a = compute_transfer(plant, TransferSettings(samples=256, interreflection=True, bounces=2))
    b = compute_transfer(plant, TransferSettings(samples=256, interreflection=True, bounces=2, backend="embree"))
    assert np.sqrt(np.mean((a.coeffs - b.coeffs) ** 2)) / np.sqrt(np.mean(b.coeffs ** 2)) < 1e-3


def test_translucent_card_transmits_light_from_behind():
    m = leaf_material(alpha=False)
    plant = quad_plant(material=m, double_sided=True)
    tr = compute_transfer(plant, TransferSettings(samples=1024, bands=3, extra_points=False))
    assert tr.coeffs.shape == (4, 2, 3, 9)
    up = sh.clamped_cosine_coeffs(np.array([0.0, 1.0, 0.0]), 3)
    down = sh.clamped_cosine_coeffs(np.array([0.0, -1.0, 0.0]), 3)
    r = m.transmittance / m.reflectance
    for k in range(3):
        np.testing.assert_allclose(tr.coeffs[:, 0, k], np.broadcast_to(up + r[k] * down, (4, 9)), atol=6e-3)
        np.testing.assert_allclose(tr.coeffs[:, 1, k], np.broadcast_to(down + r[k] * up, (4, 9)), atol=6e-3)
    off = compute_transfer(plant, TransferSettings(samples=1024, bands=3, translucency=False, extra_points=False))
    assert off.coeffs.shape == (4, 2, 1, 9)
    one = compute_transfer(plant, TransferSettings(samples=64, two_sided=False, translucency=False))
    assert one.coeffs.shape[1] == 1


def test_shadowing_off_is_analytic_and_casts_no_rays():
    plant = cards_plant(10, seed=7)
    tr = compute_transfer(plant, TransferSettings(samples=64, shadowing=False, translucency=False))
    assert tr.stats["rays"] == 0
    assert "shadowing" not in tr.effects
    assert np.all(np.isfinite(tr.coeffs))


def test_kernels_are_built_only_with_the_effects_asked_for():
    opaque = cards_plant(5, seed=8, material=leaf_material(transmittance=(0, 0, 0), alpha=False))
    for m in opaque.materials:
        m.double_sided = False
    opaque.double_sided[:] = False
    s = TransferSettings(samples=16, translucency=False)
    sc = prepare_scene(opaque, s)
    pts = sample_points(opaque, sc, s)
    assert not pts.back.any()
    d = OpenCLBackend(sc, s).variant(bool(pts.back.any()))
    assert not d["PB_ALPHA_TEST"] and not d["PB_BACK"]
    alpha = cards_plant(5, seed=8)
    sc2 = prepare_scene(alpha, s)
    assert OpenCLBackend(sc2, s).variant(True)["PB_ALPHA_TEST"]
    # rays: one hemisphere per point when nothing needs the back
    tr = compute_transfer(opaque, s)
    assert tr.stats["rays"] == 16 * tr.stats["points"]


def test_alpha_cut_texels_let_rays_through():
    """A fully transparent card above the floor casts no shadow; a fully opaque one does."""
    def scene(alpha_value):
        tex = np.zeros((4, 4, 4), np.uint8)
        tex[..., 3] = alpha_value
        leaf = Material("leaf", texture=tex, alpha_mode="MASK", alpha_cutoff=0.5, role="leaf")
        p = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1],
                      [-5, 0.5, -5], [5, 0.5, -5], [5, 0.5, 5], [-5, 0.5, 5]], float)
        f = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]], np.int32)
        uv = np.array([[[0, 0], [1, 1], [1, 0]], [[0, 0], [0, 1], [1, 1]]] * 2, np.float32)
        return Plant("a", p, f, uv, np.array([0, 0, 1, 1], np.int32), [Material("floor"), leaf])

    for backend in ("opencl", "embree"):
        s = TransferSettings(samples=64, backend=backend)
        clear = compute_transfer(scene(0), s).coeffs[:4, 0, 0, 0]
        solid = compute_transfer(scene(255), s).coeffs[:4, 0, 0, 0]
        at_cutoff = compute_transfer(scene(128), s).coeffs[:4, 0, 0, 0]  # 128/255 >= 0.5: opaque
        assert np.all(clear > 0.27) and np.all(solid < 0.1) and np.all(at_cutoff < 0.1)


def test_ray_budget_is_split_between_the_sides_of_two_sided_leaves():
    plant = cards_plant(8, seed=9)  # double-sided leaf cards and a one-sided bark box
    s = TransferSettings(samples=64)
    tr = compute_transfer(plant, s)
    sc = prepare_scene(plant, s)
    pts = sample_points(plant, sc, s)
    assert pts.back.any() and not pts.back.all()
    assert tr.stats["rays"] == 64 * tr.stats["points"]  # 32 + 32 on two-sided points, 64 on bark


def test_bark_is_one_sided_even_when_marked_double_sided():
    bark = Material("bark", double_sided=True, role="bark")
    plant = quad_plant(material=bark, double_sided=True)
    assert plant.double_sided.all()
    tr = compute_transfer(plant, TransferSettings(samples=32))
    assert tr.coeffs.shape[1] == 1
    assert tr.stats["rays"] == 32 * 4
    sc = prepare_scene(plant, TransferSettings())
    assert not sc.face_back.any()


@pytest.mark.parametrize("backend", ["opencl", "embree"])
def test_bounce_part_is_what_the_bounces_added(backend):
    # Transfer.bounce (model.py) = coeffs minus the same run without bounces, in bands 0-1: the
    # direct rays are the same (same seed), so the difference is the gather alone
    plant = wall_and_floor()
    kw = dict(samples=256, seed=4, backend=backend)
    direct = compute_transfer(plant, TransferSettings(**kw))
    one = compute_transfer(plant, TransferSettings(interreflection=True, bounces=1, **kw))
    assert direct.bounce is None
    assert one.bounce.shape == one.coeffs.shape[:3] + (BOUNCE_COEFFS,)
    gathered = one.coeffs - np.broadcast_to(direct.coeffs, one.coeffs.shape)
    np.testing.assert_allclose(one.bounce, gathered[..., :BOUNCE_COEFFS], atol=2e-6, rtol=0)
    assert float(np.abs(one.bounce[:, 0, :, 0]).max()) > 1e-3  # the wall lights the floor
