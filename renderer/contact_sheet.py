"""A contact sheet of a baked asset: both LoDs from four sides at three times of day."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def contact_sheet(usda, out_png, size: int = 192, times=("08:00", "12:00", "18:00"),
                  azimuths=(0, 90, 180, 270)) -> Path:
    """Write a PNG grid: one row per time, columns = azimuths x (original, billboards)."""
    from PIL import Image, ImageDraw

    from renderer.camera import orbit_camera
    from renderer.render import RenderSettings, Renderer
    from renderer.scene import load_scene
    from renderer.sky_sh import daylight_lighting

    sc = load_scene(usda)
    r = Renderer()
    rows = []
    for t in times:
        lt = daylight_lighting(time=t)
        tiles = []
        for az in azimuths:
            cam = orbit_camera(sc.plant_bounds(), az, 15, 1.05, 40, 1.0)
            for lod in ("original", "billboards"):
                im = Image.fromarray(r.render(sc, lt, cam, RenderSettings(size, size, lod=lod)).image[..., :3])
                ImageDraw.Draw(im).text((4, 2), f"{t} {az} {lod[:4]}", fill=(255, 255, 255))
                tiles.append(np.asarray(im))
        rows.append(np.concatenate(tiles, axis=1))
    r.release()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(out)
    return out
