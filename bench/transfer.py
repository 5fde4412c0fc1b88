"""``plantbake bench transfer``: the OpenCL kernels against the Embree backend, side by side.

Per plant, the same rays for both (the transfer's own sample set at a subset of the points):
  * alpha-tested visibility rays: OpenCL any-hit with in-kernel alpha test vs Embree with the
    re-cast loop (what the Embree backend has to do), both on 2 cores;
  * opaque visibility rays: OpenCL any-hit vs Embree's own occlusion query (raw ratio);
  * the whole transfer (--whole): both backends, seconds and Mrays/s.
Then how the OpenCL time grows with triangle count (generated plants of 3 sizes) and samples.
Timings on a shared machine are noisy: compare the ratios of one run. Besides wall time every
entry has process CPU seconds (both backends run their threads in this process), which depend
much less on other processes' load; ``*_cpu`` ratios compare those. The 1-minute load average is
recorded beside each measurement.
"""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import click
import numpy as np

from bench.library import default_plants, library_dir, plant_paths, plants_options
from pipeline.cli.common import load_clean
from pipeline.examples.generate import generate_plant
from pipeline.transfer.backends import opencl_runtime as opencl
from pipeline.transfer import sampling
from pipeline.transfer import stage as transfer
from pipeline.transfer.backends.embree import EmbreeBackend
from pipeline.transfer.backends.opencl import OpenCLBackend

DEFAULT_PLANTS = "pine_medium.obj,sapling_weeping_willow.glb"
DEFAULT_GENERATED = "generated:conifer,generated:broadleaf"


load = load_clean


def ray_set(plant, samples, max_points, seed=0):
    """Scene + (origins, dirs, skip rules) in the local frame: the transfer's own rays (about +n)
    at a subset of its sample points, with their source exclusion (pipeline/transfer/rays.py)."""
    st = transfer.TransferSettings(samples=samples, seed=seed)
    sc = transfer.prepare_scene(plant, st)
    pts = transfer.sample_points(plant, sc, st)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(pts.pos), min(max_points, len(pts.pos)), replace=False))
    batch = transfer.point_batch(sc, pts, st, transfer.RaySets(sampling.local_sample_set(samples, seed),
                                                                sampling.local_sample_set(samples, seed)))
    o, d = batch.hemisphere(idx, 0, batch.sets.full)
    n = d.shape[1]
    return sc, np.repeat(o, n, axis=0), d.reshape(-1, 3), np.repeat(batch.skip[idx], n, axis=0)


def time_rays(sc, o, d, skip, alpha: bool, repeats: int = 3):
    """Same rays through both backends, interleaved ``repeats`` times; best of each. With
    alpha=False both backends are built without the alpha test (opaque rays)."""
    st = transfer.TransferSettings(threads=2)
    cl = OpenCLBackend(sc, st, alpha_test=alpha)
    em = EmbreeBackend(sc, st, alpha_test=alpha)
    cl.occluded(o[:256], d[:256], skip[:256])  # compile + warm
    cl_t, cl_c, em_t, em_c = [], [], [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        occ_cl = cl.occluded(o, d, skip)
        cl_t.append(time.perf_counter() - t0)
        cl_c.append(time.process_time() - c0)
        c0, t0 = time.process_time(), time.perf_counter()
        occ_em = em.occluded(o, d, skip)
        em_t.append(time.perf_counter() - t0)
        em_c.append(time.process_time() - c0)
    n = len(o)
    return {"rays": n, "opencl_mrays_s": n / min(cl_t) / 1e6, "embree_mrays_s": n / min(em_t) / 1e6,
            "ratio_opencl_over_embree": min(em_t) / min(cl_t),
            "opencl_mrays_per_cpu_s": n / min(cl_c) / 1e6, "embree_mrays_per_cpu_s": n / min(em_c) / 1e6,
            "ratio_cpu": min(em_c) / min(cl_c), "load_1min": os.getloadavg()[0],
            "disagree_fraction": float(np.mean(occ_cl != occ_em)), "occluded_fraction": float(occ_em.mean())}


def whole_transfer(plant, backend, samples, bands=3):
    TransferSettings, compute_transfer = transfer.TransferSettings, transfer.compute_transfer
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    tr = compute_transfer(plant, TransferSettings(backend=backend, samples=samples, bands=bands,
                                                  shadowing=True, translucency=True))
    s = tr.stats
    return {"seconds": time.perf_counter() - t0, "seconds_cpu": s["seconds_cpu"], "rays": s["rays"],
            "points": s["points"], "mrays_s": s["rays"] / max(s["seconds_direct"], 1e-9) / 1e6,
            "seconds_bvh": s["seconds_bvh"], "load_1min": 0.5 * (load0 + os.getloadavg()[0])}


def peak_rss_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


@click.command(name="transfer")
@plants_options(DEFAULT_PLANTS, DEFAULT_GENERATED)
@click.option("--samples", type=int, default=256, show_default=True, help="Rays per point for the ray tests.")
@click.option("--points", type=int, default=2000, show_default=True, help="Points per plant for the ray tests.")
@click.option("--whole/--no-whole", default=False, help="Also time the whole transfer with both backends.")
@click.option("--whole-samples", type=int, default=1024, show_default=True)
@click.option("--scaling/--no-scaling", default=True, help="Growth with triangle count and samples.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, library, samples, points, whole, whole_samples, scaling, json_out):
    """OpenCL vs Embree on the same rays (alpha-tested and opaque), both using 2 cores."""
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    report = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "device": opencl.device_name(), "load_1min_start": os.getloadavg()[0]},
              "plants": {}, "scaling": {}}
    rows = []
    lib = library_dir(library)
    for name, path in plant_paths(plants or default_plants(lib, DEFAULT_PLANTS, DEFAULT_GENERATED), lib):
        click.echo(f"{name}: loading", err=True)
        plant = load(path)
        sc, o, d, skip = ray_set(plant, samples, points)
        entry = {"triangles": plant.n_faces, "vertices": plant.n_vertices}
        if sc.any_alpha:
            entry["alpha_rays"] = time_rays(sc, o, d, skip, alpha=True)
        entry["opaque_rays"] = time_rays(sc, o, d, skip, alpha=False)
        if whole:
            click.echo(f"{name}: whole transfer, {whole_samples} samples", err=True)
            entry["whole_opencl"] = whole_transfer(plant, "opencl", whole_samples)
            entry["whole_embree"] = whole_transfer(plant, "embree", whole_samples)
            entry["whole_ratio"] = entry["whole_embree"]["seconds"] / entry["whole_opencl"]["seconds"]
        report["plants"][name] = entry
        for kind in ("alpha_rays", "opaque_rays"):
            if kind in entry:
                e = entry[kind]
                rows.append((name, kind, e["rays"], e["opencl_mrays_s"], e["embree_mrays_s"], e["ratio_opencl_over_embree"],
                             e["ratio_cpu"], e["load_1min"]))
    if scaling:
        for size in (5000, 20000, 80000):
            click.echo(f"scaling: broadleaf {size} triangles", err=True)
            plant = generate_plant("broadleaf", seed=0, size=size)
            r = whole_transfer(plant, "opencl", 128)
            report["scaling"][f"triangles_{plant.n_faces}"] = r
        plant = generate_plant("broadleaf", seed=0, size=20000)
        for s in (64, 256, 1024):
            click.echo(f"scaling: {s} samples", err=True)
            report["scaling"][f"samples_{s}"] = whole_transfer(plant, "opencl", s)
    report["peak_rss_mb"] = peak_rss_mb()
    click.echo(f"{'plant':30s} {'rays':10s} {'n':>9s} {'OpenCL Mr/s':>12s} {'Embree Mr/s':>12s} {'CL/Embree':>10s}"
               f" {'(CPU s)':>8s} {'load':>5s}")
    for r in rows:
        click.echo(f"{r[0]:30s} {r[1]:10s} {r[2]:9d} {r[3]:12.3f} {r[4]:12.3f} {r[5]:10.2f}x {r[6]:7.2f}x {r[7]:5.1f}")
    for name, e in report["plants"].items():
        if "whole_opencl" in e:
            click.echo(f"{name}: whole transfer OpenCL {e['whole_opencl']['seconds']:.1f} s "
                       f"({e['whole_opencl']['seconds_cpu']:.1f} CPU s), Embree {e['whole_embree']['seconds']:.1f} s "
                       f"({e['whole_embree']['seconds_cpu']:.1f} CPU s), ratio {e['whole_ratio']:.2f}x")
    for k, v in report["scaling"].items():
        click.echo(f"scaling {k:20s} {v['seconds']:8.2f} s ({v['seconds_cpu']:.1f} CPU s) {v['mrays_s']:.3f} Mrays/s"
                   f"  ({v['rays']:,} rays, load {v['load_1min']:.1f})")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=2))
