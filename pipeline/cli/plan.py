"""``plantbake plan INPUT [--scene PROFILE]``: print the effect plan of a bake."""
from __future__ import annotations

import json

import click

from pipeline.cli.options import force_options, parse_force


@click.command(name="plan")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("--scene", "scene", type=click.Path(dir_okay=False), default=None,
              help="Scene profile (TOML) the asset will be lit and seen in; default profile "
                   "when absent (clear, hazy and overcast, sun, views from 5 m).")
@click.option("--quality", type=click.Choice(["draft", "default", "high"]), default="default",
              show_default=True)
@force_options
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def plan_cmd(input_path, scene, quality, as_json, **force_flags):
    """Print which effects a bake of INPUT simulates, and why."""
    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.cleanup.meshlab import cleanup_plant
    from pipeline.load.dispatch import load_plant
    from pipeline.plan.effects import DEFAULT_PROFILE, format_plan, load_scene_profile, make_plan

    profile = load_scene_profile(scene) if scene else DEFAULT_PROFILE
    plant = cleanup_plant(load_plant(input_path))
    plan = make_plan(plant, profile, quality, parse_force(force_flags))
    if as_json:
        click.echo(json.dumps({"input": input_path, "quality": quality,
                               "scene": profile.to_dict(), "plan": plan.to_dict()}, indent=2))
    else:
        click.echo(f"{input_path}: scene '{profile.name}', quality '{quality}'")
        click.echo(format_plan(plan))
