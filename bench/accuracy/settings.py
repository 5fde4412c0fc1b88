"""The sweep: knobs, their values, the baseline ``Setting`` and the presets as settings."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any


from pipeline.errors import SettingsError
from pipeline.plan.effects import QUALITY_PRESETS, make_plan


KNOBS = ("samples", "bands", "epsilon", "texels", "per_texel", "bounces", "two_sided", "sun_table", "presets")

# Values swept per knob (the baseline's own value is always included).
SWEEP_FULL: dict[str, list] = {
    "samples": [64, 256, 1024, 4096, 16384],
    "bands": [2, 3, 4, 5],
    "epsilon": [0.005, 0.01, 0.02, 0.04, 0.08],
    "texels": [1 << 15, 1 << 17, 1 << 19, 1 << 21],
    "per_texel": [False, True],
    "bounces": [0, 1, 2, 3],
    "two_sided": [True, False],
    "sun_table": ["never", "auto"],
}
SWEEP_QUICK: dict[str, list] = {
    "samples": [64, 256, 1024],
    "bands": [2, 3, 4],
    "epsilon": [0.01, 0.02, 0.04],
    "texels": [1 << 13, 1 << 17],
    "per_texel": [False, True],
    "bounces": [0, 1, 2],
    "two_sided": [True, False],
    "sun_table": ["never", "auto"],
}
TEXELS_BASE = {"full": 1 << 18, "quick": 1 << 15}
REFERENCE = {"full": 32768, "quick": 4096}
REFERENCE_BANDS = 6
REFERENCE_BOUNCES = 3
LIGHTINGS = (("07:00 clear", "07:00", "clear"), ("12:00 clear", "12:00", "clear"),
             ("15:00 overcast", "15:00", "overcast"))
VIEW_AZIMUTHS = (0.0, 90.0, 180.0, 270.0)
VIEW_ELEVATION = 20.0
SURFACE_POINTS = 1500


@dataclass(frozen=True)
class Setting:
    """One point of the sweep. texels = target billboard texels of the bake (BakeSettings)."""

    samples: int
    bands: int
    bounces: int
    two_sided: bool
    epsilon: float
    texels: int
    per_texel: bool
    max_angle: float = QUALITY_PRESETS["default"].max_angle  # the cloud's angle bound (degrees)
    bark: str = QUALITY_PRESETS["default"].bark              # ClusterSettings.bark
    covered_density: int = QUALITY_PRESETS["default"].covered_density  # covered points per leaf vertex
    sun_table: str = "auto"  # BakeSettings.sun_table: "auto" | "always" | "never"
    # the preset's texel floor (BakeSettings.min_texels_per_diameter; None: texels alone, as with
    # --texels, which replaces it), lighting resolution (BakeSettings.sh_scale) and sun table
    # resolution (BakeSettings.sun_table_scale; None: the stage's rule)
    floor: float | None = QUALITY_PRESETS["default"].min_texels_per_diameter
    sh_scale: int = QUALITY_PRESETS["default"].sh_scale
    sun_table_scale: int | None = QUALITY_PRESETS["default"].sun_table_scale

    def transfer_key(self) -> tuple:
        return (self.samples, self.bands, self.bounces, self.two_sided, self.covered_density)

    def key(self) -> tuple:
        return dataclasses.astuple(self)

    def force(self) -> dict:
        return {"samples": self.samples, "bands": self.bands, "bounces": self.bounces,
                "two_sided": self.two_sided, "per_texel": self.per_texel,
                "covered_density": self.covered_density}

    def label(self) -> str:
        return (f"s{self.samples} b{self.bands} r{self.bounces} {'2s' if self.two_sided else '1s'} "
                f"e{self.epsilon:g} t{self.texels} {'texel' if self.per_texel else 'vertex'}"
                f" a{self.max_angle:g} {self.bark}" + (f" d{self.covered_density}" if self.covered_density > 1 else "")
                + (f" sun-table:{self.sun_table}" if self.sun_table != "auto" else "")
                + (f" floor{self.floor:g}" if self.floor else "") + f" sh/{self.sh_scale}"
                + (f" table/{self.sun_table_scale}" if self.sun_table_scale else ""))


def _knob_value(s: Setting, knob: str):
    return {"samples": s.samples, "bands": s.bands, "epsilon": s.epsilon, "texels": s.texels,
            "per_texel": s.per_texel, "bounces": s.bounces, "two_sided": s.two_sided,
            "sun_table": s.sun_table}[knob]


def sweep(baseline: Setting, mode: str, knobs: list[str], presets: dict[str, Setting]) -> list[tuple[str, Any, Setting]]:
    """(knob, value, setting) for each knob, the others at the baseline."""
    table = SWEEP_QUICK if mode == "quick" else SWEEP_FULL
    out = []
    for knob in knobs:
        if knob == "presets":
            out += [("presets", name, s) for name, s in presets.items()]
            continue
        values = list(table[knob])
        base_v = _knob_value(baseline, knob)
        if base_v not in values:
            values.append(base_v)
        if all(isinstance(v, (int, float)) for v in values):  # numbers and flags in order; names as listed
            values = sorted(values, key=lambda v: (float(v), str(v)))
        for v in values:
            # a texel count replaces the floor, as --texels does in the bake job (the baseline's own
            # count keeps it, so that its row is the baseline's)
            extra = {"floor": None} if knob == "texels" and v != base_v else {}
            out.append((knob, v, dataclasses.replace(baseline, **{knob: v}, **extra)))
    return out


# ----------------------------------------------------------------------------------------------
# measurement helpers




def preset_settings(plant, baseline: Setting) -> dict[str, Setting]:
    """The quality presets of pipeline.plan.effects as sweep settings (the plan's rules applied: e.g.
    translucent leaves get >= 3 bands; per_texel, the error bound, the texel floor and the lighting
    resolution as the preset says; the texel budget is the baseline's)."""

    out = {}
    for name, preset in QUALITY_PRESETS.items():
        p = make_plan(plant, None, name, {"per_texel": bool(preset["per_texel"])})
        out[name] = Setting(int(p.samples), int(p.bands), int(p.bounces) if p.interreflection else 0,
                            bool(p.two_sided), float(preset["epsilon"]), baseline.texels, bool(p.per_texel),
                            float(preset["max_angle"]), str(preset["bark"]), int(p.covered_density),
                            floor=preset["min_texels_per_diameter"], sh_scale=int(preset["sh_scale"]),
                            sun_table_scale=preset["sun_table_scale"])
    return out




def parse_base(items) -> dict:
    """['bounces=3', 'per_texel=true'] -> {'bounces': 3, 'per_texel': True} (Setting fields)."""
    types = {f.name: f.type for f in dataclasses.fields(Setting)}
    out = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise SettingsError(f"--base {item!r}: use KNOB=VALUE with KNOB one of {', '.join(types)}")
        try:
            if types[key] in (bool, "bool"):
                if raw.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError(raw)
                out[key] = raw.strip().lower() in ("true", "1")
            elif types[key] in (float, "float"):
                out[key] = float(raw)
            elif key == "floor":  # a number, or none
                out[key] = None if raw.strip().lower() == "none" else float(raw)
            elif types[key] in (str, "str"):
                out[key] = raw.strip()
                if key == "sun_table" and out[key] not in ("auto", "always", "never"):
                    raise ValueError(raw)
            else:
                out[key] = int(raw)
        except ValueError:
            raise SettingsError(f"--base {item!r}: bad value for {key}") from None
    return out


def _parse_knobs(spec: str | None) -> list[str] | None:
    if not spec:
        return None
    out = [k.strip() for k in spec.split(",") if k.strip()]
    bad = [k for k in out if k not in KNOBS]
    if bad:
        raise SettingsError(f"unknown knob(s) {', '.join(bad)} (use {', '.join(KNOBS)})")
    return out
