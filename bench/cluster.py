"""``plantbake bench cluster``: billboard count, error and time of the two plane searches.

For each plant (real ones from the plant library, bench/library.py, or generated) at three epsilon (fraction of the diameter): billboards,
max / mean error, triangles out, texture area and seconds for ``greedy`` (Décoret-style) and
``kmeans`` (Huang-style), side by side with their ratios and the published anchors (Lacewell et
al. 2006: 20,610-triangle spruce -> 78 billboards at eps 0.04; Fuhrmann et al. 2005: 15-50
polygons a tree). Then the growth of the cost with face count on generated plants of 3 sizes.
"""
from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import click

from bench.library import default_plants, library_dir, plant_paths, plants_options

PLANT_FILES = "aspen_small.obj,oak_medium.obj,bush_1.obj,pine_medium.obj,flower_bushes.glb,sapling_weeping_willow.glb"
GENERATED = "generated:broadleaf,generated:conifer,generated:shrub,generated:grass"
ANCHORS = {
    "lacewell_2006": {"triangles": 20610, "epsilon": 0.04, "billboards": 78,
                      "note": "spruce, stochastic search, two 2K^2 textures"},
    "lacewell_2006_coarse": {"triangles": 20610, "epsilon": 0.10, "billboards": 43},
    "fuhrmann_2005": {"billboards_min": 15, "billboards_max": 50, "note": "polygons a tree"},
}


def _run(plant, eps, method, bark="auto"):
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.cluster.stage import ClusterSettings, cluster_plant

    t0, c0 = time.perf_counter(), time.process_time()
    cloud = cluster_plant(plant, ClusterSettings(epsilon=eps, method=method, bark=bark))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = cloud.stats
    return {"billboards": s["billboards"], "max_error": s["max_error"], "mean_error": s["mean_error"],
            "triangles_out": s["triangles_out"], "bark_faces_in": s["bark_faces_in"],
            "texture_area_m2": s["texture_area_m2"], "mean_coverage": s["mean_coverage"],
            "oversize": len(s["oversize"]), "elements": s["elements"],
            "seconds": wall, "cpu_seconds": cpu, "seconds_planes": s["seconds_planes"]}


@click.command(name="cluster")
@plants_options(PLANT_FILES, GENERATED)
@click.option("--epsilons", default="0.01,0.02,0.04", show_default=True)
@click.option("--methods", default="greedy,kmeans", show_default=True)
@click.option("--sizes", default="10000,40000,150000", show_default=True,
              help="Triangle counts of the generated plants for the growth figure ('' = skip).")
@click.option("--kmeans-max-elements", type=int, default=40000, show_default=True,
              help="Skip kmeans where the plant has more elements than this (it is O(E*K)).")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write results as JSON.")
def cmd(plants, library, epsilons, methods, sizes, kmeans_max_elements, json_out):
    """Billboard count, error and time: greedy vs kmeans on real plants, and growth with faces."""
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.cli.common import load_clean

    eps_list = [float(e) for e in epsilons.split(",") if e]
    method_list = [m for m in methods.split(",") if m]
    rows = []
    lib = library_dir(library)
    for name, path in plant_paths(plants or default_plants(lib, PLANT_FILES, GENERATED), lib):
        plant = load_clean(path)
        for eps in eps_list:
            row = {"plant": name, "triangles": plant.n_faces, "epsilon": eps}
            for m in method_list:
                if m == "kmeans" and row.get("greedy", {}).get("elements", 0) > kmeans_max_elements:
                    row[m] = None
                    continue
                click.echo(f"  {name} eps {eps} {m} ...", err=True)
                row[m] = _run(plant, eps, m)
            g, k = row.get("greedy"), row.get("kmeans")
            if g and k:
                row["ratio_kmeans_over_greedy"] = {
                    "billboards": k["billboards"] / max(g["billboards"], 1),
                    "seconds": k["seconds"] / max(g["seconds"], 1e-9),
                    "texture_area": k["texture_area_m2"] / max(g["texture_area_m2"], 1e-12)}
            rows.append(row)

    growth = []
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.examples.generate import generate_plant

    for size in [int(s) for s in sizes.split(",") if s]:
        plant = generate_plant("broadleaf", seed=0, size=size)
        click.echo(f"  generated broadleaf {plant.n_faces} triangles ...", err=True)
        r = _run(plant, 0.02, "greedy")
        growth.append({"kind": "broadleaf", "triangles": plant.n_faces, **r})
    for i in range(1, len(growth)):
        a, b = growth[i - 1], growth[i]
        b["cost_exponent"] = _exponent(a["triangles"], b["triangles"], a["cpu_seconds"], b["cpu_seconds"])

    _print_table(rows, method_list, growth)
    result = {"host": platform.node(), "python": platform.python_version(), "anchors": ANCHORS,
              "rows": rows, "growth": growth,
              "note": "timings on a shared 2-core CPU: noisy; cpu_seconds is process CPU time"}
    if json_out:
        Path(json_out).write_text(json.dumps(result, indent=2))
        click.echo(f"wrote {json_out}", err=True)


def _exponent(n0, n1, t0, t1):
    import math

    return math.log(max(t1, 1e-9) / max(t0, 1e-9)) / math.log(n1 / n0)


def _print_table(rows, methods, growth):
    hdr = f"{'plant':28s} {'tris':>7s} {'eps':>5s}"
    for m in methods:
        hdr += f" | {m:>6s} bb  maxerr meanerr    s"
    hdr += " | k/g bb  k/g s"
    click.echo(hdr)
    click.echo("-" * len(hdr))
    for r in rows:
        line = f"{r['plant']:28s} {r['triangles']:7d} {r['epsilon']:5.2f}"
        for m in methods:
            v = r.get(m)
            line += (" | " + " " * 30) if v is None else \
                f" | {v['billboards']:9d} {v['max_error']:7.4f} {v['mean_error']:7.4f} {v['seconds']:5.1f}"
        ratio = r.get("ratio_kmeans_over_greedy")
        line += f" | {ratio['billboards']:6.2f} {ratio['seconds']:6.2f}" if ratio else " |"
        click.echo(line)
    click.echo("anchors: Lacewell 2006 spruce 20,610 tris -> 78 billboards at eps 0.04 (43 at 0.10); "
               "Fuhrmann 2005: 15-50 polygons a tree")
    if growth:
        click.echo(f"\n{'growth (greedy, eps 0.02)':28s} {'tris':>7s} {'bb':>4s} {'wall s':>7s} {'cpu s':>7s} {'exp':>5s}")
        for g in growth:
            e = g.get("cost_exponent")
            click.echo(f"{'broadleaf':28s} {g['triangles']:7d} {g['billboards']:4d} {g['seconds']:7.2f} "
                       f"{g['cpu_seconds']:7.2f} {'' if e is None else f'{e:5.2f}'}")
