"""The lat-long sky a reference is lit by: exactly the lighting plantbake's renderer uses
(``renderer.lights.resolve_lighting``), with its sun put back into the map as a disk.

The renderer lights with ``Lighting.background`` (the analytic daylight sky, or the HDR with its
compact sun region cut out) plus a directional sun; the path tracer gets the same radiance as
one lat-long map in the README's convention (image centre toward +Z, u = 0.25 toward +X, top
row +Y), resampled bilinearly to ``width`` columns and the sun splatted into it as a
``sun_angle_deg`` disk of the same irradiance (pipeline.daylight.splat_sun). Mitsuba's
``envmap`` uses the same orientation (checked by tests/test_reference.py), so it is passed on
unrotated. No Mitsuba needed here.
"""
from __future__ import annotations

import numpy as np

from pipeline import daylight
from renderer.sky_sh import Lighting, sample_latlong

REFERENCE_SKY_WIDTH = 2048  # columns: the 0.53 degree sun covers a few pixels


def sky_with_sun(lt: Lighting, width: int = REFERENCE_SKY_WIDTH) -> np.ndarray:
    """(width / 2, width, 3) float32 lat-long radiance of ``lt``: background + sun disk."""
    bg = np.asarray(lt.background, np.float32)
    h = width // 2
    if bg.shape[:2] == (h, width):
        img = bg.copy()
    else:
        uv = daylight.direction_to_latlong(daylight.latlong_directions(width, h).reshape(-1, 3))
        img = sample_latlong(bg, uv).reshape(h, width, -1)[..., :3].astype(np.float32)
    if lt.has_sun:
        img = daylight.splat_sun(img, lt.sun_direction, lt.sun_irradiance, lt.sun_angle_deg)
    return img
