"""Daylight: the sun's position from date, time and latitude, and an analytic sky.

World frame (shared with every stage): +X east, +Y up, +Z south (so -Z is north).

Time convention: ``time`` is **local apparent solar time** by default (12:00 = the sun due south
in the northern hemisphere, whatever the date). Give ``longitude`` (degrees east) and
``timezone`` (hours east of UTC, e.g. 1 for CET) to interpret ``time`` as clock time instead: the
equation of time and the offset of the longitude from the zone meridian are then applied. With a
longitude but no timezone the nominal zone ``round(longitude / 15)`` is assumed.

Sky models (``weather``):

* ``clear`` / ``hazy``: Preetham, Shirley & Smits 1999 ("A practical analytic model for
  daylight"), turbidity 2.5 / 6.0; sun irradiance from extraterrestrial solar illuminance
  attenuated by Rayleigh and aerosol (Angstrom) optical depth along the Kasten-Young air mass.
* ``overcast``: CIE standard overcast sky, L(theta) = Lz (1 + 2 cos theta) / 3, with the Krochmann
  zenith luminance Lz = 0.123 + 8.6 sin(elevation) kcd/m^2; no direct sun.
* Sun below the horizon: no sun term; the sky at the horizon state is dimmed by a factor
  10^(elevation / 3 deg) (civil twilight ends ~100x darker), floored at a faint night sky.

Units: sky radiance in kcd/m^2 (= klux/sr), sun irradiance in klux perpendicular to the sun, both
as linear sRGB/Rec.709 triples whose luminance is the photometric value. The lower hemisphere of
the environment is a diffuse ground of ``ground_albedo`` lit by the sky and sun.

Lat-long maps follow the OpenEXR / UsdLuxDomeLight convention: column x is longitude from +pi
(left edge) to -pi (right edge), row y latitude +pi/2 (top) to -pi/2 (bottom); longitude 0 at
latitude 0 looks toward +Z (south, the image centre), longitude +pi/2 toward +X (east).
"""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field

import numpy as np

from pipeline.color import LUMA
from pipeline.errors import SettingsError

WEATHER_TURBIDITY = {"clear": 2.5, "hazy": 6.0}
WEATHERS = ("clear", "hazy", "overcast")
SOLAR_ILLUMINANCE_KLUX = 128.0  # extraterrestrial solar illuminance (~128 klux)
SUN_ANGLE_DEG = 0.53
DEFAULT_GROUND_ALBEDO = (0.16, 0.15, 0.11)
# wavelengths (micrometres) standing in for the linear sRGB primaries in the optical depths
_RGB_WAVELENGTH_UM = np.array([0.61, 0.55, 0.465])
NIGHT_SKY = np.array([0.6, 0.8, 1.4]) * 1e-6  # kcd/m^2, faint bluish floor

# XYZ -> linear sRGB (D65)
_XYZ_TO_RGB = np.array([[3.2404542, -1.5371385, -0.4985314],
                        [-0.9692660, 1.8760108, 0.0415560],
                        [0.0556434, -0.2040259, 1.0572252]])


# --------------------------------------------------------------------------------------------
# sun position
# --------------------------------------------------------------------------------------------

def parse_date(date) -> _dt.date:
    if isinstance(date, _dt.date):
        return date
    try:
        return _dt.date.fromisoformat(str(date))
    except ValueError:
        raise SettingsError(f"date {date!r} is not YYYY-MM-DD") from None


def parse_time(time) -> float:
    """'HH:MM[:SS]' or hours as a number -> hours in [0, 24]."""
    if isinstance(time, (int, float)):
        h = float(time)
    else:
        parts = str(time).strip().split(":")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise SettingsError(f"time {time!r} is not HH:MM") from None
        if not 1 <= len(vals) <= 3 or any(v < 0 for v in vals) or any(v >= 60 for v in vals[1:]):
            raise SettingsError(f"time {time!r} is not HH:MM")
        h = vals[0] + (vals[1] if len(vals) > 1 else 0) / 60 + (vals[2] if len(vals) > 2 else 0) / 3600
    if not np.isfinite(h) or not 0.0 <= h <= 24.0:
        raise SettingsError(f"time {time!r} is outside 00:00..24:00")
    return h


def _check_latitude(latitude: float) -> float:
    lat = float(latitude)
    if not np.isfinite(lat) or abs(lat) > 90.0:
        raise SettingsError(f"latitude {latitude!r} is outside -90..90 degrees")
    return lat


def solar_time_hours(date, time, longitude=None, timezone=None) -> float:
    """Local apparent solar time (hours) for ``time`` (see the module docstring)."""
    h = parse_time(time)
    if longitude is None and timezone is None:
        return h
    d = parse_date(date)
    if longitude is None:
        longitude = 15.0 * float(timezone)
    lon = float(longitude)
    if not np.isfinite(lon) or abs(lon) > 180.0:
        raise SettingsError(f"longitude {longitude!r} is outside -180..180 degrees")
    tz = round(lon / 15.0) if timezone is None else float(timezone)
    eqt = _equation_of_time_min(_fractional_year(d, h))
    return h + (eqt + 4.0 * (lon - 15.0 * tz)) / 60.0


def _fractional_year(d: _dt.date, hours: float) -> float:
    days = 366 if (d.year % 4 == 0 and (d.year % 100 != 0 or d.year % 400 == 0)) else 365
    return 2.0 * np.pi / days * (d.timetuple().tm_yday - 1 + (hours - 12.0) / 24.0)


def _equation_of_time_min(g: float) -> float:
    # NOAA (Spencer 1971) series, minutes
    return 229.18 * (0.000075 + 0.001868 * np.cos(g) - 0.032077 * np.sin(g)
                     - 0.014615 * np.cos(2 * g) - 0.040849 * np.sin(2 * g))


def _declination(g: float) -> float:
    return (0.006918 - 0.399912 * np.cos(g) + 0.070257 * np.sin(g) - 0.006758 * np.cos(2 * g)
            + 0.000907 * np.sin(2 * g) - 0.002697 * np.cos(3 * g) + 0.00148 * np.sin(3 * g))


def sun_direction(date="2026-06-21", time="12:00", latitude=48.0, longitude=None,
                  timezone=None) -> np.ndarray:
    """(3,) float64 unit vector pointing TO the sun; +X east, +Y up, +Z south.

    ``time`` is local solar time unless ``longitude``/``timezone`` are given (module docstring).
    Below the horizon the vector simply has a negative Y.
    """
    d = parse_date(date)
    lat = np.radians(_check_latitude(latitude))
    st = solar_time_hours(d, time, longitude, timezone)
    decl = _declination(_fractional_year(d, st))
    ha = np.radians(15.0 * (st - 12.0))  # hour angle, negative in the morning
    east = -np.cos(decl) * np.sin(ha)
    north = np.cos(lat) * np.sin(decl) - np.sin(lat) * np.cos(decl) * np.cos(ha)
    up = np.sin(lat) * np.sin(decl) + np.cos(lat) * np.cos(decl) * np.cos(ha)
    v = np.array([east, up, -north], np.float64)
    return v / np.linalg.norm(v)


def sun_elevation_azimuth(direction) -> tuple[float, float]:
    """(elevation, azimuth) in degrees of a direction; azimuth from north, clockwise (east 90)."""
    x, y, z = np.asarray(direction, np.float64)
    return float(np.degrees(np.arcsin(np.clip(y, -1, 1)))), float(np.degrees(np.arctan2(x, -z)) % 360)


# --------------------------------------------------------------------------------------------
# sky parameters
# --------------------------------------------------------------------------------------------

@dataclass
class SkyParameters:
    """Everything the sky and sun need, from ``sky_parameters``.

    sun_direction (3,) to the sun; sun_irradiance (3,) klux linear RGB perpendicular to the sun
    (zeros when there is no direct sun); model 'preetham' | 'cie_overcast'; sky_scale: twilight
    dimming applied to the sky (1 in daytime); ground_albedo (3,); ground_radiance (3,) kcd/m^2 of
    the lower hemisphere.
    """

    date: str
    time: str
    latitude: float
    longitude: float | None
    timezone: float | None
    weather: str
    sun_direction: np.ndarray
    elevation_deg: float
    azimuth_deg: float
    turbidity: float
    model: str
    sun_irradiance: np.ndarray
    sky_scale: float
    ground_albedo: np.ndarray
    sun_angle_deg: float = SUN_ANGLE_DEG
    ground_radiance: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sky_irradiance_horizontal: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def has_sun(self) -> bool:
        return bool(np.any(self.sun_irradiance > 0))

    def to_dict(self) -> dict:
        return {
            "date": self.date, "time": self.time, "latitude": self.latitude,
            "longitude": self.longitude, "timezone": self.timezone, "weather": self.weather,
            "sun_direction": [float(v) for v in self.sun_direction],
            "sun_elevation_deg": self.elevation_deg, "sun_azimuth_deg": self.azimuth_deg,
            "turbidity": self.turbidity, "model": self.model,
            "sun_irradiance_klux": [float(v) for v in self.sun_irradiance],
            "sky_scale": self.sky_scale,
        }


def sky_parameters(date="2026-06-21", time="12:00", latitude=48.0, longitude=None,
                   weather="clear", timezone=None, ground_albedo=None,
                   turbidity: float | None = None) -> SkyParameters:
    """Sun position, sky model and sun irradiance for a date, time, place and weather."""
    if weather not in WEATHERS:
        raise SettingsError(f"weather {weather!r} is not one of {', '.join(WEATHERS)}")
    sd = sun_direction(date, time, latitude, longitude, timezone)
    el, az = sun_elevation_azimuth(sd)
    if turbidity is None:
        turbidity = WEATHER_TURBIDITY.get(weather, 3.0)
    turbidity = float(turbidity)
    if not 1.7 <= turbidity <= 12.0:
        raise SettingsError(f"turbidity {turbidity} is outside 1.7..12 (Preetham's range)")
    ga = np.asarray(DEFAULT_GROUND_ALBEDO if ground_albedo is None else ground_albedo, np.float64)
    if ga.shape != (3,) or np.any(~np.isfinite(ga)) or np.any(ga < 0) or np.any(ga > 1):
        raise SettingsError(f"ground albedo {ground_albedo!r} is not 3 values in 0..1")
    model = "cie_overcast" if weather == "overcast" else "preetham"
    sky_scale = 1.0 if el >= 0 else float(10.0 ** (el / 3.0))
    sun = np.zeros(3)
    if model == "preetham" and el > -SUN_ANGLE_DEG / 2:
        sun = sun_irradiance(max(el, 0.0), turbidity)
    p = SkyParameters(
        date=str(parse_date(date)), time=str(time), latitude=float(latitude),
        longitude=None if longitude is None else float(longitude),
        timezone=None if timezone is None else float(timezone), weather=weather,
        sun_direction=sd, elevation_deg=el, azimuth_deg=az, turbidity=turbidity, model=model,
        sun_irradiance=sun, sky_scale=sky_scale, ground_albedo=ga,
    )
    # ground: a diffuse plane lit by the sky's upper hemisphere and the sun
    e_sky = _horizontal_sky_irradiance(p)
    p.sky_irradiance_horizontal = e_sky
    p.ground_radiance = ga * (e_sky + sun * max(0.0, sd[1])) / np.pi
    return p


def sun_irradiance(elevation_deg: float, turbidity: float) -> np.ndarray:
    """(3,) klux linear RGB of direct sun perpendicular to its rays at a solar elevation."""
    zen = 90.0 - float(elevation_deg)
    mass = 1.0 / (np.cos(np.radians(zen)) + 0.50572 * (96.07995 - zen) ** -1.6364)  # Kasten-Young
    lam = _RGB_WAVELENGTH_UM
    tau_r = 0.008735 * lam ** -4.08
    beta = 0.04608 * turbidity - 0.04586
    tau_a = beta * lam ** -1.3
    return SOLAR_ILLUMINANCE_KLUX * np.exp(-(tau_r + tau_a) * mass)


def _perez(theta, gamma, coef):
    a, b, c, d, e = coef
    cos_t = np.maximum(np.cos(theta), 1e-3)
    return (1 + a * np.exp(b / cos_t)) * (1 + c * np.exp(d * gamma) + e * np.cos(gamma) ** 2)


def _preetham_coefficients(t: float):
    cy = (0.1787 * t - 1.4630, -0.3554 * t + 0.4275, -0.0227 * t + 5.3251, 0.1206 * t - 2.5771,
          -0.0670 * t + 0.3703)
    cx = (-0.0193 * t - 0.2592, -0.0665 * t + 0.0008, -0.0004 * t + 0.2125, -0.0641 * t - 0.8989,
          -0.0033 * t + 0.0452)
    cyy = (-0.0167 * t - 0.2608, -0.0950 * t + 0.0092, -0.0079 * t + 0.2102, -0.0441 * t - 1.6537,
           -0.0109 * t + 0.0529)
    return cy, cx, cyy


def _preetham_zenith(t: float, theta_s: float):
    chi = (4.0 / 9.0 - t / 120.0) * (np.pi - 2.0 * theta_s)
    yz = (4.0453 * t - 4.9710) * np.tan(chi) - 0.2155 * t + 2.4192  # kcd/m^2
    tt = np.array([t * t, t, 1.0])
    ts = np.array([theta_s ** 3, theta_s ** 2, theta_s, 1.0])
    mx = np.array([[0.00166, -0.00375, 0.00209, 0.0], [-0.02903, 0.06377, -0.03202, 0.00394],
                   [0.11693, -0.21196, 0.06052, 0.25886]])
    my = np.array([[0.00275, -0.00610, 0.00317, 0.0], [-0.04214, 0.08970, -0.04153, 0.00516],
                   [0.15346, -0.26756, 0.06670, 0.26688]])
    return max(yz, 0.0), tt @ mx @ ts, tt @ my @ ts


def _sky_upper(p: SkyParameters, d: np.ndarray) -> np.ndarray:
    """(N,3) sky radiance for directions d (N,3) with d_y >= 0 (horizon state at night)."""
    up = np.clip(d[:, 1], 0.0, 1.0)
    theta = np.arccos(up)
    if p.model == "cie_overcast":
        lz = 0.123 + 8.6 * np.sin(np.radians(max(p.elevation_deg, 0.0)))
        lum = lz * (1.0 + 2.0 * up) / 3.0
        rgb = lum[:, None] * np.array([0.98, 1.0, 1.06])[None, :] / (LUMA @ [0.98, 1.0, 1.06])
        return rgb * p.sky_scale
    sd = p.sun_direction.copy()
    if sd[1] < 0.0:  # twilight: keep the horizon state, dimmed by sky_scale
        sd[1] = 0.0
        sd /= max(np.linalg.norm(sd), 1e-12)
    theta_s = np.arccos(np.clip(sd[1], 0.0, 1.0))
    gamma = np.arccos(np.clip(d @ sd, -1.0, 1.0))
    cy, cx, cyy = _preetham_coefficients(p.turbidity)
    yz, xz, yzc = _preetham_zenith(p.turbidity, theta_s)
    big_y = yz * _perez(theta, gamma, cy) / _perez(0.0, theta_s, cy)
    x = xz * _perez(theta, gamma, cx) / _perez(0.0, theta_s, cx)
    y = yzc * _perez(theta, gamma, cyy) / _perez(0.0, theta_s, cyy)
    y = np.maximum(y, 1e-4)
    xyz = np.stack([x * big_y / y, big_y, (1.0 - x - y) * big_y / y], -1)
    rgb = np.maximum(xyz @ _XYZ_TO_RGB.T, 0.0)
    return rgb * p.sky_scale


def sky_radiance(p: SkyParameters, directions: np.ndarray) -> np.ndarray:
    """(N,3) float64 radiance (kcd/m^2, linear RGB) seen looking along unit ``directions`` (N,3).

    Upper hemisphere: the sky model (the sun disk is not included: it is a separate light).
    Lower hemisphere: the diffuse ground.
    """
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    out = np.empty((len(d), 3))
    upper = d[:, 1] >= 0.0
    if upper.any():
        out[upper] = _sky_upper(p, d[upper])
    out[~upper] = p.ground_radiance
    out = np.maximum(out, NIGHT_SKY[None, :])  # never exactly black: a faint night sky
    return out


def _horizontal_sky_irradiance(p: SkyParameters, n: int = 48) -> np.ndarray:
    """(3,) klux on a horizontal plane from the sky's upper hemisphere (midpoint quadrature)."""
    th = (np.arange(n) + 0.5) * (np.pi / 2) / n
    ph = (np.arange(2 * n) + 0.5) * (2 * np.pi) / (2 * n)
    t, f = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(t) * np.sin(f), np.cos(t), np.sin(t) * np.cos(f)], -1).reshape(-1, 3)
    w = (np.sin(t) * np.cos(t)).reshape(-1) * (np.pi / 2 / n) * (2 * np.pi / (2 * n))
    return (np.maximum(_sky_upper(p, d), NIGHT_SKY) * w[:, None]).sum(0)


# --------------------------------------------------------------------------------------------
# lat-long maps (OpenEXR convention, see module docstring)
# --------------------------------------------------------------------------------------------

def latlong_directions(width: int, height: int | None = None) -> np.ndarray:
    """(H, W, 3) float64 unit directions at the pixel centres of a lat-long map."""
    height = width // 2 if height is None else height
    lon = np.pi - (np.arange(width) + 0.5) * (2 * np.pi / width)
    lat = np.pi / 2 - (np.arange(height) + 0.5) * (np.pi / height)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    return np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)], -1)


def latlong_solid_angles(width: int, height: int | None = None) -> np.ndarray:
    """(H, W) float64 exact solid angle of each pixel (sums to 4 pi)."""
    height = width // 2 if height is None else height
    edges = np.pi / 2 - np.arange(height + 1) * (np.pi / height)
    band = np.sin(edges[:-1]) - np.sin(edges[1:])  # integral of cos(lat) over the row
    return np.repeat((band * (2 * np.pi / width))[:, None], width, axis=1)


def direction_to_latlong(d: np.ndarray) -> np.ndarray:
    """(N,2) (u, v) in [0,1] (u right, v down from the top row) of unit directions (N,3)."""
    d = np.asarray(d, np.float64).reshape(-1, 3)
    lon = np.arctan2(d[:, 0], d[:, 2])
    lat = np.arcsin(np.clip(d[:, 1], -1, 1))
    return np.stack([(np.pi - lon) / (2 * np.pi), (np.pi / 2 - lat) / np.pi], -1)


def sky_latlong(p: SkyParameters, width: int = 256, include_sun: bool = False) -> np.ndarray:
    """(H, W, 3) float32 lat-long radiance map of the sky and ground (kcd/m^2).

    include_sun: splat the sun's irradiance into the pixels its disk falls in (at least one
    pixel), conserving its irradiance, as a measured HDR would hold it.
    """
    h = width // 2
    d = latlong_directions(width, h)
    img = sky_radiance(p, d.reshape(-1, 3)).reshape(h, width, 3)
    if include_sun and p.has_sun:
        img = splat_sun(img, p.sun_direction, p.sun_irradiance, p.sun_angle_deg)
    return img.astype(np.float32)


def splat_sun(image: np.ndarray, direction, irradiance, angle_deg: float = SUN_ANGLE_DEG) -> np.ndarray:
    """A copy of the (H, W, 3) lat-long ``image`` with a sun disk of ``angle_deg`` toward
    ``direction`` (3,) added to the pixels whose centres it covers (at least the one pixel it
    falls in), their radiance raised so the disk's irradiance is ``irradiance`` (3,)."""
    img = np.array(image, np.float64)
    h, w = img.shape[:2]
    sd = np.asarray(direction, np.float64)
    d = latlong_directions(w, h)
    inside = (d @ sd) >= np.cos(np.radians(angle_deg / 2))
    if not inside.any():
        u, v = direction_to_latlong(sd[None])[0]
        inside = np.zeros((h, w), bool)
        inside[min(int(v * h), h - 1), min(int(u * w), w - 1)] = True
    img[inside] += np.asarray(irradiance, np.float64)[: img.shape[2]] / latlong_solid_angles(w, h)[inside].sum()
    return img.astype(np.float32)
