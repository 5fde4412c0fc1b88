"""Sky and environment projection to SH, windowing, rotation, sun splitting."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import daylight
from pipeline.errors import InputError, SettingsError
from pipeline import sh
from renderer import sky_sh


def _dirs(n=200, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_basis_matches_scipy_to_band_8():
    from scipy.special import sph_harm_y

    d = _dirs()
    y = sh.sh_basis(d, 8)
    th, ph = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    for l in range(8):
        for m in range(-l, l + 1):
            c = sph_harm_y(l, abs(m), th, ph)
            ref = c.real if m == 0 else np.sqrt(2) * (-1) ** m * (c.real if m > 0 else c.imag)
            assert np.allclose(y[:, l * l + l + m], ref, atol=1e-10)


def test_constant_environment_projects_exactly():
    img = np.full((64, 128, 3), 2.5, np.float32)
    c = sky_sh.project_latlong(img, 4)
    assert np.allclose(c[:, 0], 2.5 * 2 * np.sqrt(np.pi), rtol=1e-9)
    assert np.abs(c[:, 1:]).max() < 3e-4 * c[0, 0]  # midpoint rule in latitude
    # and the cosine lobe turns it into radiance L for albedo 1 (white furnace, CPU side)
    assert np.isclose(c[0] @ sh.clamped_cosine_coeffs(np.array([0.3, 0.9, 0.1]) / np.linalg.norm([0.3, 0.9, 0.1]), 4), 2.5, rtol=5e-4)


def test_sky_irradiance_from_9_coefficients_is_accurate():
    p = daylight.sky_parameters(time="10:00")
    img = daylight.sky_latlong(p, 256)
    c = sky_sh.project_latlong(img, 3)
    d = daylight.latlong_directions(256).reshape(-1, 3)
    om = daylight.latlong_solid_angles(256).reshape(-1)
    rad = img.reshape(-1, 3)
    errs = []
    for n in _dirs(40, 3):
        truth = (rad * (np.maximum(d @ n, 0) * om)[:, None]).sum(0) / np.pi  # radiance, albedo 1
        approx = c @ sh.clamped_cosine_coeffs(n, 3)
        errs.append(np.abs(approx - truth) / truth)
    assert np.mean(errs) < 0.02  # 9 coefficients: 0.3-1.2 % mean irradiance error measured for skies without the sun


def test_windows():
    for w in sh.WINDOWS:
        ww = sh.window_weights(4, w)
        assert ww[0] == 1.0
        assert np.all(np.diff(ww[[0, 1, 4, 9]]) <= 0)
    with pytest.raises(SettingsError):
        sh.window_weights(3, "gauss")
    # windowing reduces the negative lobe (ringing) of a sharp sky: half bright, half black
    img = np.zeros((64, 128, 3), np.float32)
    img[:20] = 10.0  # bright polar cap (above ~34 deg latitude)
    c = sky_sh.project_latlong(img, 4)
    d = _dirs(2000, 1)
    y = sh.sh_basis(d, 4)
    raw = (y @ c[0]).min()
    win = (y @ (c[0] * sh.window_weights(4, "hanning"))).min()
    assert raw < win


def test_rotation_matrices_rotate_functions():
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("yxz", [40, 25, -10], degrees=True).as_matrix()
    f = lambda w: (np.exp(2 * w @ np.array([0.3, 0.5, 0.81])) + w[:, 0] ** 2)[:, None]
    c = sky_sh.project_function(f, 4, 512)[0]
    local = sky_sh.project_function(lambda w: f(w @ r.T), 4, 512)[0]  # w -> f(R w)
    d = sh.sh_rotation(r[None], 4)[0]
    assert np.allclose(d @ c, local, atol=2e-3 * np.abs(c).max())
    rotated = sky_sh.project_function(lambda w: f(w @ r), 4, 512)[0]  # f(R^T w)
    assert np.allclose(sh.rotate_sh(c, r), rotated, atol=2e-3 * np.abs(c).max())


def test_split_sun_recovers_direction_and_irradiance(tmp_path):
    p = daylight.sky_parameters(time="09:30")
    img = daylight.sky_latlong(p, 512, include_sun=True)
    rest, d, e = sky_sh.split_sun(img)
    assert d is not None
    assert np.degrees(np.arccos(np.clip(d @ p.sun_direction, -1, 1))) < 0.5
    assert np.allclose(e, p.sun_irradiance, rtol=0.03)
    assert rest.max() < 0.1 * img.max()
    # no compact bright region, no sun
    _, d2, e2 = sky_sh.split_sun(daylight.sky_latlong(daylight.sky_parameters(weather="overcast"), 128))
    assert d2 is None and not np.any(e2)


def test_exr_round_trip_and_bad_files(tmp_path):
    img = np.random.default_rng(0).random((32, 64, 3)).astype(np.float32) * 1e5
    path = sky_sh.write_exr(tmp_path / "a.exr", img)
    assert np.allclose(sky_sh.read_environment(path), img, rtol=1e-6)
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr at all")
    with pytest.raises(InputError):
        sky_sh.read_environment(bad)
    with pytest.raises(InputError):
        sky_sh.read_environment(tmp_path / "missing.exr")
    sq = sky_sh.write_exr(tmp_path / "sq.exr", np.ones((32, 32, 3), np.float32))
    with pytest.raises(InputError):
        sky_sh.read_environment(sq)
    nan = img.copy()
    nan[3, 3] = np.nan
    with pytest.raises(InputError):
        sky_sh.read_environment(sky_sh.write_exr(tmp_path / "nan.exr", nan))


def test_environment_rotation_matches_sh_rotation():
    p = daylight.sky_parameters(time="15:00")
    img = daylight.sky_latlong(p, 256)
    c = sky_sh.project_latlong(img, 3)
    rot = sky_sh.project_latlong(sky_sh.rotate_latlong(img, 90.0), 3)
    a = np.radians(90.0)
    r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    assert np.allclose(rot, sh.rotate_sh(c, r), atol=0.02 * np.abs(c).max())
