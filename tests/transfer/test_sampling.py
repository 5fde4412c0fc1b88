"""Sample sets: cosine-weighted, stratified, deterministic, rotated per point."""
import numpy as np
import pytest

from pipeline.transfer import sampling


@pytest.mark.parametrize("n", [1, 7, 64, 1000, 1024])
def test_cosine_hemisphere_set(n):
    d = sampling.local_sample_set(n, seed=3)
    assert d.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    assert np.all(d[:, 2] >= 0)
    if n >= 1000:
        assert d[:, 2].mean() == pytest.approx(2 / 3, abs=0.01)  # E[cos] under cos/pi
        assert np.abs(d[:, :2].mean(0)).max() < 0.02


def test_stratified_one_point_per_cell():
    u = sampling.unit_square_samples(256, seed=1)
    cells = (np.floor(u[:, 0] * 16) * 16 + np.floor(u[:, 1] * 16)).astype(int)
    assert len(np.unique(cells)) == 256


def test_deterministic_per_seed():
    a = sampling.local_sample_set(128, seed=5)
    np.testing.assert_array_equal(a, sampling.local_sample_set(128, seed=5))
    assert not np.allclose(a, sampling.local_sample_set(128, seed=6))
    n = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_array_equal(sampling.tangent_frames(n, 2), sampling.tangent_frames(n, 2))


def test_frames_orthonormal_and_rotated_per_point():
    n = np.random.default_rng(0).normal(size=(500, 3))
    n[0] = [0, 0, -1]
    n[1] = [0, 0, 0]  # zero normal -> +Y
    f = sampling.tangent_frames(n, seed=1)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", f, f), np.broadcast_to(np.eye(3), f.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(f), 1, atol=1e-12)
    np.testing.assert_allclose(f[1, 2], [0, 1, 0])
    same = sampling.tangent_frames(np.tile([[0.0, 1.0, 0.0]], (50, 1)), seed=1)
    assert np.std(same[:, 0, 0]) > 0.3  # tangents differ between points with the same normal
    w = sampling.world_directions(f[2:4], sampling.local_sample_set(16))
    assert np.all(np.einsum("nmk,nk->nm", w, f[2:4, 2]) >= -1e-12)


def test_tangent_frames_turn_continuously_with_the_normal():
    """Normals a hair either side of n.z = 0 (vertical leaves and bark) get nearly the same frame:
    the per-point sample directions must not jump under a rounding of the input. Only at the
    pole (FRAME_POLE) may the frame turn fast."""
    rng = np.random.default_rng(3)
    n = rng.normal(size=(500, 3))
    n[:, 2] = 0.0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    eps = np.zeros_like(n)
    eps[:, 2] = 1e-9
    for m in (n, rng.normal(size=(500, 3))):
        m = m / np.linalg.norm(m, axis=1, keepdims=True)
        a = sampling.tangent_frames(m - eps, seed=4)
        b = sampling.tangent_frames(m + eps, seed=4)
        assert np.abs(a - b).max() < 1e-6
    f = sampling.tangent_frames(np.array([sampling.FRAME_POLE, -sampling.FRAME_POLE]), seed=4)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", f, f), np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-12)
