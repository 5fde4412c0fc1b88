"""Click options shared by commands that build an effect plan (plan, bake)."""
from __future__ import annotations

import click

from pipeline.errors import SettingsError
from pipeline.limits import check_int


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
        click.option("--covered-density", "force_covered_density", type=int, default=None, metavar="N",
                     help="Force the transfer points inside each leaf card's covered part per card "
                          "vertex they replace, --samples rays each (the quality preset's: 4 at "
                          "default with 128 samples, 1 at draft and high). README 'What accuracy costs'."),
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
    for key in ("bands", "samples", "bounces", "covered_density"):
        if key in out:
            check_int(key, out[key], f"--{key.replace('_', '-')}")
    return out


# ---------------------------------------------------------------------------------------------
# --material TARGET:key=value[,key=value...]  (bake and render)

# which keys a target may set: roles have their own, a material name may set any of them
MATERIAL_KEYS = {"leaf": ("reflectance", "transmittance"), "bark": ("albedo",)}
_NAMED_KEYS = ("reflectance", "transmittance", "albedo")


def material_option(f):
    """``--material SPEC`` (repeatable): leaf/bark optical overrides for bake and render."""
    return click.option(
        "--material", "material_specs", multiple=True, metavar="SPEC",
        help="Material override TARGET:key=value[,key=value] (repeatable). TARGET is leaf, bark "
             "or a material name; keys reflectance, transmittance (leaf), albedo (bark), each a "
             "number or r/g/b in [0, 1], e.g. leaf:reflectance=0.1,transmittance=0.05/0.12/0.02.")(f)


def _material_value(text: str, spec: str) -> float | list[float]:
    parts = text.split("/")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) not in (1, 3) or not all(0.0 <= v <= 1.0 for v in vals):  # also rejects NaN
        raise SettingsError(f"--material {spec!r}: {text!r} must be a number or r/g/b triple in [0, 1]")
    return vals[0] if len(vals) == 1 else vals


def parse_material_specs(specs) -> dict[str, dict]:
    """('leaf:transmittance=0', 'bark:albedo=0.3/0.2/0.1') -> LoadSettings.material_overrides
    ({'leaf': {'transmittance': 0.0}, 'bark': {'albedo': [0.3, 0.2, 0.1]}}); later specs win."""
    out: dict[str, dict] = {}
    for spec in specs or ():
        target, sep, body = str(spec).partition(":")
        target = target.strip()
        if not sep or not target or not body.strip():
            raise SettingsError(f"--material {spec!r} is not TARGET:key=value[,key=value...]")
        allowed = MATERIAL_KEYS.get(target, _NAMED_KEYS)
        entry = out.setdefault(target, {})
        for item in body.split(","):
            key, eq, value = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise SettingsError(f"--material {spec!r}: {item.strip()!r} is not key=value")
            if key not in allowed:
                raise SettingsError(f"--material {spec!r}: {target} takes {', '.join(allowed)}, not {key!r}")
            entry[key] = _material_value(value.strip(), spec)
    return out


def merge_material_overrides(base: dict | None, extra: dict) -> dict:
    """Per-target merge of two material_overrides mappings; ``extra``'s keys win."""
    out = {k: dict(v) for k, v in (base or {}).items()}
    for target, keys in extra.items():
        out.setdefault(target, {}).update(keys)
    return out
