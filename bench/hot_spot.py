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

``--billboards`` also asks what the billboards show. The default cloud flattened (each billboard's
faces projected onto its plane, the alpha rule unchanged: what its atlas holds, at the sample
level) is ray-cast from the same cameras; at its hits: ``table``, the exact mean lit fraction of
the hit's table block (TABLE_BLOCK texels of the bake's density, over all its covered samples:
the table without its ray noise); ``shown_in_original``, the fraction of hits whose own point on
the original plant the camera sees there too; ``seen_table``, the block's lit fraction over the
samples the camera sees in the original (E[V_v V_s] / E[V_v]); ``cloud_shadow``, the flattened
cloud's own sun visibility at the hit (what a shadow map of the billboards gives).
"""
from __future__ import annotations

import json

import click
import numpy as np

from bench.sun_spread import covered_samples
from pipeline.bake.sun_gain import first_hits, flattened
from pipeline.bake.sun_table import sun_occluded
from pipeline.cli.common import load_clean
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.daylight import sun_direction
from pipeline.bake.stage import BakeSettings, billboard_grids
from pipeline.plan.effects import QUALITY_PRESETS
from pipeline.transfer.stage import TransferSettings, make_backend, prepare_scene
from renderer.camera import orbit_direction

AZIMUTHS = (0.0, 90.0, 180.0, 270.0)
ELEVATIONS = (10.0, 30.0)
# colour texels a side of a sun-table block at the bake's defaults (sh_scale 2: the table is the
# colour's level 3; pipeline/bake/stage.py)
TABLE_BLOCK = 8


def lit_fraction(scene, backend, fn: np.ndarray, points: np.ndarray, faces: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(N,) 1.0 where the ray from each point (world, N x 3) on its face toward s (unit) is free:
    the sun table's rays (``pipeline.bake.sun_table.sun_occluded``)."""
    return 1.0 - sun_occluded(scene, backend, points, fn[faces], faces, s).astype(np.float64)


def seen_points(plant, scene, backend, az: float, el: float, size: int):
    """First hits (world points (M, 3), faces (M,)) of size x size parallel rays from the orbit
    direction (az, el) over the plant's bounding sphere (``pipeline.bake.sun_gain.first_hits``)."""
    return first_hits(plant, scene, backend, orbit_direction(az, el), size)


def _unflatten(plant, flat, faces: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The original plant's points (M, 3) at the barycentrics of points q on the flat faces."""
    a, b = flat.positions[flat.faces[faces]], plant.positions[plant.faces[faces]]
    e1, e2, w = a[:, 1] - a[:, 0], a[:, 2] - a[:, 0], q - a[:, 0]
    d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    d20, d21 = (w * e1).sum(1), (w * e2).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 0, d00 * d11 - d01 * d01, 1.0)
    b1, b2 = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    return b[:, 0] + b1[:, None] * (b[:, 1] - b[:, 0]) + b2[:, None] * (b[:, 2] - b[:, 0])


def _block_keys(bb, index: int, side: np.ndarray, pts: np.ndarray, tpm: float) -> np.ndarray:
    q = pts - bb.origin
    u = np.floor(q @ bb.axis_u * tpm / TABLE_BLOCK).astype(np.int64)
    v = np.floor(q @ bb.axis_v * tpm / TABLE_BLOCK).astype(np.int64)
    return ((index * (1 << 20) + (u + (1 << 9))) * (1 << 10) + (v + (1 << 9))) * 2 + side


def billboards_seen(plant, cloud, scene, backend, s: np.ndarray, size: int) -> list[dict]:
    """Per grid camera what the flattened cloud shows, lit (module docstring)."""
    fn = plant.face_normals().astype(np.float64)
    flat, owner = flattened(plant, cloud)
    ts = TransferSettings()
    fscene = prepare_scene(flat, ts)
    fbackend = make_backend(fscene, ts)
    ffn = flat.face_normals()
    ffn = np.where(np.linalg.norm(ffn, axis=1, keepdims=True) > 0, ffn, fn)
    tpm = billboard_grids(plant, cloud, BakeSettings())[0]
    keys, lit, pts, faces = [], [], [], []
    for _, _, n, _, p, f in covered_samples(plant, cloud):
        i = int(owner[f[0]])
        bb = cloud.billboards[i]
        side = np.full(len(f), 0 if n[0] @ bb.normal >= 0 else 1)
        keys.append(_block_keys(bb, i, side, p, tpm))
        lit.append(lit_fraction(scene, backend, fn, p, f, s))
        pts.append(p)
        faces.append(f)
    keys, lit, pts, faces = (np.concatenate(x) for x in (keys, lit, pts, faces))
    uk, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
    table = np.bincount(inv, lit, len(uk)) / cnt
    out = []
    for az in AZIMUTHS:
        for el in ELEVATIONS:
            v = orbit_direction(az, el)
            seen = lit_fraction(scene, backend, fn, pts, faces, v)
            joint, shown = np.bincount(inv, seen * lit, len(uk)), np.bincount(inv, seen, len(uk))
            seen_table = np.where(shown > 0, joint / np.maximum(shown, 1e-12), table)
            q, g = seen_points(flat, fscene, fbackend, az, el, size)
            cloud_shadow = lit_fraction(fscene, fbackend, ffn, q, g, s)
            row = {"azimuth": az, "elevation": el, "hits": int(len(g))}
            bb_hit = owner[g] >= 0
            if bb_hit.any():
                hk = np.zeros(len(g), np.int64)
                for i in np.unique(owner[g][bb_hit]):
                    sel = np.nonzero(owner[g] == i)[0]
                    bb = cloud.billboards[int(i)]
                    hk[sel] = _block_keys(bb, int(i), np.full(len(sel), 0 if v @ bb.normal >= 0 else 1), q[sel], tpm)
                pos = np.minimum(np.searchsorted(uk, hk), len(uk) - 1)
                found = bb_hit & (uk[pos] == hk)
                orig_pts = _unflatten(plant, flat, g, q)
                row.update({
                    "table": float(np.where(found, table[pos], cloud_shadow).mean()),
                    "seen_table": float(np.where(found, seen_table[pos], cloud_shadow).mean()),
                    "shown_in_original": float(lit_fraction(scene, backend, fn, orig_pts, g, v).mean()),
                    "cloud_shadow": float(cloud_shadow.mean()),
                    "hits_in_a_block": float(found.mean()),
                })
            out.append(row)
    return out


def measure(plant, time: str = "09:30", size: int = 300, billboards: bool = False) -> dict:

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
    out = {"time": time, "sun": s.tolist(), "views": views, "billboard_samples": int(len(lit)),
           "billboards_lit": float(lit.mean()) if len(lit) else None}
    if billboards:
        for row, b in zip(views, billboards_seen(plant, cloud, scene, backend, s, size)):
            row["billboards"] = b
    return out


@click.command(name="hot-spot")
@click.argument("plants", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--time", "time_", default="09:30", show_default=True, help="Solar time of the sun (21 June, 48 N).")
@click.option("--size", default=300, show_default=True, help="Rays per side of each camera's grid.")
@click.option("--billboards", is_flag=True, help="Also what the default cloud shows from each camera, lit (module docstring).")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, time_, size, billboards, json_out):
    """Lit fraction of what each grid camera sees against the billboards' covered samples' (PLANTS: mesh files)."""

    out = {}
    click.echo("| plant | " + " | ".join(f"{a:g}°/{e:g}°" for a in AZIMUTHS for e in ELEVATIONS) + " | billboards' samples |")
    click.echo("|---|" + "---|" * (len(AZIMUTHS) * len(ELEVATIONS) + 1))
    for path in plants:
        res = measure(load_clean(path), time_, size, billboards)
        out[str(path)] = res
        cells = [f"{v['lit']:.3f}" if v["lit"] is not None else "-" for v in res["views"]]
        click.echo(f"| {str(path).split('/')[-1]} | " + " | ".join(cells) + f" | {res['billboards_lit']:.3f} |")
        for key in ("table", "seen_table", "shown_in_original", "cloud_shadow") if billboards else ():
            cells = [f"{v['billboards'][key]:.3f}" if key in v.get("billboards", {}) else "-" for v in res["views"]]
            click.echo(f"| {str(path).split('/')[-1]}: billboards' {key} | " + " | ".join(cells) + " | |")
    if json_out:
        with open(json_out, "w") as f:
            json.dump(out, f, indent=1)
