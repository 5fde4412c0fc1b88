"""``plantbake bench hot-spot PLANT``: the lit fraction of what a camera sees, against the lit
fraction the billboards' sun table averages.

A porous crown seen from near the sun's direction shows mostly what the sun lights (the hot
spot), seen from the far side mostly what it does not. A billboard texel's sun table
(``pipeline.bake.sun_table``) holds the lit fraction of the surface its *plane* sees, the same
for every camera. This bench measures both on the original plant with the transfer's rays and
alpha rule: from each of the ground-truth grid's cameras (orthographic here: a size x size
grid of parallel rays over the bounding sphere, first alpha-tested hit), the lit fraction of the
hits toward the sun; and over the billboards' covered samples of the default cloud (both
sides). docs/accuracy/ground-truth.md, "Where the table's remaining deficit is: the hot spot".
"""
from __future__ import annotations

import json

import click
import numpy as np

from bench.sun_spread import covered_samples
from pipeline.bake.sun_table import sun_occluded
from pipeline.cli.common import load_clean
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.daylight import sun_direction
from pipeline.plan.effects import QUALITY_PRESETS
from pipeline.transfer.stage import TransferSettings, make_backend, prepare_scene
from renderer.camera import orbit_direction

AZIMUTHS = (0.0, 90.0, 180.0, 270.0)
ELEVATIONS = (10.0, 30.0)


def lit_fraction(scene, backend, fn: np.ndarray, points: np.ndarray, faces: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(N,) 1.0 where the ray from each point (world, N x 3) on its face toward s (unit) is free:
    the sun table's rays (``pipeline.bake.sun_table.sun_occluded``)."""
    return 1.0 - sun_occluded(scene, backend, points, fn[faces], faces, s).astype(np.float64)


def seen_points(plant, scene, backend, az: float, el: float, size: int):
    """First hits (world points (M, 3), faces (M,)) of size x size parallel rays from the orbit
    direction (az, el) over the plant's bounding sphere."""

    lo, hi = plant.positions.min(0), plant.positions.max(0)
    c, r = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    v = orbit_direction(az, el)
    u = np.cross([0.0, 1.0, 0.0], v)
    u /= np.linalg.norm(u)
    w = np.cross(v, u)
    g = np.linspace(-r, r, size)
    x, y = np.meshgrid(g, g)
    o = c + 2 * r * v + x.reshape(-1, 1) * u + y.reshape(-1, 1) * w
    d = np.broadcast_to((-v).astype(np.float32), o.shape).copy()
    face, t, _, _ = backend.closest(scene.to_local(o).astype(np.float32), d, None)
    hit = face >= 0
    return o[hit] - (t[hit, None] * scene.scale) * v, face[hit].astype(np.int64)


def measure(plant, time: str = "09:30", size: int = 300) -> dict:

    ts = TransferSettings()
    scene = prepare_scene(plant, ts)
    backend = make_backend(scene, ts)
    s = sun_direction(time=time)
    fn = plant.face_normals().astype(np.float64)
    views = []
    for az in AZIMUTHS:
        for el in ELEVATIONS:
            p, f = seen_points(plant, scene, backend, az, el, size)
            views.append({"azimuth": az, "elevation": el, "hits": int(len(f)),
                          "lit": float(lit_fraction(scene, backend, fn, p, f, s).mean()) if len(f) else None})
    pr = QUALITY_PRESETS["default"]
    cloud = cluster_plant(plant, ClusterSettings(epsilon=pr.epsilon, max_angle=pr.max_angle, bark=pr.bark))
    lit = [lit_fraction(scene, backend, fn, p, f, s) for _, _, _, _, p, f in covered_samples(plant, cloud)]
    lit = np.concatenate(lit) if lit else np.zeros(0)
    return {"time": time, "sun": s.tolist(), "views": views, "billboard_samples": int(len(lit)),
            "billboards_lit": float(lit.mean()) if len(lit) else None}


@click.command(name="hot-spot")
@click.argument("plants", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--time", "time_", default="09:30", show_default=True, help="Solar time of the sun (21 June, 48 N).")
@click.option("--size", default=300, show_default=True, help="Rays per side of each camera's grid.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, time_, size, json_out):
    """Lit fraction of what each grid camera sees against the billboards' covered samples' (PLANTS: mesh files)."""

    out = {}
    click.echo("| plant | " + " | ".join(f"{a:g}°/{e:g}°" for a in AZIMUTHS for e in ELEVATIONS) + " | billboards' samples |")
    click.echo("|---|" + "---|" * (len(AZIMUTHS) * len(ELEVATIONS) + 1))
    for path in plants:
        res = measure(load_clean(path), time_, size)
        out[str(path)] = res
        cells = [f"{v['lit']:.3f}" if v["lit"] is not None else "-" for v in res["views"]]
        click.echo(f"| {str(path).split('/')[-1]} | " + " | ".join(cells) + f" | {res['billboards_lit']:.3f} |")
    if json_out:
        with open(json_out, "w") as f:
            json.dump(out, f, indent=1)
