"""Sun position and analytic sky (pipeline.daylight)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import daylight
from pipeline.color import LUMA
from pipeline.errors import SettingsError


def test_noon_sun_is_due_south_at_the_expected_elevation():
    d = daylight.sun_direction("2026-06-21", "12:00", 48.0)
    el, az = daylight.sun_elevation_azimuth(d)
    assert abs(az - 180.0) < 0.5 and d[2] > 0 and abs(d[0]) < 1e-3  # +Z is south
    assert abs(el - (90 - 48 + 23.44)) < 0.3
    w = daylight.sun_direction("2026-12-21", "12:00", 48.0)
    assert abs(daylight.sun_elevation_azimuth(w)[0] - (90 - 48 - 23.44)) < 0.3
    s = daylight.sun_direction("2026-06-21", "12:00", -35.0)  # southern hemisphere: north
    assert s[2] < 0


def test_morning_east_evening_west_symmetric():
    m = daylight.sun_direction("2026-04-10", "08:00", 40.0)
    e = daylight.sun_direction("2026-04-10", "16:00", 40.0)
    assert m[0] > 0.3 and e[0] < -0.3  # +X is east
    assert abs(m[1] - e[1]) < 2e-3 and abs(m[2] - e[2]) < 2e-3
    assert np.isclose(np.linalg.norm(m), 1.0)


def test_equinox_equator_noon_near_zenith_and_sunrise():
    assert daylight.sun_direction("2026-03-20", "12:00", 0.0)[1] > 0.999
    el6 = daylight.sun_elevation_azimuth(daylight.sun_direction("2026-03-20", "06:00", 0.0))[0]
    assert abs(el6) < 1.0


def test_clock_time_with_longitude_applies_equation_of_time():
    # early November the sun is ~16 min ahead: solar noon at 11:44 clock time on 15E in UTC+1
    d = daylight.sun_direction("2026-11-03", "11:44", 48.0, longitude=15.0, timezone=1.0)
    assert abs(d[0]) < 3e-3
    late = daylight.sun_direction("2026-11-03", "12:00", 48.0, longitude=15.0, timezone=1.0)
    assert late[0] < -0.01  # past solar noon: the sun moved west
    # the default (no longitude) is local solar time
    assert abs(daylight.sun_direction("2026-11-03", "12:00", 48.0)[0]) < 1e-3


def test_sun_irradiance_grows_with_elevation_and_clear_beats_hazy():
    lo, hi = daylight.sun_irradiance(5.0, 2.5), daylight.sun_irradiance(60.0, 2.5)
    assert np.all(hi > lo)
    assert 80 < hi @ LUMA < 120  # ~100 klux
    assert lo[0] / lo[2] > hi[0] / hi[2]  # low sun is redder
    assert np.all(daylight.sun_irradiance(60.0, 6.0) < hi)


def test_preetham_sky_brighter_near_sun_and_blue_overhead():
    p = daylight.sky_parameters(time="16:00", weather="clear")
    s = p.sun_direction
    near = s + np.array([0.0, 0.05, 0.0])
    near /= np.linalg.norm(near)
    away = np.array([-s[0], max(s[1], 0.2), -s[2]])
    away /= np.linalg.norm(away)
    L = daylight.sky_radiance(p, np.stack([near, away, [0, 1, 0]]))
    assert L[0] @ LUMA > 2 * (L[1] @ LUMA)
    assert L[2, 2] > L[2, 0]  # blue zenith
    assert np.all(np.isfinite(L)) and np.all(L >= 0)


def test_overcast_is_cie_and_sunless():
    p = daylight.sky_parameters(time="12:00", weather="overcast")
    assert not p.has_sun and p.model == "cie_overcast"
    L = daylight.sky_radiance(p, np.array([[0, 1.0, 0], [1.0, 1e-6, 0]]))
    lz, lh = (L @ LUMA)
    assert abs(lz / lh - 3.0) < 0.01


def test_night_has_no_sun_and_a_dim_sky():
    night = daylight.sky_parameters(time="23:00")
    day = daylight.sky_parameters(time="12:00")
    assert night.elevation_deg < 0 and not night.has_sun
    d = daylight.latlong_directions(32).reshape(-1, 3)
    ln, ld = daylight.sky_radiance(night, d), daylight.sky_radiance(day, d)
    assert np.all(np.isfinite(ln)) and np.all(ln > 0)
    assert ln.mean() < 1e-3 * ld.mean()
    dusk = daylight.sky_parameters(time="20:45")  # shortly after sunset in June at 48N
    assert ln.mean() < daylight.sky_radiance(dusk, d).mean() < ld.mean()


def test_latlong_convention_and_solid_angles():
    d = daylight.latlong_directions(64)
    assert np.allclose(d[16, 32], [0, 0, 1], atol=0.1)   # centre looks to +Z
    assert np.allclose(d[16, 16], [1, 0, 0], atol=0.1)   # u = 0.25 looks to +X
    assert d[0, 0, 1] > 0.99                              # top row up
    assert np.isclose(daylight.latlong_solid_angles(64).sum(), 4 * np.pi)
    uv = daylight.direction_to_latlong(d.reshape(-1, 3))
    assert np.allclose(uv[:, 0], ((np.arange(64) + 0.5) / 64)[None].repeat(32, 0).reshape(-1), atol=1e-9)


@pytest.mark.parametrize("kw", [{"date": "2026-13-01"}, {"time": "25:00"}, {"time": "noon"},
                                {"latitude": 91}, {"latitude": float("nan")}, {"weather": "rainy"},
                                {"longitude": 200, "timezone": 0}])
def test_bad_input_is_a_settings_error(kw):
    with pytest.raises(SettingsError):
        daylight.sky_parameters(**kw)
