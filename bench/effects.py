"""``plantbake bench effects``: transfer time with each effect off and on (OpenCL backend).

For each effect E (shadowing, translucency, interreflection) two configurations are timed, best
of ``--repeats``: E on, and E off with every other effect as in the "on" run. E's cost when on is
the time it adds. E's cost when off is measured from the off run itself: the seconds of E's own
phase, the rays cast for it and whether the kernels were built with E's option. A switched-off
effect is compiled out of the kernels (OpenCL build options) and casts no rays, so its cost when
off must be ~0 % of its cost when on (issue 10 asks for <= 5 %).

Translucency is timed on one-sided transfer (``two_sided=False``): there the back hemisphere is
cast only for translucency, which is the case where the effect has rays of its own (two-sided
leaves cast the back hemisphere for their back side anyway).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import click

from bench.library import default_plants, library_dir, plant_paths, plants_options
from bench.transfer import load
from pipeline.transfer.stage import TransferSettings, compute_transfer

# effect -> (settings with the effect on, the same settings with it off)
DEFAULT_PLANTS = "aspen_small.obj,pine_medium.obj"
DEFAULT_GENERATED = "generated:broadleaf,generated:conifer"
EFFECTS = {
    "shadowing": (dict(shadowing=True, translucency=True), dict(shadowing=False, translucency=True)),
    "translucency": (dict(shadowing=True, translucency=True, two_sided=False),
                     dict(shadowing=True, translucency=False, two_sided=False)),
    "interreflection": (dict(shadowing=True, translucency=True, interreflection=True, bounces=1),
                        dict(shadowing=True, translucency=True, interreflection=False)),
}


def _own_work(effect: str, stats: dict, rays_off_baseline: int | None = None) -> float:
    """Seconds spent in the effect's own phase, from the transfer's stats."""
    if effect == "interreflection":
        return float(stats.get("seconds_bounces", 0.0))
    if effect == "shadowing":
        return float(stats.get("seconds_kernel", 0.0)) if stats.get("rays", 0) else 0.0
    return 0.0


def _time(plant, settings, repeats):
    best, tr = None, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = compute_transfer(plant, settings)
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best, tr


@click.command(name="effects")
@plants_options(DEFAULT_PLANTS, DEFAULT_GENERATED)
@click.option("--samples", type=int, default=256, show_default=True)
@click.option("--bands", type=int, default=3, show_default=True)
@click.option("--repeats", type=int, default=3, show_default=True)
@click.option("--backend", type=click.Choice(["opencl", "embree"]), default="opencl", show_default=True)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, library, samples, bands, repeats, backend, json_out):
    """Transfer seconds with each effect on and off, and what a switched-off effect still costs."""
    report = {"samples": samples, "bands": bands, "backend": backend, "repeats": repeats,
              "plants": {}}
    rows = []
    lib = library_dir(library)
    spec = plants or default_plants(lib, DEFAULT_PLANTS, DEFAULT_GENERATED)
    for name, path in plant_paths(spec, lib):
        plant = load(path)
        compute_transfer(plant, TransferSettings(samples=4, bands=bands, backend=backend))  # warm
        res = {}
        for effect, (on_kw, off_kw) in EFFECTS.items():
            click.echo(f"{name}: {effect} on/off", err=True)
            s_on = TransferSettings(samples=samples, bands=bands, backend=backend, **on_kw)
            s_off = TransferSettings(samples=samples, bands=bands, backend=backend, **off_kw)
            t_on, tr_on = _time(plant, s_on, repeats)
            t_off, tr_off = _time(plant, s_off, repeats)
            added = t_on - t_off
            rays_for_e = tr_on.stats["rays"] - tr_off.stats["rays"]
            own_off = _own_work(effect, tr_off.stats)
            own_on = _own_work(effect, tr_on.stats) or max(added, 0.0)
            res[effect] = {
                "on_seconds": t_on, "off_seconds": t_off, "added_seconds": added,
                "rays_on": tr_on.stats["rays"], "rays_off": tr_off.stats["rays"],
                "rays_for_effect": rays_for_e,
                "effects_compiled_on": s_on.effects(), "effects_compiled_off": s_off.effects(),
                "own_seconds_on": own_on, "own_seconds_off": own_off,
                "off_cost_over_on_cost": (own_off / own_on) if own_on > 0 else 0.0,
            }
            rows.append((name, effect, res[effect]))
        report["plants"][name] = {"triangles": plant.n_faces, **res}
    click.echo(f"{'plant':28s} {'effect':16s} {'on s':>8s} {'off s':>8s} {'adds s':>8s} "
               f"{'rays for it':>12s} {'own s on':>9s} {'own s off':>9s} {'off/on':>7s}")
    for name, effect, r in rows:
        click.echo(f"{name:28s} {effect:16s} {r['on_seconds']:8.2f} {r['off_seconds']:8.2f} "
                   f"{r['added_seconds']:8.2f} {r['rays_for_effect']:12,d} {r['own_seconds_on']:9.3f} "
                   f"{r['own_seconds_off']:9.3f} {100 * r['off_cost_over_on_cost']:6.1f}%")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=2))
