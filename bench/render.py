"""``plantbake bench render``: frame time of a forest, billboards against original meshes.

One run, side by side: for each instance count (default 1,000 and 10,000) a forest of one asset
on a jittered grid with random rotations about +Y, over a ground plane, seen from above at an
angle, under clear daylight with the sun shadow map. Frame time = shadow pass + main pass +
tone mapping, GPU finished (glFinish), read-back excluded; the median of ``--frames`` frames
after one warm-up frame. Triangles drawn are counted in the main pass (after frustum culling)
and in the shadow pass. The compare error (FLIP, PSNR) of the asset's billboards against its
original is reported beside it. On Mesa llvmpipe these are CPU timings: read the ratios.
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np


def forest_instances(count: int, spacing: float, seed: int = 0) -> np.ndarray:
    """(count, 4, 4) local->world: jittered square grid, random yaw, scale 0.85..1.15."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(count)))
    ij = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:count]
    xz = (ij - (side - 1) / 2) * spacing + rng.uniform(-0.3, 0.3, (count, 2)) * spacing
    yaw = rng.uniform(0, 2 * np.pi, count)
    s = rng.uniform(0.85, 1.15, count)
    m = np.tile(np.eye(4), (count, 1, 1))
    c, sn = np.cos(yaw) * s, np.sin(yaw) * s
    m[:, 0, 0], m[:, 0, 2], m[:, 2, 0], m[:, 2, 2] = c, sn, -sn, c
    m[:, 1, 1] = s
    m[:, 0, 3], m[:, 2, 3] = xz[:, 0], xz[:, 1]
    return m


def _prototype(asset: str | None):
    from renderer.scene import load_asset_prototype, prototype_from_artifacts
    from renderer.synthetic import bush, subdivide_cards

    if asset:
        return load_asset_prototype(asset), str(asset)
    pl, tr, cl, bk = bush(60, seed=0)
    dense, dtr = subdivide_cards(pl, tr, 4)
    return prototype_from_artifacts(dense, dtr, cl, bk, name="dense_bush"), \
        "synthetic bush: 60 leaf cards, original = cards subdivided 4x4 (1,920 triangles)"


def run_bench(asset=None, counts=(1000, 10000), size=(640, 480), frames=3, compare_views=4,
              progress=None) -> dict:
    from renderer.camera import orbit_camera
    from renderer.compare import compare_lods
    from renderer.render import RenderSettings, Renderer
    from renderer.scene import Scene, ground_prototype, single_asset_scene
    from renderer.sky_sh import daylight_lighting

    say = progress or (lambda m: None)
    proto, label = _prototype(asset)
    r = Renderer()
    lt = daylight_lighting(time="10:00")
    spacing = max(2.2 * proto.radius, 0.5)
    rows = []
    for n in counts:
        mats = forest_instances(n, spacing, seed=1)
        half = 0.5 * spacing * np.ceil(np.sqrt(n)) + spacing
        g = np.array([[-half, 0, -half], [half, 0, -half], [half, 0, half], [-half, 0, half]])
        ground = ground_prototype(g, np.array([[0, 2, 1], [0, 3, 2]]), bands=proto.bands)
        sc = Scene([proto], [mats], ground)
        cam = orbit_camera(sc.plant_bounds(), 30, 35, 0.9, 40, size[0] / size[1], sc.bounds())
        row = {"instances": n}
        for lod in ("billboards", "original"):
            st = RenderSettings(size[0], size[1], lod=lod, shadow_size=4096)
            if n == counts[0]:  # uploads and shader compilation, once per LoD
                say(f"{n} instances, {lod}: warm-up")
                r.render(sc, lt, cam, st)
            times, res = [], None
            for f in range(frames):
                say(f"{n} instances, {lod}: frame {f + 1}/{frames}")
                res = r.render(sc, lt, cam, st)
                times.append(res.stats["seconds"]["frame"])
            row[lod] = {"frame_s": float(np.median(times)), "frames_s": times,
                        "shadow_s": res.stats["seconds"]["shadow"], "main_s": res.stats["seconds"]["main"],
                        "triangles": res.stats["triangles"], "shadow_triangles": res.stats["shadow_triangles"],
                        "instances_drawn": res.stats["instances"], "draw_calls": res.stats["draw_calls"]}
        row["speedup"] = row["original"]["frame_s"] / row["billboards"]["frame_s"]
        rows.append(row)
    say("compare error of the asset")
    cmp = compare_lods(single_asset_scene(proto), {"10:00": lt}, views=compare_views, size=(256, 256),
                       renderer=r, picture=False)
    with r.ctx:
        device = r.ctx.info.get("GL_RENDERER", "?")
    r.release()
    target = next((row for row in rows if row["instances"] == 10000), rows[-1])
    return {"asset": label, "device": device, "size": list(size),
            "frames": frames, "rows": rows, "compare": cmp.overall,
            "target": {"instances": target["instances"], "speedup": target["speedup"],
                       "goal": 10.0, "met": bool(target["speedup"] >= 10.0)},
            "note": "llvmpipe: CPU timings on a shared 2-core machine; compare ratios within this run"}


@click.command("render")
@click.option("--asset", type=click.Path(dir_okay=False), default=None,
              help="Asset .usda to instance (default: a synthetic dense bush).")
@click.option("--counts", default="1000,10000", show_default=True, help="Instance counts.")
@click.option("--size", default="640x480", show_default=True)
@click.option("--frames", type=int, default=3, show_default=True, help="Timed frames per case (median).")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write results as JSON.")
@click.option("-q", "--quiet", is_flag=True)
def cmd(asset, counts, size, frames, json_out, quiet):
    """Frame time of 1,000 / 10,000-instance forests: billboards vs original meshes."""
    from renderer.options import parse_size as _size

    ns = tuple(int(c) for c in counts.split(",") if c.strip())
    if not ns or min(ns) < 1 or max(ns) > 200000 or not 1 <= frames <= 50:
        raise click.BadParameter("counts must be 1..200000 and frames 1..50")
    out = run_bench(asset, ns, _size(size), frames,
                    progress=None if quiet else (lambda m: click.echo(m, err=True)))
    click.echo(f"asset: {out['asset']}\ndevice: {out['device']} ({out['note']})")
    click.echo(f"{'instances':>9} | {'billboards ms':>13} {'tris':>10} | {'original ms':>11} {'tris':>11} | {'speedup':>7}")
    for row in out["rows"]:
        b, o = row["billboards"], row["original"]
        click.echo(f"{row['instances']:>9} | {b['frame_s'] * 1e3:13.1f} {b['triangles']:>10,} | "
                   f"{o['frame_s'] * 1e3:11.1f} {o['triangles']:>11,} | {row['speedup']:6.1f}x")
    c = out["compare"]
    click.echo(f"compare (billboards vs original, {c['views']} views): FLIP {c['flip_mean']:.4f} "
               f"(plant {c['flip_mean_plant']:.4f}), PSNR {c['psnr_db']:.2f} dB")
    t = out["target"]
    click.echo(f"target >= 10x at {t['instances']} instances: {'met' if t['met'] else 'NOT met'} ({t['speedup']:.1f}x)")
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(out, indent=2))
