"""A "measured-looking" HDR sky made from the daylight model, for image-based-lighting tests.

Real captured skies differ from the analytic model by a sun that is a few very bright pixels
(not a separate light), clouds, sensor noise, and a horizon that is not a mathematical line.
``measured_sky`` adds those to ``pipeline.daylight.sky_latlong`` deterministically (seeded), so
IBL code (SH projection, windowing, sun splitting) meets what it will meet in practice, while the
project still knows the truth it was made from. Lat-long in the OpenEXR convention
(pipeline/daylight.py); radiance in kcd/m^2, linear Rec.709.

    python -m renderer.sky_exr sky.exr --time 09:30 --weather clear --width 512
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pipeline import daylight
from pipeline.color import LUMA
from renderer.sky_sh import write_exr


def _value_noise(h: int, w: int, rng: np.random.Generator, octaves: int = 5) -> np.ndarray:
    out = np.zeros((h, w))
    amp, total = 1.0, 0.0
    for o in range(octaves):
        gh, gw = 2 + (2 << o), 4 + (4 << o)
        g = rng.random((gh, gw + 1))
        g[:, -1] = g[:, 0]  # wrap in longitude
        y = np.linspace(0, gh - 1, h)
        x = np.linspace(0, gw, w, endpoint=False)
        y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
        fy, fx = (y - y0)[:, None], (x - x0)[None, :]
        y1, x1 = np.minimum(y0 + 1, gh - 1), x0 + 1
        s = lambda a: a * a * (3 - 2 * a)
        fy, fx = s(fy), s(fx)
        v = (g[y0][:, x0] * (1 - fx) + g[y0][:, x1] * fx) * (1 - fy) + (g[y1][:, x0] * (1 - fx) + g[y1][:, x1] * fx) * fy
        out += amp * v
        total += amp
        amp *= 0.5
    return out / total


def measured_sky(params: daylight.SkyParameters, width: int = 512, clouds: float = 0.2,
                 noise: float = 0.01, seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32: analytic sky + sun disk pixels + clouds + noise + uneven horizon."""
    rng = np.random.default_rng(seed)
    img = daylight.sky_latlong(params, width, include_sun=False).astype(np.float64)
    h = width // 2
    d = daylight.latlong_directions(width, h)
    up = d[..., 1]
    if clouds > 0 and params.model == "preetham":
        n = _value_noise(h, width, rng)
        cover = np.clip((n - (1.0 - clouds)) / 0.12, 0.0, 1.0) * (up > 0.03)
        # clouds: grey-white, lit roughly like the sky near the zenith
        zen = daylight.sky_radiance(params, np.array([[0, 1.0, 0]]))[0]
        lum = float(zen @ LUMA)
        cloud = np.full(3, 1.3 * lum) * (0.7 + 0.3 * n[..., None])
        img = img * (1 - cover[..., None]) + cloud * cover[..., None]
    # a tree-line horizon: the ground rises to a few degrees at random azimuths
    edge = np.radians(1.0 + 2.5 * _value_noise(1, width, rng, 3)[0])
    lat = np.arcsin(np.clip(up, -1, 1))
    treeline = (lat < edge[None, :]) & (lat >= 0)
    img[treeline] = params.ground_radiance * 0.5
    img *= 1.0 + noise * rng.standard_normal(img.shape)
    img = np.maximum(img, 0.0)
    if params.has_sun:
        sun = daylight.sky_latlong(params, width, include_sun=True) - daylight.sky_latlong(params, width)
        img += sun
    return img.astype(np.float32)


def write_sky_exr(path, date="2026-06-21", time="09:30", latitude=48.0, weather="clear",
                  width: int = 512, clouds: float = 0.2, noise: float = 0.01, seed: int = 0,
                  longitude=None) -> Path:
    """Write ``measured_sky`` of a daylight state as a float EXR; returns the path."""
    p = daylight.sky_parameters(date, time, latitude, longitude, weather)
    return write_exr(path, measured_sky(p, width, clouds, noise, seed))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--date", default="2026-06-21")
    ap.add_argument("--time", default="09:30")
    ap.add_argument("--latitude", type=float, default=48.0)
    ap.add_argument("--weather", default="clear")
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--clouds", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    print(write_sky_exr(a.out, a.date, a.time, a.latitude, a.weather, a.width, a.clouds, seed=a.seed))


if __name__ == "__main__":
    main()
