"""``plantbake cluster INPUT [--epsilon E | --billboards K] [--bark MODE] [--json]``: build the
billboard cloud of a plant and print its summary."""
from __future__ import annotations

import json

import click

from pipeline.cli.common import load_clean
from pipeline.errors import SettingsError


def cloud_summary(cloud, input_path=None) -> dict:
    """Plain-JSON summary: cloud stats and, per billboard, plane, frame, size, error, coverage."""
    s = dict(cloud.stats)
    out = {"input": str(input_path) if input_path is not None else None, **s, "billboards_detail": []}
    for i, b in enumerate(cloud.billboards):
        out["billboards_detail"].append({
            "index": i,
            "normal": [float(x) for x in b.normal],
            "offset": float(b.offset),
            "origin": [float(x) for x in b.origin],
            "axis_u": [float(x) for x in b.axis_u],
            "axis_v": [float(x) for x in b.axis_v],
            "size": [float(x) for x in b.size],
            "faces": int(len(b.faces)),
            "max_error": float(b.max_error),
            "coverage": float(b.coverage),
        })
    return out


@click.command(name="cluster")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("--epsilon", type=float, default=None,
              help="Error bound, fraction of the bounding-sphere diameter (default: the default "
                   "quality preset's, 0.015).")
@click.option("--billboards", type=int, default=None,
              help="Target billboard count instead of an error bound (smallest error that fits).")
@click.option("--bark", type=click.Choice(["auto", "billboard", "mesh"]), default=None,
              help="Bark: thick branches as a mesh (auto), all on planes, all mesh (default: the "
                   "default quality preset's, as `plantbake bake` clusters: mesh).")
@click.option("--max-angle", type=float, default=None, metavar="DEGREES",
              help="Angle bound: a plane carries only faces within this angle of its normal "
                   "(default: the default quality preset's, 30).")
@click.option("--bark-triangles", type=int, default=2000, show_default=True,
              help="Triangle budget of the simplified bark mesh.")
@click.option("--method", type=click.Choice(["greedy", "kmeans"]), default="greedy",
              show_default=True, help="Plane search algorithm.")
@click.option("--texels-per-meter", type=float, default=128.0, show_default=True,
              help="Texel density for the texture-area figure.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def cluster_cmd(input_path, epsilon, billboards, bark, max_angle, bark_triangles, method,
                texels_per_meter, seed, as_json):
    """Cluster INPUT into a billboard cloud and print billboards, triangles and errors."""
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.cluster.stage import DEFAULT_EPSILON, ClusterSettings, cluster_plant
    from pipeline.plan.effects import QUALITY_PRESETS

    if epsilon is not None and billboards is not None:
        raise SettingsError("give either --epsilon or --billboards, not both")
    settings = ClusterSettings(
        epsilon=DEFAULT_EPSILON if epsilon is None else epsilon, billboards=billboards,
        bark=QUALITY_PRESETS["default"].bark if bark is None else bark,
        max_angle=QUALITY_PRESETS["default"].max_angle if max_angle is None else max_angle,
        bark_triangles=bark_triangles, method=method, texels_per_meter=texels_per_meter, seed=seed)
    settings.validate()
    click.echo(f"clustering {input_path} ...", err=True)
    plant = load_clean(input_path)
    cloud = cluster_plant(plant, settings)
    if as_json:
        click.echo(json.dumps(cloud_summary(cloud, input_path), indent=2))
        return
    s = cloud.stats
    click.echo(f"{input_path}: {s['billboards']} billboards ({s['method']}), epsilon {s['epsilon']:.4g} "
               f"({s['epsilon_m']:.4g} m of {s['diameter_m']:.4g} m)")
    if s["parts"] > 1:
        click.echo(f"  {s['parts']} separate plants, each within epsilon of its own diameter: "
                   + ", ".join(f"{e:.3g}" for e in s["epsilon_m_parts"]) + " m")
    click.echo(f"  triangles in {s['triangles_in']}, out {s['triangles_out']} "
               f"(bark mesh {s['bark_triangles_out']} from {s['bark_faces_in']})")
    click.echo(f"  error max {s['max_error']:.4g} mean {s['mean_error']:.4g} (fraction of diameter)"
               + (f", {len(s['oversize'])} card(s) thicker than the bound on their own plane"
                  if s["oversize"] else ""))
    click.echo(f"  texture area {s['texture_area_m2']:.4g} m^2 = {s['texture_texels'] / 1e6:.3g} Mtexels "
               f"at {s['texels_per_meter']:g} texels/m, mean coverage {s['mean_coverage']:.2f}")
    click.echo(f"  {s['seconds']:.2f} s")
