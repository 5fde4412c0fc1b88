"""``plantbake bench render``: frame time of a forest against its instance count, for
``billboards``, ``original`` and ``auto`` (per-instance level of detail), with memory.

One run, side by side: for each instance count (default 1,000, 10,000 and 100,000) a forest of
one asset on a jittered grid with random rotations about +Y, over a ground plane, seen across
the forest from its edge at eye height (near plants large, far ones a few pixels: the view a
level of detail is for; ``--view above`` keeps the old view from above at an angle), under clear
daylight with the sun shadow map. Frame time = the passes (shadow, sky, main, tonemap) plus the
CPU work between them ("other": LoD selection, instance uploads), GPU finished (glFinish),
read-back excluded; the median of ``--frames`` frames after one warm-up frame per mode and
count. CPU: the process's CPU time over the timed frame (every llvmpipe thread; on a shared
machine the steadier figure of the work a frame takes; wall >= CPU / cores). Memory: the process's peak resident set (VmHWM) and the GPU buffers the renderer holds
(vertex, index, instance and storage buffers; textures beside it). ``original`` is skipped above
``--original-max`` instances (minutes a frame on llvmpipe). The default asset is a synthetic
bush whose levels come from the real cluster and bake stages (renderer.synthetic.lod_bush:
original = 60 cards subdivided 4x4, 1,920 triangles). On Mesa llvmpipe these are CPU timings:
read the ratios.
"""
from __future__ import annotations

import json
import os
import resource
import time
from pathlib import Path

import click
import numpy as np

from renderer.camera import Camera, look_at, orbit_camera, perspective
from renderer.compare import compare_lods, flip
from renderer.options import parse_size
from renderer.render import RenderSettings, Renderer
from renderer.scene import Scene, ground_prototype, load_asset_prototype, single_asset_scene
from renderer.sky_sh import daylight_lighting
from renderer.synthetic import lod_bush

MODES = ("billboards", "original", "auto")
# the same auto frame without MSAA (RenderSettings.msaa = 0; `plantbake render --msaa 0`): llvmpipe
# pays ~10x for far plants' tiny triangles with MSAA 4x (the --breakdown table)
AUTO_NO_MSAA = "auto_msaa0"
# the same auto frame with every plant at the MSAA rate (RenderSettings.msaa_pixels = 0;
# `--msaa-pixels 0`): by default plants under 40 px go to a one-sample pass (passes/one_sample.py)
AUTO_ALL_MSAA = "auto_all_msaa"
# the same auto frame with the billboards drawn flat (RenderSettings.relief = False;
# `--flat-billboards`): what the relief's march and depth write cost (shaders/relief.glsl)
AUTO_FLAT = "auto_flat"
VARIANTS = {AUTO_ALL_MSAA: {"msaa_pixels": 0.0}, AUTO_NO_MSAA: {"msaa": 0}, AUTO_FLAT: {"relief": False}}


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
    if asset:
        return load_asset_prototype(asset), str(asset)
    return lod_bush(60, seed=0, subdivide=4, name="dense_bush"), \
        "synthetic bush: 60 leaf cards, original = cards subdivided 4x4 (1,920 triangles), " \
        "cloud of 60 cards + coarser clouds from the real cluster/bake stages"


def edge_camera(half: float, height: float, aspect: float, fov: float = 50.0):
    """From the middle of the forest's south edge at ``height`` m, looking north across it."""
    eye = np.array([0.0, height, half + 0.5])
    target = np.array([0.0, 0.0, -half * 0.3])
    far = 2.5 * half + 10
    return Camera(look_at(eye, target), perspective(fov, aspect, 0.1, far), eye, 0.1, far, fov, aspect,
                  spec=f"edge:{height:g}m")


def _peak_rss_mb() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _texture_bytes(proto) -> int:
    n = 0
    for parts in [proto.billboards] + [c.billboards for c in proto.coarse]:
        for b in parts:
            n += sum(np.asarray(l).size for l in b.atlas.color)  # RGBA8
            n += sum(2 * np.asarray(l).size for side in b.atlas.sh for l in side)  # RGBA16F
            for chains in (b.atlas.sun or [], b.atlas.bounce or []):  # the direct sun's atlases
                n += sum(2 * np.asarray(l).size for side in chains for l in side)
    return int(n)


def _cpu_frame(r, sc, lt, cam, st) -> tuple[float, dict]:
    """(process CPU seconds, stats) of one frame after a warm-up frame."""
    r.render(sc, lt, cam, st)
    c0 = time.process_time()
    res = r.render(sc, lt, cam, st)
    return time.process_time() - c0, res.stats


def level_breakdown(r, sc, lt, cam, size, n_levels: int, extra: dict) -> list[dict]:
    """Where an ``auto`` frame's work goes: CPU seconds of the frame without shadows drawing
    one level's instances alone (``only_level``; no ground), with MSAA 4x and without, then the
    whole frame without the shadow pass and with it. CPU time, not wall time: steady on a shared
    machine."""
    cases = [(f"level {k}", {"only_level": k, "shadows": False}) for k in range(n_levels)]
    cases = [("nothing (sky, tone map, LoD selection)", {"only_level": n_levels, "shadows": False})] + cases
    cases += [("all levels + ground", {"shadows": False}), ("all + shadow pass", {})]
    out = []
    for name, kw in cases:
        row = {"case": name}
        for msaa in (4, 0):  # MSAA 4x for every plant (no one-sample pass): what MSAA costs by level
            st = RenderSettings(size[0], size[1], lod="auto", read_linear=False, msaa=msaa, msaa_pixels=0.0,
                                **kw, **extra)
            cpu, stats = _cpu_frame(r, sc, lt, cam, st)
            row[f"cpu_s_msaa{msaa}"] = cpu
            row["triangles"] = stats["triangles"]
            row["shadow_triangles"] = stats["shadow_triangles"]
        out.append(row)
    return out


def msaa_pixels_sweep(r, sc, lt, cam, size, values, extra: dict) -> dict:
    """What the one-sample pass (RenderSettings.msaa_pixels) trades: per threshold, the ``auto``
    frame's wall and CPU seconds and its mean FLIP against a 2x2-supersampled frame (twice the
    size at MSAA 4x for every plant, ``lod_pixels`` doubled so that each instance keeps its level:
    16 samples a pixel), and the same for one sample throughout (``msaa 0``)."""
    w, h = size
    px = extra.get("lod_pixels", RenderSettings().lod_pixels)
    ref = r.render(sc, lt, cam, RenderSettings(2 * w, 2 * h, lod="auto", msaa=4, msaa_pixels=0.0,
                                               lod_pixels=2 * px, read_linear=False))
    ref = ref.image[..., :3].reshape(h, 2, w, 2, 3).astype(np.float64).mean(axis=(1, 3)) / 255.0
    rows = []
    for msaa, value in [(4, float(v)) for v in values] + [(0, 0.0)]:
        st = RenderSettings(w, h, lod="auto", msaa=msaa, msaa_pixels=value, read_linear=False, **extra)
        r.render(sc, lt, cam, st)
        c0 = time.process_time()
        res = r.render(sc, lt, cam, st)
        rows.append({"msaa": msaa, "msaa_pixels": value, "frame_s": res.stats["seconds"]["frame"],
                     "cpu_s": time.process_time() - c0, "one_sample": res.stats["one_sample"],
                     "flip_vs_supersampled": flip(ref.astype(np.float32),
                                                  res.image[..., :3].astype(np.float32) / 255.0)[1]})
    return {"instances": int(sum(len(m) for m in sc.instances)), "rows": rows}


def run_bench(asset=None, counts=(1000, 10000, 100000), size=(1280, 720), frames=2, compare_views=4,
              progress=None, view="edge", original_max=10000, lod_pixels=None, breakdown=False,
              sweep=None) -> dict:
    say = progress or (lambda m: None)
    load_start = os.getloadavg()[0]
    proto, label = _prototype(asset)
    r = Renderer()
    lt = daylight_lighting(time="10:00")
    spacing = max(2.2 * proto.radius, 0.5)
    height = float(proto.bounds[1][1]) * 1.2 + 0.5
    extra = {} if lod_pixels is None else {"lod_pixels": float(lod_pixels)}
    rows = []
    for n in counts:
        mats = forest_instances(n, spacing, seed=1)
        half = 0.5 * spacing * np.ceil(np.sqrt(n)) + spacing
        g = np.array([[-half, 0, -half], [half, 0, -half], [half, 0, half], [-half, 0, half]])
        ground = ground_prototype(g, np.array([[0, 2, 1], [0, 3, 2]]), bands=proto.bands)
        sc = Scene([proto], [mats], ground)
        aspect = size[0] / size[1]
        cam = edge_camera(half, height, aspect) if view == "edge" else \
            orbit_camera(sc.plant_bounds(), 30, 35, 0.9, 40, aspect, sc.bounds())
        row = {"instances": n}
        for lod in MODES + tuple(VARIANTS):
            if lod == "original" and n > original_max:
                row[lod] = None
                continue
            st = RenderSettings(size[0], size[1], lod="auto" if lod in VARIANTS else lod, read_linear=False,
                                **VARIANTS.get(lod, {}), **extra)
            say(f"{n} instances, {lod}: warm-up")
            r.render(sc, lt, cam, st)  # uploads, shader compilation, this count's light buffer
            times, cpus, res = [], [], None
            for f in range(frames if n <= 10000 else 1):
                say(f"{n} instances, {lod}: frame {f + 1}")
                c0 = time.process_time()
                res = r.render(sc, lt, cam, st)
                cpus.append(time.process_time() - c0)
                times.append(res.stats["seconds"]["frame"])
            sec = res.stats["seconds"]
            row[lod] = {"frame_s": float(np.median(times)), "frames_s": times,
                        "cpu_s": float(np.median(cpus)), "load_avg": os.getloadavg()[0],
                        "shadow_s": sec["shadow"], "sky_s": sec["sky"], "main_s": sec["main"],
                        "tonemap_s": sec["tonemap"], "other_s": sec["other"],
                        "triangles": res.stats["triangles"], "shadow_triangles": res.stats["shadow_triangles"],
                        "instances_drawn": res.stats["instances"], "one_sample": res.stats["one_sample"],
                        "draw_calls": res.stats["draw_calls"],
                        "levels": res.stats["levels"], "fading": res.stats["lod_fading"],
                        "shadow_casters": res.stats["shadow_casters"],
                        "gpu_buffer_mb": res.stats["gpu_buffer_bytes"] / 2 ** 20,
                        "peak_rss_mb": _peak_rss_mb()}
        b, o, a = row["billboards"], row["original"], row["auto"]
        row["speedup"] = o["frame_s"] / b["frame_s"] if o else None
        row["auto_vs_original"] = o["frame_s"] / a["frame_s"] if o else None
        row["auto_vs_billboards"] = a["frame_s"] / b["frame_s"]
        rows.append(row)
        if breakdown and n == max(counts):
            say(f"{n} instances, auto: breakdown by level")
            breakdown = {"instances": n, "cases": level_breakdown(r, sc, lt, cam, size, 2 + len(proto.coarse), extra)}
        if sweep and n == max(counts):
            say(f"{n} instances, auto: --msaa-pixels sweep against a supersampled frame")
            sweep = msaa_pixels_sweep(r, sc, lt, cam, size, sweep, extra)
    say("compare error of the asset")
    cmp = compare_lods(single_asset_scene(proto), {"10:00": lt}, views=compare_views, size=(256, 256),
                       renderer=r, picture=False)
    with r.ctx:
        device = r.ctx.info.get("GL_RENDERER", "?")
    r.release()
    target = next((row for row in rows if row["instances"] == 10000), rows[-1])
    big = next((row for row in rows if row["instances"] == 100000), None)
    return {"asset": label, "device": device, "size": list(size), "view": view,
            "load_avg": [load_start, os.getloadavg()[0]],
            "breakdown": breakdown or None, "msaa_pixels_sweep": sweep or None,
            "frames": frames, "rows": rows, "compare": cmp.overall,
            "texture_mb": _texture_bytes(proto) / 2 ** 20,
            "lod_levels": 2 + len(proto.coarse),
            "target": {"instances": target["instances"], "speedup": target["speedup"],
                       "goal": 10.0, "met": bool(target["speedup"] and target["speedup"] >= 10.0)},
            "auto_target": {
                "instances": target["instances"], "vs_original": target["auto_vs_original"],
                "vs_billboards": target["auto_vs_billboards"],
                "met": bool(target["auto_vs_original"] and target["auto_vs_original"] >= 5.0
                            and target["auto_vs_billboards"] <= 1.5),
                "frame_100k_s": big["auto"]["frame_s"] if big else None,
                "met_100k": bool(big and big["auto"]["frame_s"] < 2.0),
                "frame_100k_all_msaa_s": big[AUTO_ALL_MSAA]["frame_s"] if big else None,
                "frame_100k_msaa0_s": big[AUTO_NO_MSAA]["frame_s"] if big else None,
                "frame_100k_flat_s": big[AUTO_FLAT]["frame_s"] if big else None,
                "met_100k_msaa0": bool(big and big[AUTO_NO_MSAA]["frame_s"] < 2.0)},
            "note": "llvmpipe: CPU timings on a shared 2-core machine; compare ratios within this run"}


@click.command("render")
@click.option("--asset", type=click.Path(dir_okay=False), default=None,
              help="Asset .usda to instance (default: a synthetic dense bush with a LoD chain).")
@click.option("--counts", default="1000,10000,100000", show_default=True, help="Instance counts.")
@click.option("--size", default="1280x720", show_default=True)
@click.option("--frames", type=int, default=2, show_default=True,
              help="Timed frames per case up to 10k instances (median); one above.")
@click.option("--view", type=click.Choice(["edge", "above"]), default="edge", show_default=True)
@click.option("--original-max", type=int, default=10000, show_default=True,
              help="Skip 'original' above this many instances.")
@click.option("--lod-pixels", type=float, default=None, help="auto: switch size (default 150 px).")
@click.option("--breakdown", is_flag=True,
              help="Also split the largest count's auto frame by level, MSAA on and off (CPU time).")
@click.option("--sweep-msaa-pixels", "sweep", default=None, metavar="PX,PX,...",
              help="Also time the largest count's auto frame at these --msaa-pixels values and "
                   "measure each against a 2x2-supersampled frame (FLIP).")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write results as JSON.")
@click.option("-q", "--quiet", is_flag=True)
def cmd(asset, counts, size, frames, view, original_max, lod_pixels, breakdown, sweep, json_out, quiet):
    """Frame time of 1k / 10k / 100k-instance forests: billboards, original and auto LoD."""
    ns = tuple(int(c) for c in counts.split(",") if c.strip())
    if not ns or min(ns) < 1 or max(ns) > 200000 or not 1 <= frames <= 50:
        raise click.BadParameter("counts must be 1..200000 and frames 1..50")
    try:
        sweep = [float(v) for v in sweep.split(",") if v.strip()] if sweep else None
    except ValueError:
        raise click.BadParameter(f"{sweep!r} is not a comma-separated list of pixel sizes", param_hint="--sweep-msaa-pixels")
    if sweep and not all(0 <= v <= 1e5 for v in sweep):
        raise click.BadParameter("sizes must be in 0..100000", param_hint="--sweep-msaa-pixels")
    out = run_bench(asset, ns, parse_size(size), frames, view=view, original_max=original_max,
                    lod_pixels=lod_pixels, breakdown=breakdown, sweep=sweep, progress=None if quiet else (lambda m: click.echo(m, err=True)))
    click.echo(f"asset: {out['asset']}\ndevice: {out['device']} ({out['note']})")
    click.echo(f"size {out['size'][0]}x{out['size'][1]}, view {view}, {out['lod_levels']} levels of detail, "
               f"textures {out['texture_mb']:.1f} MB")
    click.echo(f"load average (1 min) {out['load_avg'][0]:.1f} at the start, {out['load_avg'][1]:.1f} at the end")
    click.echo(f"{'instances':>9} | {'mode':>13} | {'frame ms':>9} {'cpu ms':>7} {'shadow':>7} {'main':>7} {'other':>7} | "
               f"{'tris':>11} | {'levels (instances)':>24} | {'GPU MB':>7} {'RSS MB':>7}")
    for row in out["rows"]:
        for lod in MODES + tuple(VARIANTS):
            m = row[lod]
            if m is None:
                click.echo(f"{row['instances']:>9} | {lod:>13} | {'skipped':>9}")
                continue
            click.echo(f"{row['instances']:>9} | {lod:>13} | {m['frame_s'] * 1e3:9.1f} {m['cpu_s'] * 1e3:7.0f} {m['shadow_s'] * 1e3:7.1f} "
                       f"{m['main_s'] * 1e3:7.1f} {m['other_s'] * 1e3:7.1f} | {m['triangles']:>11,} | "
                       f"{str(m['levels']):>24} | {m['gpu_buffer_mb']:7.1f} {m['peak_rss_mb']:7.0f}")
        ratios = f"auto/billboards {row['auto_vs_billboards']:.2f}x"
        if row["speedup"]:
            ratios = f"original/billboards {row['speedup']:.1f}x, original/auto {row['auto_vs_original']:.1f}x, " + ratios
        click.echo(f"{'':>9}   {ratios}")
    c = out["compare"]
    click.echo(f"compare (billboards vs original, {c['views']} views): FLIP {c['flip_mean']:.4f} "
               f"(plant {c['flip_mean_plant']:.4f}), PSNR {c['psnr_db']:.2f} dB")
    t, a = out["target"], out["auto_target"]
    if t["speedup"]:
        click.echo(f"target >= 10x at {t['instances']} instances: {'met' if t['met'] else 'NOT met'} ({t['speedup']:.1f}x)")
    if a["vs_original"]:
        click.echo(f"auto at {a['instances']}: {a['vs_original']:.1f}x faster than original (goal >= 5), "
                   f"{a['vs_billboards']:.2f}x billboards' time (goal <= 1.5): {'met' if a['met'] else 'NOT met'}")
    if a["frame_100k_s"] is not None:
        click.echo(f"auto at 100,000: {a['frame_100k_s']:.2f} s a frame (goal < 2 s): "
                   f"{'met' if a['met_100k'] else 'NOT met'}; every plant at MSAA 4x "
                   f"{a['frame_100k_all_msaa_s']:.2f} s, without MSAA {a['frame_100k_msaa0_s']:.2f} s "
                   f"({'met' if a['met_100k_msaa0'] else 'NOT met'})")
    if out["breakdown"]:
        click.echo(f"auto at {out['breakdown']['instances']:,}, by level (CPU ms of a frame; levels alone, "
                   f"no shadow pass, no ground):")
        click.echo(f"{'case':>40} | {'MSAA 4x':>8} {'no MSAA':>8} | {'triangles':>10}")
        for c in out["breakdown"]["cases"]:
            tris = c["triangles"] + c["shadow_triangles"]
            click.echo(f"{c['case']:>40} | {c['cpu_s_msaa4'] * 1e3:8.0f} {c['cpu_s_msaa0'] * 1e3:8.0f} | {tris:>10,}")
    if out["msaa_pixels_sweep"]:
        sw = out["msaa_pixels_sweep"]
        click.echo(f"auto at {sw['instances']:,}: plants under PX px at one sample (FLIP against a 2x2-supersampled frame):")
        click.echo(f"{'MSAA':>5} {'PX':>7} | {'frame ms':>9} {'cpu ms':>7} | {'one-sample':>10} | {'FLIP':>7}")
        for c in sw["rows"]:
            click.echo(f"{c['msaa']:>5} {c['msaa_pixels']:7.0f} | {c['frame_s'] * 1e3:9.1f} {c['cpu_s'] * 1e3:7.0f} | "
                       f"{c['one_sample']:>10,} | {c['flip_vs_supersampled']:7.4f}")
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(out, indent=2))
