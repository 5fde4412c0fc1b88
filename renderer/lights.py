"""Which lighting a render uses: the scene's UsdLux lights, overridden by command-line flags.

Rules (README "Lighting"):

* Daylight parameters start from the defaults, then the scene's ``plantbake:*`` attributes (on
  the DistantLight / DomeLight), then the flags (``--date --time --latitude --longitude
  --timezone --weather``).
* Sky: ``--environment FILE`` if given; else the DomeLight's texture (unless a daylight flag was
  given); else the analytic daylight sky, scaled by the DomeLight intensity * 2^exposure.
* Sun (``--sun auto|split|daylight|none``): ``auto`` = the daylight model's sun when a daylight
  flag was given, else the scene's DistantLight (intensity * 2^exposure * colour, klux, along
  the light's +Z), else the environment's brightest compact region (split off), else the
  daylight model's sun. A textured environment always has its compact sun region cut out of
  the SH when any sun is used (the sun never goes through SH).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import SettingsError
from renderer import sky_sh
from renderer.sky_sh import Lighting

SUN_CHOICES = ("auto", "split", "daylight", "none")
_DAYLIGHT_KEYS = ("date", "time", "latitude", "longitude", "timezone", "weather")


@dataclass
class LightingOptions:
    date: str | None = None
    time: str | None = None
    latitude: float | None = None
    longitude: float | None = None
    timezone: float | None = None
    weather: str | None = None
    environment: str | None = None
    environment_rotation: float = 0.0
    environment_intensity: float = 1.0
    sun: str = "auto"
    window: str = sky_sh.DEFAULT_WINDOW

    def daylight_flags(self) -> dict:
        return {k: getattr(self, k) for k in _DAYLIGHT_KEYS if getattr(self, k) is not None}


def _scene_daylight(lights: dict) -> dict:
    out = {}
    for key in ("sun", "dome"):
        dl = (lights.get(key) or {}).get("daylight") or {}
        for k in _DAYLIGHT_KEYS:
            if k in dl and k not in out:
                out[k] = dl[k]
    return out


def resolve_lighting(lights: dict | None, opts: LightingOptions | None = None) -> Lighting:
    """Lighting from the scene's lights (renderer.scene.read_lights) and the flags."""
    opts = opts or LightingOptions()
    if opts.sun not in SUN_CHOICES:
        raise SettingsError(f"--sun {opts.sun!r} is not one of {', '.join(SUN_CHOICES)}")
    lights = lights or {}
    flags = opts.daylight_flags()
    params = {**_scene_daylight(lights), **flags}
    for k in ("latitude", "longitude", "timezone"):
        if k in params and params[k] is not None:
            params[k] = float(params[k])
    day = sky_sh.daylight_lighting(window=opts.window, **params)
    dome = lights.get("dome") or {}
    sun_light = lights.get("sun")
    env_path, rot, inten = None, 0.0, 1.0
    if opts.environment:
        env_path, rot, inten = opts.environment, opts.environment_rotation, opts.environment_intensity
    elif dome.get("texture") and not flags:
        env_path = dome["texture"]
        rot = dome.get("rotation_deg", 0.0)
        inten = dome.get("intensity", 1.0) * 2.0 ** dome.get("exposure", 0.0)

    # the sun
    sun_dir, sun_e, source = day.sun_direction, day.sun_irradiance, "daylight"
    choice = opts.sun
    if choice == "auto":
        if flags:
            choice = "daylight"
        elif sun_light is not None:
            choice = "usd"
        elif env_path:
            choice = "split"
        else:
            choice = "daylight"
    if choice == "usd":
        sun_dir = np.asarray(sun_light["direction"], np.float64)
        sun_e = (sun_light["intensity"] * 2.0 ** sun_light.get("exposure", 0.0)
                 * np.asarray(sun_light.get("color", (1, 1, 1)), np.float64))
        source = f"usd:{sun_light.get('prim', '')}"
    elif choice == "none":
        sun_e = np.zeros(3)
        source = "none"

    if env_path:
        lt = sky_sh.environment_lighting(env_path, rot, inten, opts.window, sun=choice != "none")
        if choice == "split":
            source = "split" if lt.has_sun else "none"
            sun_dir, sun_e = lt.sun_direction, lt.sun_irradiance
        lt.sun_direction, lt.sun_irradiance = np.asarray(sun_dir, float), np.asarray(sun_e, float)
    else:
        lt = day
        scale = float(dome.get("intensity", 1.0)) * 2.0 ** float(dome.get("exposure", 0.0)) if (dome and not flags) else 1.0
        if scale != 1.0:
            lt.sky_sh = lt.sky_sh * scale
            lt.background = (lt.background * scale).astype(np.float32)
        lt.sun_direction, lt.sun_irradiance = np.asarray(sun_dir, float), np.asarray(sun_e, float)
    if lt.sun_direction[1] < -0.01:
        lt.sun_irradiance = np.zeros(3)
    lt.description = {**lt.description, "sun_source": source,
                      "sun_irradiance_klux": [float(v) for v in lt.sun_irradiance]}
    return lt
