"""Real SH basis against scipy (complex -> real), the float32 kernel basis, zonal coefficients."""
import math

import numpy as np
import pytest
from scipy.special import sph_harm_y

from pipeline import sh


def scipy_real_basis(dirs, bands):
    theta = np.arccos(np.clip(dirs[:, 2], -1, 1))
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    out = np.zeros((len(dirs), bands * bands))
    for l in range(bands):
        for m in range(-l, l + 1):
            c = sph_harm_y(l, abs(m), theta, phi)
            if m > 0:
                v = math.sqrt(2) * (-1) ** m * c.real
            elif m == 0:
                v = c.real
            else:
                v = math.sqrt(2) * (-1) ** m * c.imag
            out[:, l * l + l + m] = v
    return out


def random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d = np.concatenate([d, [[0, 0, 1], [0, 0, -1], [1, 0, 0], [1e-9, 0, 1]]])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_basis_matches_scipy_to_band_10():
    d = random_dirs(400)
    np.testing.assert_allclose(sh.sh_basis(d, 11), scipy_real_basis(d, 11), atol=1e-5, rtol=0)


def test_float32_kernel_basis_matches_scipy_to_band_10():
    import pyopencl as cl

    from pipeline.transfer.backends import opencl_runtime as opencl

    d = random_dirs(300, seed=1)
    prg = opencl.program({"PB_BANDS": 11})
    _, queue = opencl.context_queue()
    d4 = np.zeros((len(d), 4), np.float32)
    d4[:, :3] = d
    buf = opencl.to_device(d4)
    out = opencl.empty(len(d) * 121 * 4)
    prg.sh_basis_kernel(queue, (len(d),), None, buf, out, np.int32(len(d)))
    got = opencl.read(out, np.float32, (len(d), 121))
    np.testing.assert_allclose(got, scipy_real_basis(d, 11), atol=1e-4, rtol=0)


def test_basis_orthonormal():
    d = sh.fibonacci_sphere(40000)
    y = sh.sh_basis(d, 6)
    gram = (4 * math.pi / len(d)) * y.T @ y
    np.testing.assert_allclose(gram, np.eye(36), atol=2e-3)


def test_clamped_cosine_zonal_closed_form_and_energy():
    z = sh.clamped_cosine_zonal(6)
    assert z[0] == pytest.approx(1 / (2 * math.sqrt(math.pi)))
    assert z[1] == pytest.approx(1 / math.sqrt(3 * math.pi))
    assert z[2] == pytest.approx(math.sqrt(5) / (8 * math.sqrt(math.pi)))
    assert abs(z[3]) < 1e-12 and abs(z[5]) < 1e-12
    # energy of the clamped cosine by band: l=0 37.5 %, l=1 50 %, l=2 11.7 %
    total = 2 / (3 * math.pi)  # int (max(0,cos)/pi)^2 dw = 2 pi / (3 pi^2)
    assert z[0] ** 2 / total == pytest.approx(0.375, abs=1e-3)
    assert z[1] ** 2 / total == pytest.approx(0.5, abs=1e-3)
    assert z[2] ** 2 / total == pytest.approx(0.117, abs=1e-3)


def test_clamped_cosine_coeffs_match_projection():
    n = np.array([0.3, -0.5, 0.8])
    n /= np.linalg.norm(n)
    ref = sh.project(lambda d: np.maximum(0, d @ n) / math.pi, 5, 200000)
    np.testing.assert_allclose(sh.clamped_cosine_coeffs(n, 5), ref, atol=1e-5)


def test_parity_and_rotation():
    d = random_dirs(50, seed=3)
    np.testing.assert_allclose(sh.sh_basis(-d, 5), sh.sh_basis(d, 5) * sh.parity(5), atol=1e-12)
    a = 0.7
    rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    n = np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(sh.rotate_sh(sh.clamped_cosine_coeffs(n, 4), rot), sh.clamped_cosine_coeffs(rot @ n, 4), atol=1e-8)


def test_srgb_curve_round_trips_and_matches_the_standard_points():
    """pipeline.color against the IEC 61966-2-1 definition at its knee and end points."""
    from pipeline.color import SRGB_TO_LINEAR_LUT, linear_to_srgb, srgb_to_linear

    x = np.linspace(0.0, 1.0, 1001)
    assert np.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)
    assert srgb_to_linear(x).dtype == np.float64 and srgb_to_linear(x.astype(np.float32)).dtype == np.float32
    assert np.isclose(srgb_to_linear(np.array([0.5]))[0], ((0.5 + 0.055) / 1.055) ** 2.4)
    assert np.isclose(srgb_to_linear(np.array([0.04045]))[0], 0.04045 / 12.92)
    assert SRGB_TO_LINEAR_LUT[0] == 0.0 and SRGB_TO_LINEAR_LUT[255] == 1.0
    assert np.all(np.diff(SRGB_TO_LINEAR_LUT) > 0)
