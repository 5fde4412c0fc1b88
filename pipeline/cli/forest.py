"""``plantbake forest ASSET.usda... -o forest.usda --count N --area W,D``: a forest scene."""
from __future__ import annotations

import json

import click


def _area(ctx, param, value):
    try:
        w, d = (float(x) for x in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected W,D in metres (e.g. 50,30), got {value!r}") from None
    return (w, d)


def _weights(value):
    if value is None:
        return None
    try:
        return tuple(float(x) for x in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected a comma list of numbers (e.g. 4,2,1), got {value!r}") from None


@click.command(name="forest")
@click.argument("assets", metavar="ASSET.usda...", nargs=-1, type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Scene file to write (.usda, .usdc or .usd).")
@click.option("--count", type=int, default=100, show_default=True, help="Number of plants.")
@click.option("--area", default="50,50", show_default=True, callback=_area,
              help="W,D: extent in metres along X (east) and Z (south), centred on the origin.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--spacing", type=float, default=None,
              help="Minimum distance between plants in metres (default: from count and area).")
@click.option("--scale-jitter", type=float, default=0.15, show_default=True,
              help="Scales uniform in [1-j, 1+j].")
@click.option("--time", "time_", default="12:00", show_default=True,
              help="Local solar time HH:MM.")
@click.option("--date", default="2026-06-21", show_default=True, help="YYYY-MM-DD.")
@click.option("--latitude", type=float, default=48.0, show_default=True, help="Degrees north.")
@click.option("--weather", type=click.Choice(["clear", "hazy", "overcast"]), default="clear",
              show_default=True)
@click.option("--environment", type=click.Path(dir_okay=False), default=None,
              help="HDR lat-long environment (EXR/HDR) for the sky DomeLight instead of the "
                   "analytic daylight model.")
@click.option("--weights", default=None, callback=lambda c, p, v: _weights(v),
              help="Relative frequency of each asset (species), comma list in their order (e.g. 4,2,1,1).")
@click.option("--terrain", default="flat", show_default=True,
              help="Ground: flat, noise (seeded fractal hills) or a grey image (PNG; white = high, "
                   "top row = north).")
@click.option("--relief", type=float, default=None,
              help="Height range of a noise or image terrain in metres (default 6).")
@click.option("--density", default=None,
              help="Where plants grow: noise (seeded clumps and clearings) or a grey image "
                   "(white = dense); default uniform.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary.")
def forest_cmd(assets, out_path, count, area, seed, spacing, scale_jitter, time_, date, latitude,
               weather, environment, weights, terrain, relief, density, as_json):
    """Instance baked plant assets (species, one PointInstancer each, mixed by --weights) over a
    ground, flat or hilly (--terrain), where a --density map lets them grow (Poisson-disk
    spacing, random rotation about up, scale jitter), lit by a UsdLux sun and sky."""
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.export.forest import ForestSettings, make_forest

    settings = ForestSettings(count=count, area=area, seed=seed, min_spacing=spacing,
                              scale_jitter=scale_jitter, time=time_, date=date,
                              latitude=latitude, weather=weather, environment=environment,
                              weights=weights, terrain=terrain, relief=relief, density=density)
    path = make_forest(list(assets), out_path, settings)
    click.echo(f"placed {count} plants on {area[0]:g} x {area[1]:g} m", err=True)
    if as_json:
        click.echo(json.dumps({"path": str(path), "count": count, "assets": list(assets),
                               "area": list(area), "seed": seed, "weights": weights,
                               "terrain": terrain, "density": density}, indent=2))
    else:
        click.echo(str(path))
