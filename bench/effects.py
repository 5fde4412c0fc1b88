"""``plantbake bench effects``: transfer time with each effect off and on (OpenCL backend).

Configurations per plant: none (analytic unshadowed), shadowing, shadowing + translucency,
shadowing + translucency + interreflection (1 bounce). The cost of an effect is the time it adds;
a switched-off effect is not compiled into the kernels (build options) and casts no rays for it,
so "off" costs nothing beyond the configuration without it. Timings on a shared machine are noisy.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import click

from bench.transfer import SHARED, load

CONFIGS = {
    "none": dict(shadowing=False, translucency=False, interreflection=False),
    "shadowing": dict(shadowing=True, translucency=False, interreflection=False),
    "shadowing+translucency": dict(shadowing=True, translucency=True, interreflection=False),
    "shadowing+translucency+interreflection": dict(shadowing=True, translucency=True, interreflection=True, bounces=1),
}


@click.command(name="effects")
@click.option("--plants", default="aspen_small.obj,pine_medium.obj", show_default=True)
@click.option("--samples", type=int, default=128, show_default=True)
@click.option("--bands", type=int, default=3, show_default=True)
@click.option("--backend", type=click.Choice(["opencl", "embree"]), default="opencl", show_default=True)
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, samples, bands, backend, json_out):
    """Transfer seconds per effect configuration, and what each effect adds."""
    from pipeline.transfer import TransferSettings, compute_transfer

    report = {"samples": samples, "bands": bands, "backend": backend, "plants": {}}
    for name in [p.strip() for p in plants.split(",") if p.strip()]:
        path = Path(name) if Path(name).exists() else SHARED / name
        if not path.exists():
            click.echo(f"skip {name}: not found", err=True)
            continue
        plant = load(path)
        compute_transfer(plant, TransferSettings(samples=4, bands=bands, backend=backend))  # compile/warm
        res = {}
        for cname, kw in CONFIGS.items():
            click.echo(f"{name}: {cname}", err=True)
            t0 = time.perf_counter()
            tr = compute_transfer(plant, TransferSettings(samples=samples, bands=bands, backend=backend, **kw))
            res[cname] = {"seconds": time.perf_counter() - t0, "rays": tr.stats["rays"],
                          "shape": list(tr.coeffs.shape)}
        keys = list(CONFIGS)
        for a, b in zip(keys, keys[1:]):
            added = b.split("+")[-1]
            on, off = res[b]["seconds"], res[a]["seconds"]
            res[f"cost_{added}"] = {"on_seconds": on, "off_seconds": off, "added_seconds": on - off,
                                    "off_over_on": off / on if on else 0.0}
        report["plants"][name] = {"triangles": plant.n_faces, **res}
    click.echo(f"{'plant':28s} {'configuration':40s} {'seconds':>9s} {'rays':>12s}")
    for name, r in report["plants"].items():
        for cname in CONFIGS:
            click.echo(f"{name:28s} {cname:40s} {r[cname]['seconds']:9.2f} {r[cname]['rays']:12,d}")
        for k, v in r.items():
            if k.startswith("cost_"):
                click.echo(f"{name:28s} {k:40s} adds {v['added_seconds']:.2f} s (without it: "
                           f"{100 * v['off_over_on']:.0f} % of the time with it)")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=2))
