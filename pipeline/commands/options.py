"""Click options shared by commands that build an effect plan (plan, bake)."""
from __future__ import annotations

import click

from pipeline.errors import SettingsError


def force_options(f):
    """Flags that force an effect of the plan on or off (they override the rules, and say so)."""
    opts = [
        click.option("--shadowing/--no-shadowing", "force_shadowing", default=None,
                     help="Force self-shadowing on/off."),
        click.option("--translucency/--no-translucency", "force_translucency", default=None,
                     help="Force leaf translucency on/off."),
        click.option("--interreflection/--no-interreflection", "force_interreflection",
                     default=None, help="Force interreflection on/off."),
        click.option("--bounces", "force_bounces", type=int, default=None,
                     help="Force the number of interreflection bounces."),
        click.option("--two-sided/--one-sided", "force_two_sided", default=None,
                     help="Force two-sided (front and back) transfer on/off."),
        click.option("--bands", "force_bands", type=int, default=None,
                     help="Force the SH band count (2 = 4 coefficients)."),
        click.option("--samples", "force_samples", type=int, default=None,
                     help="Force Monte Carlo samples per point."),
        click.option("--per-texel/--per-vertex", "force_per_texel", default=None,
                     help="Force per-texel (or per-vertex) transfer."),
        click.option("--sun", "force_sun", type=click.Choice(["shadow_map", "none"]),
                     default=None, help="Force how the sun is handled."),
    ]
    for opt in reversed(opts):
        f = opt(f)
    return f


def parse_force(flags: dict) -> dict:
    """{'force_bands': 4, 'force_sun': None, ...} -> {'bands': 4} (None = not forced)."""
    out = {}
    for key, value in list(flags.items()):
        if key.startswith("force_"):
            flags.pop(key)
            if value is not None:
                out[key[len("force_"):]] = value
    if "bands" in out and not 1 <= out["bands"] <= 8:
        raise SettingsError(f"--bands must be in 1..8, got {out['bands']}")
    return out
