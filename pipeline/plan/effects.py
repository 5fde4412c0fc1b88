"""The effect plan: what a bake simulates for a plant and a target scene, each choice with a reason.

"Simulate only the effects a scene calls for": the plan is derived from the plant's materials, a
scene profile (the lighting and viewing distances the asset will see) and a quality preset. Flags
can force any entry; a forced entry says so. The transfer kernels are then compiled with only the
planned effects (OpenCL build options), and the renderer skips passes the scene does not need.

Scene profile (TOML)::

    [lighting]
    times = ["06:00", "20:00"]         # time-of-day range the asset is seen in
    weather = ["clear", "hazy", "overcast"]
    sun = true                         # false: the scene never has direct sun
    [viewing]
    min_distance = 5.0                 # metres, closest the camera gets to a plant
    max_distance = 500.0
"""
from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError, SettingsError
from pipeline.limits import check_int
from pipeline.model import EffectPlan, Plant

WEATHERS = ("clear", "hazy", "overcast")

# Quality presets, chosen from the accuracy/time Pareto fronts (docs/accuracy/, README "What
# accuracy costs"): the defaults a plan starts from before plant and scene rules. ``epsilon``,
# ``max_angle`` and ``bark`` are what the bake job gives the cluster stage (the error bound, the
# angle bound and where the bark goes) unless its settings steer the cloud themselves.
@dataclass(frozen=True)
class QualityPreset(Mapping):
    """One quality preset: rays per point, SH bands, interreflection bounces, per-texel transfer,
    the billboard error bound (fraction of the bounding-box diagonal), the cloud's angle bound
    (degrees), its bark mode (``ClusterSettings.bark``), the covered transfer points per leaf
    vertex (``TransferSettings.covered_density``: ``samples`` rays each) and the floor of the
    billboards' texel density (``BakeSettings.min_texels_per_diameter``, texels across the plant's
    diameter; None: 2**20 texels whatever the cloud) and the lighting textures' resolution against
    the colour's (``BakeSettings.sh_scale``: 1, 2 or 4), and the sun table's texel in colour texels
    (``BakeSettings.sun_table_scale``; None: the stage's rule). Read-only; also a mapping of those eleven
    fields (``dict(preset)``, ``preset["samples"]``) for JSON reports."""

    samples: int
    bands: int
    bounces: int
    per_texel: bool
    epsilon: float
    max_angle: float = 45.0
    bark: str = "auto"
    covered_density: int = 1
    min_texels_per_diameter: float | None = None
    sh_scale: int = 2
    sun_table_scale: int | None = None

    def __getitem__(self, key: str):
        if key not in self._fields():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self):
        return iter(self._fields())

    def __len__(self) -> int:
        return len(self._fields())

    @staticmethod
    def _fields() -> tuple[str, ...]:
        return ("samples", "bands", "bounces", "per_texel", "epsilon", "max_angle", "bark",
                "covered_density", "min_texels_per_diameter", "sh_scale",
                "sun_table_scale")


# default: 512 samples (was 1024). Against the path tracer the nine reference plants' 72 figures
# (coverage, luminance, FLIP 1x and 4x, both LoDs) moved by <= 0.0015 between the two, while the
# willow's bake took 80.6 s instead of 112 s (transfer 43 s instead of 69 s); the transfer's
# own Monte Carlo noise grows by sqrt(2) (aspen, seed against seed, DC 1.8 % -> 2.9 % RMS).
# docs/accuracy/ground-truth.md, "Default samples: 512".
# default and high: angle bound 30 degrees and all bark a decimated mesh. Against the path tracer
# (9 plants, 8 views, daylight 09:30) the billboards' luminance is within 1 +- 0.03 on 7 of 9
# plants instead of 4 of 9 (45 degrees flattens cards up to 45 degrees off their plane for the
# sun; billboarded twigs cover and shade unlike the twigs), FLIP lower on 8 of 9, for up to ~2x
# the billboards and 2,000 bark triangles at the main cloud's distances (coarse level 500, far
# level none). docs/accuracy/ground-truth.md, "The default cloud, the cut-out colour at a
# distance, and the transfer as seen", part 1.
# draft keeps the cheapest cloud (45 degrees, thin twigs on the cards).
# default: 4 covered points per leaf vertex at 128 samples each (was 1 x 512: the same rays per
# vertex). Needle cards hold bright tips and dark axes that one point per card corner cannot
# follow: at the cameras' first hits the pine's interpolated transfer was 0.875 of the per-point
# transfer, 0.978 with 4 points; its sky light against the path tracer 0.923 -> 1.000, the other
# plants within 1.2 %, the willow's bake 72.7 s against 74.3 s. docs/accuracy/ground-truth.md,
# "More points per card, the same rays" and "The default: four points a vertex".
# default: error bound 0.015 (was 0.02), and the billboards' texels floored at TEXEL_FLOOR across
# the plant's diameter. Against the path tracer (9 plants, 8 views, daylight 09:30) the
# billboards' luminance is within 1 +- 0.03 on 7 of 9 plants instead of 6 (mean |1 - L| 0.028 ->
# 0.021), FLIP lower on 9 of 9 at full resolution and on 8 of 9 at 4x distance (<= 0.12 at 4x on 4
# plants instead of 1): the flattening is most of what the billboards' FLIP is. 0.01 gains more
# (luminance mean 0.017, FLIP 4x <= 0.12 on 5) but the generated grass's billboards then keep
# 0.957 of its coverage at 384^2, under the 0.97 bound; 0.015 keeps every plant >= 0.97. 2**20
# texels over a finer cloud's cards starved the willow's strands (at 0.01: FLIP 0.38 -> 0.45,
# coverage 0.93); the floor is the willow's density at 0.02 (188 texels a diameter), so that a
# finer cloud keeps it. docs/accuracy/ground-truth.md, "The error bound is the billboards' FLIP".
# high: error bound 0.01 (the FLIP and luminance gains above, the grass's coverage 0.957 at 384^2).
# default and high: the floor raised to 352 texels a diameter (was 192), about one texel per pixel
# across a plant framed in 384^2 (the grid's cameras put its diameter across ~366 px), and the
# default's lighting textures (SH, sun, bounce) at a quarter of the colour's resolution, so they keep
# their earlier texel size. Against the path tracer the four plants with the fewest texels (the
# willow 192, the bush 215, the oak 218, the pine 276 a diameter) drew leaf edges magnified up to
# 2x and their relief was left out (slab under 8 texels): the willow's billboards' FLIP 0.444 -> 0.316 at 1x; the aspen, whose budget gives it 524
# texels a diameter anyway, is unchanged to the third digit with its lighting at a quarter. The
# willow's asset 155 -> 179 MB (limit 1.5x 132.4), its bake 1.08x the previous default's (61 s),
# the sun table included (pipeline.bake.sun_table.crowded). docs/accuracy/ground-truth.md,
# "One texel a pixel".
# default: the sun table's texel 8 x 8 colour texels (BakeSettings.sun_table_scale; the stage's rule
# gave 16 x 16 at sh_scale 4). A table texel averages the plant's own sun shadow over the leaves it
# spans; at 16 x 16 (~22 across the diameter) the crowded plants' shaded leaves came out 15-45 %
# too light. Against the path tracer the oak's billboards' FLIP 0.326 / 0.169 -> 0.305 / 0.153, the
# pine's 0.306 / 0.162 -> 0.288 / 0.146, the bush's 0.321 -> 0.312, luminance within 3 % on 9 of 9;
# the willow's asset 179 -> 187 MB (4 x 4 gains 0.014 more on the oak, but the willow 1.65x the base).
# docs/accuracy/ground-truth.md, "The sun table at a leaf's size".
TEXEL_FLOOR = 352.0
QUALITY_PRESETS: dict[str, QualityPreset] = {
    "draft": QualityPreset(samples=256, bands=2, bounces=1, per_texel=False, epsilon=0.04),
    "default": QualityPreset(samples=128, bands=3, bounces=1, per_texel=False, epsilon=0.015,
                             max_angle=30.0, bark="mesh", covered_density=4,
                             min_texels_per_diameter=TEXEL_FLOOR, sh_scale=4,
                             sun_table_scale=8),
    "high": QualityPreset(samples=4096, bands=5, bounces=2, per_texel=True, epsilon=0.01,
                          max_angle=30.0, bark="mesh", min_texels_per_diameter=TEXEL_FLOOR),
}

FORCEABLE = ("shadowing", "translucency", "interreflection", "bounces", "two_sided", "bands",
             "samples", "per_texel", "sun", "covered_density")


@dataclass
class SceneProfile:
    """Lighting and viewing the baked assets will see. Times are 'HH:MM' local solar time."""

    name: str = "default"
    times: tuple[str, str] = ("06:00", "20:00")
    weather: tuple[str, ...] = WEATHERS
    sun: bool = True
    min_distance: float = 5.0
    max_distance: float = 500.0
    source: str | None = None

    @property
    def has_sun(self) -> bool:
        """Direct sun is possible: the profile allows it and not every weather is overcast."""
        return self.sun and any(w != "overcast" for w in self.weather)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "times": list(self.times), "weather": list(self.weather),
                "sun": self.sun, "min_distance": self.min_distance,
                "max_distance": self.max_distance, "source": self.source}


DEFAULT_PROFILE = SceneProfile()


def load_scene_profile(path: str | Path) -> SceneProfile:
    """Read a scene profile TOML file (format in the module docstring)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("scene profile not found", path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not a valid TOML scene profile ({exc})", path) from None
    lighting = data.get("lighting", {})
    viewing = data.get("viewing", {})
    weather = tuple(lighting.get("weather", WEATHERS))
    bad = [w for w in weather if w not in WEATHERS]
    if bad or not weather:
        raise InputError(f"unknown weather {bad or '[]'} (use {', '.join(WEATHERS)})", path)
    times = tuple(lighting.get("times", DEFAULT_PROFILE.times))
    if len(times) != 2 or not all(_valid_time(t) for t in times):
        raise InputError(f"lighting.times must be two 'HH:MM' strings, got {list(times)}", path)
    try:
        min_d = float(viewing.get("min_distance", DEFAULT_PROFILE.min_distance))
        max_d = float(viewing.get("max_distance", DEFAULT_PROFILE.max_distance))
    except (TypeError, ValueError):
        raise InputError("viewing distances must be numbers", path) from None
    if not (np.isfinite(min_d) and np.isfinite(max_d) and 0 < min_d <= max_d):
        raise InputError(f"viewing distances must satisfy 0 < min <= max, got {min_d}, {max_d}",
                         path)
    return SceneProfile(name=str(data.get("name", path.stem)), times=times, weather=weather,
                        sun=bool(lighting.get("sun", True)), min_distance=min_d,
                        max_distance=max_d, source=str(path))


def _valid_time(t: Any) -> bool:
    try:
        hh, mm = str(t).split(":")
        return 0 <= int(hh) <= 24 and 0 <= int(mm) < 60
    except ValueError:
        return False


def make_plan(plant: Plant, profile: SceneProfile | None = None, quality: str = "default",
              force: dict[str, Any] | None = None) -> EffectPlan:
    """Derive the effect plan of a bake. ``force`` maps FORCEABLE names to values that override
    the rules (e.g. {"translucency": False, "bands": 4}); each override is recorded."""
    if quality not in QUALITY_PRESETS:
        raise SettingsError(f"unknown quality '{quality}' (use {', '.join(QUALITY_PRESETS)})")
    profile = profile or DEFAULT_PROFILE
    preset = QUALITY_PRESETS[quality]
    reasons: dict[str, str] = {}
    plan = EffectPlan(samples=preset["samples"], covered_density=preset["covered_density"])
    reasons["samples"] = f"{preset['samples']} samples per point: quality '{quality}'"
    reasons["covered_density"] = (
        f"{plan.covered_density} covered points per leaf vertex ({plan.covered_density * plan.samples} "
        f"rays a vertex): quality '{quality}'" if plan.covered_density > 1
        else f"1 covered point per leaf vertex: quality '{quality}'")

    plan.shadowing = True
    reasons["shadowing"] = "shadowing on: the plant shadows itself under any sky"

    leaf_mats = [m for m in plant.materials if m.role == "leaf"]
    translucent = [m.name for m in plant.materials if m.translucent]
    used = set(np.unique(plant.face_material).tolist()) if plant.n_faces else set()
    translucent_used = [m.name for i, m in enumerate(plant.materials) if m.translucent and i in used]
    plan.translucency = bool(translucent_used)
    reasons["translucency"] = (
        f"translucency on: {', '.join(translucent_used)} "
        f"transmit{'s' if len(translucent_used) == 1 else ''} light" if plan.translucency
        else "translucency off: no material transmits light")

    two_sided = bool(np.any(plant.double_sided)) or any(m.double_sided for m in leaf_mats)
    plan.two_sided = two_sided or plan.translucency
    reasons["two_sided"] = (
        "two-sided transfer: leaves are seen and lit from both sides" if plan.two_sided
        else "one-sided transfer: no double-sided or translucent faces")

    bands = int(preset["bands"])
    if plan.translucency and bands < 3:
        bands = 3
        reasons["bands"] = ("3 bands: translucent leaves need band 2 (a leaf that transmits "
                            "about as much as it reflects has no odd bands)")
    else:
        reasons["bands"] = f"{bands} bands: quality '{quality}'"
    plan.bands = bands

    bounces = int(preset["bounces"])
    plan.bounces = bounces
    plan.interreflection = bounces > 0
    reasons["interreflection"] = (
        f"interreflection on, {bounces} bounce(s): leaf single-scattering albedo ~0.25-0.3 "
        f"in green (quality '{quality}')" if bounces
        else f"interreflection off: quality '{quality}'")

    # Per-texel transfer costs `samples` rays per texel (millions of rays): the preset decides
    # (quality 'high'); close views in the profile only recommend it, since at default quality
    # it would multiply the bake time several times over.
    size = plant.bounding_sphere_diameter() if plant.n_faces else 1.0
    close = profile.min_distance < 0.5 * size
    plan.per_texel = bool(preset["per_texel"])
    if plan.per_texel:
        reasons["per_texel"] = f"per-texel transfer: quality '{quality}'"
    elif close:
        reasons["per_texel"] = (f"per-vertex transfer (quality '{quality}'); the scene views "
                                f"plants from {profile.min_distance:g} m, closer than half their "
                                f"size ({size:.2f} m): --per-texel or --quality high would "
                                f"sharpen close-ups")
    else:
        reasons["per_texel"] = "per-vertex transfer interpolated over faces (the paper's way)"

    plan.sun = "shadow_map" if profile.has_sun else "none"
    reasons["sun"] = (
        "sun term with shadow map: the scene has direct sun" if profile.has_sun
        else ("no sun term: scene profile is overcast only" if profile.sun
              else "no sun term: scene profile has no sun"))

    for key, value in (force or {}).items():
        _apply_force(plan, reasons, key, value)
    plan.reasons = reasons
    return plan


def _apply_force(plan: EffectPlan, reasons: dict[str, str], key: str, value: Any) -> None:
    if key not in FORCEABLE:
        raise SettingsError(f"cannot force '{key}' (forceable: {', '.join(FORCEABLE)})")
    if key in ("bands", "samples", "bounces", "covered_density"):
        try:
            value = int(value)
        except (TypeError, ValueError):
            raise SettingsError(f"{key} must be an integer, got {value!r}") from None
        value = check_int(key, value)  # the limits of pipeline/limits.py, as the flags and stages use
    elif key == "sun":
        if value not in ("shadow_map", "none", True, False):
            raise SettingsError(f"sun must be shadow_map or none, got {value!r}")
        value = "shadow_map" if value in ("shadow_map", True) else "none"
    else:
        value = bool(value)
    setattr(plan, key, value)
    if key == "interreflection":
        plan.bounces = max(plan.bounces, 1) if value else 0
    if key == "bounces":
        plan.interreflection = value > 0
    if key == "translucency" and value:
        plan.two_sided = True
    # bounces are reported under interreflection: one line per decision
    shown = "interreflection" if key == "bounces" else key
    reasons[shown] = f"{key} = {value}: forced by flag (overrides the plan)"
    plan.forced.append(shown)


def format_plan(plan: EffectPlan) -> str:
    """Human-readable plan, one line per decision."""
    lines = [f"effects: {', '.join(plan.effects()) or 'none'}"]
    order = ("shadowing", "translucency", "interreflection", "two_sided", "bands", "samples",
             "covered_density", "per_texel", "sun")
    for key in order:
        if key in plan.reasons:
            mark = " (forced)" if key in plan.forced else ""
            lines.append(f"  {key:16s} {plan.reasons[key]}{mark}")
    return "\n".join(lines)
