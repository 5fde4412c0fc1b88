"""The transfer backends against the brute-force oracle (pipeline/transfer/oracle.py), ray for ray,
on the shared plants and on generated plants written to OBJ and glTF; plus the oracle itself
against closed forms, and the whole transfer of both backends against each other."""
import numpy as np
import pytest

from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.examples.generate import write_example
from pipeline.load.dispatch import load_plant
from pipeline.transfer import oracle, sampling
from pipeline.transfer.backends import opencl_runtime as cl_rt
from pipeline.transfer.backends.base import sample_directions
from pipeline.transfer import stage as transfer
from pipeline.transfer.backends.embree import EmbreeBackend
from pipeline.transfer.backends.opencl import OpenCLBackend
from pipeline.transfer.rays import RAY_OFFSET, offset_origins

from transfer_scenes import cards_plant, quad_plant

SAMPLES = 64
SHARED = {"aspen_small.obj": 200, "pine_medium.obj": 150, "oak_medium.obj": 150, "bush_1.obj": 120,
          "flower_bushes.glb": 200, "sapling_weeping_willow.glb": 60}
SLOW = {"pine_medium.obj", "oak_medium.obj", "bush_1.obj", "sapling_weeping_willow.glb"}


def rel_rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def check(plant, n_points, seed=0):
    st = transfer.TransferSettings(samples=SAMPLES, seed=7)
    sc = transfer.prepare_scene(plant, st)
    pts = transfer.sample_points(plant, sc, st)
    batch = transfer.point_batch(sc, pts, st, transfer.ray_sets(st))
    idx = np.sort(np.random.default_rng(seed).choice(len(pts.pos), min(n_points, len(pts.pos)), replace=False))
    return oracle.check_backends(sc, batch, idx, [OpenCLBackend(sc, st), EmbreeBackend(sc, st)])


def assert_agree(res):
    assert res["oracle"]["rays"] >= 3000
    assert 0.05 < res["oracle"]["occluded_fraction"] < 0.99
    for name in ("opencl", "embree"):
        r = res[name]
        assert r["identical_fraction"] >= 0.999, (name, r)
        assert r["unexplained"] == 0, (name, r["causes"])
        # closest hits: the same face except where the oracle names why float32 may differ
        assert r["closest_identical_fraction"] >= 0.995, (name, r)
        assert "unexplained" not in r["closest_causes"], (name, r["closest_causes"])


def test_oracle_against_closed_forms():
    """A unit quad at y = 0 (normal +y): rays from above hit it at the analytic t, the alpha
    rule cuts where the texture is transparent, a vertex's one-ring is skipped, and the origin
    offset is RAY_OFFSET along the normal."""
    plant = quad_plant(size=1.0)
    sc = transfer.prepare_scene(plant, transfer.TransferSettings())
    os_ = oracle.oracle_scene(sc, sc.corners)
    o = sc.to_local(np.array([0.3, 0.5, -0.2])).astype(np.float32)
    d = np.array([[0.0, -1.0, 0.0], [0.6, -0.8, 0.0], [0.0, 1.0, 0.0]], np.float32)
    occ, face, t, _, _, _ = oracle.trace_point(os_, o, d, np.array([-1, -1, -1, -1]))
    h = 0.5 / sc.scale
    np.testing.assert_array_equal(occ, [True, True, False])
    np.testing.assert_allclose(t[:2], [h, h / 0.8], rtol=1e-6)
    # a corner vertex: its one-ring (both triangles share vertex 0) is skipped
    p0 = sc.to_local(plant.positions[:1])
    o0 = offset_origins(p0, -np.array([[0.0, 1.0, 0.0]]))[0]
    np.testing.assert_allclose(o0 - p0[0], [0, -RAY_OFFSET, 0], atol=1e-7)
    d_up = np.array([[0.5, 1.0, 0.5]], np.float32) / np.float32(np.sqrt(1.5))
    assert oracle.trace_point(os_, o0, d_up, np.array([-1, -1, -1, -1]))[0][0]
    assert not oracle.trace_point(os_, o0, d_up, np.array([-1, sc.vertex_id[0], -1, -1]))[0][0]


def test_synthetic_cards_agree_with_the_oracle():
    assert_agree(check(cards_plant(30, seed=1), 120))


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(SHARED)])
def test_shared_plants_agree_with_the_oracle(shared_plants, name):
    plant = cleanup_plant(load_plant(shared_plants / name))
    assert_agree(check(plant, SHARED[name]))


@pytest.mark.parametrize("kind,suffix", [("conifer", ".obj"), ("grass", ".glb"), ("broadleaf", ".glb"),
                                         ("shrub", ".obj")])
def test_generated_plants_agree_with_the_oracle(tmp_path, kind, suffix):
    path = write_example(kind, tmp_path / f"{kind}{suffix}", seed=2, size=6000)
    plant = cleanup_plant(load_plant(path))
    assert any(m.alpha_tested for m in plant.materials)
    assert_agree(check(plant, 120))


def whole_transfers(plant, point_layout="lattice"):
    # lattice: the vertices and lattice points whose rays the ray rules were checked on; the
    # covered layout's fit (pipeline/transfer/covered.py) is checked separately below
    kw = dict(samples=SAMPLES, bands=3, seed=7, shadowing=True, translucency=True, interreflection=True, bounces=1,
              point_layout=point_layout)
    a = transfer.compute_transfer(plant, transfer.TransferSettings(backend="opencl", **kw)).coeffs
    b = transfer.compute_transfer(plant, transfer.TransferSettings(backend="embree", **kw)).coeffs
    return a, b


WHOLE = ["aspen_small.obj", "flower_bushes.glb"] + [pytest.param(n, marks=pytest.mark.slow) for n in
                                                    ("pine_medium.obj", "oak_medium.obj", "bush_1.obj",
                                                     "sapling_weeping_willow.glb")]


@pytest.mark.parametrize("name", WHOLE)
def test_whole_transfer_of_both_backends_agrees(shared_plants, name):
    """Both backends' whole transfer at 64 samples with shadowing, translucency and one bounce:
    relative RMS <= 1e-3 (before the common ray rules: 1.4e-2 on the aspen, 3.9e-2 on the pine;
    with the double alpha test 2e-5 to 4e-5 on pine, oak and bush, 3.1e-4 on the willow, whose
    pair takes ~30 s)."""
    a, b = whole_transfers(cleanup_plant(load_plant(shared_plants / name)))
    assert rel_rms(a, b) <= 1e-3


def test_whole_transfer_of_both_backends_agrees_with_covered_points(shared_plants):
    """The default covered layout on the flower bushes: 4.2e-3 relative RMS between the backends
    (lattice: 3.2e-4): its leaf vertices are fitted from points inside the leaves, which spreads
    the rays' few disagreements over the card. Bound 6e-3; the cause is open."""
    a, b = whole_transfers(cleanup_plant(load_plant(shared_plants / "flower_bushes.glb")), "covered")
    assert rel_rms(a, b) <= 6e-3


@pytest.mark.parametrize("kind,suffix", [("conifer", ".obj"), ("broadleaf", ".glb")])
def test_whole_transfer_of_generated_plants_agrees(tmp_path, kind, suffix):
    plant = cleanup_plant(load_plant(write_example(kind, tmp_path / f"{kind}{suffix}", seed=2, size=6000)))
    a, b = whole_transfers(plant)
    assert rel_rms(a, b) <= 1e-3


def test_kernel_directions_are_the_host_directions_bit_for_bit():
    """kernels/transfer.cl sample_dir (FP_CONTRACT OFF, division by the sqrt) forms the same
    float32 directions as base.sample_directions, so the oracle and Embree trace the kernels' rays
    (without the pragma PoCL fuses multiply-adds and ~75 % differ in the last bit)."""
    rng = np.random.default_rng(0)
    P, N = 500, 64
    fr = sampling.tangent_frames(rng.normal(size=(P, 3)), 3).astype(np.float32)
    ls = sampling.local_sample_set(N, 3).astype(np.float32)
    f4 = np.zeros((P, 3, 4), np.float32)
    f4[:, :, :3] = fr
    s4 = np.zeros((N, 4), np.float32)
    s4[:, :3] = ls
    _, queue = cl_rt.context_queue()
    out = cl_rt.empty(P * N * 16)
    cl_rt.program({}).sample_dirs(queue, (P * N,), None, cl_rt.to_device(f4), cl_rt.to_device(s4),
                                  np.int32(P), np.int32(N), out)
    got = cl_rt.read(out, np.float32, (P, N, 4))[..., :3]
    np.testing.assert_array_equal(got, sample_directions(fr, ls))


def small_card_far_away(texels=1024, size=1e-3):
    """A size x size leaf card at the origin (y = 0, uv = x/size, z/size) whose alpha is opaque left
    of texel column texels/2 and cut right of it, and a bark triangle a metre off that sets the
    scene's scale: a leaf a thousandth of the plant, as the bush's are."""
    from pipeline.model import Material, Plant

    tex = np.zeros((8, texels, 4), np.uint8)
    tex[..., 1] = 120
    tex[:, : texels // 2, 3] = 255
    leaf = Material("leaf", texture=tex, alpha_mode="MASK", role="leaf", double_sided=True)
    p = np.array([[0, 0, 0], [size, 0, 0], [size, 0, size], [0, 0, size],
                  [1, 1, 1], [1.1, 1, 1], [1, 1.1, 1]], float)
    f = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6]], np.int32)
    uv = np.array([[[0, 0], [1, 1], [1, 0]], [[0, 0], [0, 1], [1, 1]], [[0, 0]] * 3], np.float32)
    return Plant("small card", p, f, uv, np.array([0, 0, 1], np.int32), [leaf, Material("bark")])


def test_alpha_test_decides_a_texel_edge_as_the_oracle_does(monkeypatch):
    """Rays from a metre away at a 1 mm card, aimed within 0.05 texel of the column where its
    alpha is cut: the OpenCL kernels take the hit's texel in double (variants.py PB_FP64), so they
    give the oracle's (float64) answer on every ray the oracle does not call fragile, as Embree
    does. In float32 the hit's barycentrics are ~1e-4 of the card off (0.1 texel here), and the
    same rays go either way (the test checks that too, so it measures what it claims)."""
    if not cl_rt.has_fp64():
        pytest.skip(f"{cl_rt.device_name()} has no double precision: its alpha test is float32")
    plant = small_card_far_away()
    st = transfer.TransferSettings(samples=SAMPLES, seed=7)
    sc = transfer.prepare_scene(plant, st)
    rng = np.random.default_rng(5)
    n = 4000
    col = 512 + rng.uniform(-0.05, 0.05, n)  # texel column of the target
    target = np.stack([col / 1024 * 1e-3, np.zeros(n), rng.uniform(0.2e-3, 0.8e-3, n)], axis=1)
    src = rng.normal(size=(n, 3))
    src = src / np.linalg.norm(src, axis=1, keepdims=True) * 1.0 + target
    src[:, 1] = np.abs(src[:, 1]) + 0.2  # from above the card
    o = sc.to_local(src).astype(np.float32)
    d = sc.to_local(target) - sc.to_local(src)
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    skip = np.full((n, 4), -1, np.int32)
    os_ = oracle.oracle_scene(sc, sc.corners)
    ref = [oracle.trace_point(os_, o[i], d[i][None], skip[i]) for i in range(n)]
    truth = np.array([r[0][0] for r in ref])
    sure = np.array([r[5][0] == 0 for r in ref])
    assert sure.mean() > 0.9 and 0.3 < truth.mean() < 0.7
    got = OpenCLBackend(sc, st).occluded(o, d, skip)
    emb = EmbreeBackend(sc, st).occluded(o, d, skip)
    assert np.array_equal(got[sure], truth[sure])
    assert np.array_equal(emb[sure], truth[sure])
    # the float32 lookup (the variant a device without cl_khr_fp64 gets) on the same rays
    monkeypatch.setattr(cl_rt, "has_fp64", lambda: False)
    f32 = OpenCLBackend(sc, st).occluded(o, d, skip)
    wrong = np.count_nonzero(f32[sure] != truth[sure])
    print(f"float32 lookup: {wrong} of {sure.sum()} sure rays differ")
    assert wrong >= 20
