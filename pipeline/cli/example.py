"""``plantbake example KIND -o FILE [--seed S] [--size N]``: write a procedural example plant."""
from __future__ import annotations

import click

from pipeline.examples.generate import DEFAULT_SIZE, KINDS


@click.command(name="example")
@click.argument("kind", type=click.Choice(KINDS))
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
              help="Output file: .obj (writes .mtl and .png beside it) or .glb.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (deterministic).")
@click.option("--size", type=int, default=None,
              help="Target triangle count, 100 .. 5,000,000 (default: "
                   + ", ".join(f"{k} {v}" for k, v in DEFAULT_SIZE.items()) + ").")
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def example(kind, output, seed, size, as_json):
    """Write a procedural KIND plant (broadleaf, conifer, shrub, grass) made by plantbake.

    The same seed and size always give the same plant. Leaves are alpha-cut cards with a
    texture drawn by the generator (real alpha mask); Y up, metres, origin at the base."""
    import json
    import time

    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.errors import SettingsError
    from pipeline.examples.generate import generate_plant, write_plant

    t = time.perf_counter()
    try:
        plant = generate_plant(kind, seed, size)
    except SettingsError as exc:  # name the file that was not written
        raise SettingsError(exc.message, exc.path or output) from None
    path = write_plant(plant, output)
    info = {
        "path": str(path), "kind": kind, "seed": seed, "triangles": plant.n_faces,
        "vertices": plant.n_vertices,
        "height_m": round(float(plant.bounds()[1, 1] - plant.bounds()[0, 1]), 3),
        "seconds": round(time.perf_counter() - t, 3),
    }
    if as_json:
        click.echo(json.dumps(info, indent=2))
    else:
        click.echo(f"{path}: {kind} seed {seed}, {plant.n_faces} triangles, "
                   f"{info['height_m']} m tall ({info['seconds']} s)")
