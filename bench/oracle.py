"""``plantbake bench oracle``: the transfer backends against the brute-force oracle, ray for ray.

Per plant: the rays of a random sample of points (the transfer's own sample set, both hemispheres
as each point casts them, with its source-exclusion rule) through the oracle
(pipeline/transfer/oracle.py) and both backends; the share of identical occlusion and closest
faces and the named cause of every disagreement. With ``--whole`` also the relative RMS between
the two backends' whole transfer (all effects, one bounce). Counts, not timings: the load does
not change them.
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from bench.library import default_plants, library_dir, plant_paths, plants_options
from bench.transfer import load
from pipeline.transfer import oracle
from pipeline.transfer import stage as transfer
from pipeline.transfer.backends.embree import EmbreeBackend
from pipeline.transfer.backends.opencl import OpenCLBackend

DEFAULT_PLANTS = "aspen_small.obj,pine_medium.obj,oak_medium.obj,bush_1.obj,flower_bushes.glb,sapling_weeping_willow.glb"
DEFAULT_GENERATED = "generated:conifer,generated:broadleaf,generated:grass"


def rel_rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


@click.command(name="oracle")
@plants_options(DEFAULT_PLANTS, DEFAULT_GENERATED)
@click.option("--points", type=int, default=200, show_default=True, help="Sample points per plant.")
@click.option("--samples", type=int, default=64, show_default=True)
@click.option("--seed", type=int, default=7, show_default=True)
@click.option("--whole/--no-whole", default=False, help="Also the whole transfer of both backends.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, library, points, samples, seed, whole, json_out):
    """OpenCL and Embree against the brute-force oracle, ray for ray, with named causes."""
    report = {"points": points, "samples": samples, "seed": seed, "plants": {}}
    lib = library_dir(library)
    for name, path in plant_paths(plants or default_plants(lib, DEFAULT_PLANTS, DEFAULT_GENERATED), lib):
        click.echo(f"{name}: oracle", err=True)
        plant = load(path)
        st = transfer.TransferSettings(samples=samples, seed=seed)
        sc = transfer.prepare_scene(plant, st)
        pts = transfer.sample_points(plant, sc, st)
        batch = transfer.point_batch(sc, pts, st, transfer.ray_sets(st))
        idx = np.sort(np.random.default_rng(0).choice(len(batch), min(points, len(batch)), replace=False))
        entry = oracle.check_backends(sc, batch, idx, [OpenCLBackend(sc, st), EmbreeBackend(sc, st)])
        if whole:
            kw = dict(samples=samples, bands=3, seed=seed, shadowing=True, translucency=True,
                      interreflection=True, bounces=1)
            a = transfer.compute_transfer(plant, transfer.TransferSettings(backend="opencl", **kw)).coeffs
            b = transfer.compute_transfer(plant, transfer.TransferSettings(backend="embree", **kw)).coeffs
            entry["whole_relative_rms"] = rel_rms(a, b)
        report["plants"][name] = entry
    click.echo(f"{'plant':28s} {'rays':>7s} {'backend':8s} {'occl. same':>10s} {'closest same':>12s}  causes")
    for name, e in report["plants"].items():
        for be in ("opencl", "embree"):
            r = e[be]
            causes = "; ".join(f"{k}: {v}" for k, v in {**r["causes"], **{f"closest {k}": v for k, v in
                                                                          r["closest_causes"].items()}}.items())
            click.echo(f"{name:28s} {r['rays']:7d} {be:8s} {100 * r['identical_fraction']:9.3f}% "
                       f"{100 * r['closest_identical_fraction']:11.3f}%  {causes or '-'}")
        if "whole_relative_rms" in e:
            click.echo(f"{name:28s} whole transfer OpenCL vs Embree: relative RMS {e['whole_relative_rms']:.2e}")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=2))
