"""The whole bake of one plant: load -> cleanup -> plan -> transfer -> cluster -> bake -> export,
with per-stage seconds and peak memory, published atomically as ``OUTDIR/<name>/``.

Memory figures: for each stage the peak resident set size (RSS) of this process while the stage
ran, read from ``VmHWM`` in ``/proc/self/status`` after resetting the high-water mark by writing
"5" to ``/proc/self/clear_refs`` before the stage (Linux >= 4.0). Where the reset is not allowed,
the figure is the process peak so far (``ru_maxrss``), which can only over-state a stage; the
manifest says which (``memory_method``). Worker subprocesses, if a stage uses any, are counted
through ``RUSAGE_CHILDREN``. The reset also resets the process's own ``ru_maxrss``, so the
whole bake's peak is the largest stage peak (``peak_rss_mb`` in the manifest). tracemalloc is not used: it slows numpy-heavy code several-fold and
misses memory allocated outside Python's allocator (OpenCL, Embree, OpenImageIO).
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import resource
import secrets
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pxr import Tf

from pipeline import signals
from pipeline.errors import InputError, PlantbakeError, SettingsError, output_error
from pipeline.limits import check_int
from pipeline.settings_file import read_settings_file
from pipeline.plan.effects import FORCEABLE, QUALITY_PRESETS
from pipeline.publish import publish_dir
from pipeline.settings_types import check_types

# an asset name must leave room in a 255-byte file name for "<name>_payload.usdc"
MAX_NAME_BYTES = 200
TMP_NAME_CHARS = 64

STAGES = ("load", "cleanup", "plan", "transfer", "cluster", "bake", "lod", "export", "validate")

# stage name -> (module, settings class); instantiated from the JobSettings dicts at run time
_STAGE_SETTINGS = {
    "load": ("pipeline.load.dispatch", "LoadSettings"),
    "cleanup": ("pipeline.cleanup.meshlab", "CleanupSettings"),
    "transfer": ("pipeline.transfer.stage", "TransferSettings"),
    "cluster": ("pipeline.cluster.stage", "ClusterSettings"),
    "bake": ("pipeline.bake.stage", "BakeSettings"),
    "export": ("pipeline.export.usd_asset", "ExportSettings"),
}

Progress = Callable[[str, str, dict], None]  # (stage, 'start' | 'progress' | 'done', info)


@dataclass
class JobSettings:
    """Everything a bake is run with, as plain JSON (``to_dict`` / ``from_dict``).

    quality: preset name (pipeline.plan.QUALITY_PRESETS); scene: scene profile path or None;
    force: plan overrides ({"bands": 4, "translucency": False}, pipeline.plan.FORCEABLE);
    load/cleanup/transfer/cluster/bake/export: keyword overrides of each stage's settings
    dataclass (unknown keys are an error; ``bake --material`` writes
    ``load.material_overrides``, so leaf/bark optics travel in the JSON and the manifest); name: asset name (default: the input's stem);
    contact_sheet: also write contact_sheet.png: the atlases per mip level (colour, alpha, SH).
    lod_chain: also bake the coarser billboard clouds for far plants (pipeline.bake.lod_chain:
    4x the error bound, and at most 8 cards) from the same transfer, stored as further ``lod``
    variants (the ``lod`` stage; skipped, 0 s, when False).
    """

    quality: str = "default"
    scene: str | None = None
    force: dict[str, Any] = field(default_factory=dict)
    load: dict[str, Any] = field(default_factory=dict)
    cleanup: dict[str, Any] = field(default_factory=dict)
    transfer: dict[str, Any] = field(default_factory=dict)
    cluster: dict[str, Any] = field(default_factory=dict)
    bake: dict[str, Any] = field(default_factory=dict)
    export: dict[str, Any] = field(default_factory=dict)
    name: str | None = None
    contact_sheet: bool = False
    lod_chain: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.quality not in QUALITY_PRESETS:
            raise SettingsError(f"unknown quality '{self.quality}' (use {', '.join(QUALITY_PRESETS)})")
        if self.scene is not None and not isinstance(self.scene, str):
            raise SettingsError(f"scene must be a file path, got {self.scene!r}")
        if self.name is not None and (not isinstance(self.name, str) or not self.name.strip()):
            raise SettingsError(f"name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.contact_sheet, bool):
            raise SettingsError(f"contact_sheet must be true or false, got {self.contact_sheet!r}")
        if not isinstance(self.lod_chain, bool):
            raise SettingsError(f"lod_chain must be true or false, got {self.lod_chain!r}")
        if not isinstance(self.force, dict):
            raise SettingsError(f"force must be a mapping, got {type(self.force).__name__}")
        bad = sorted(set(self.force) - set(FORCEABLE))
        if bad:
            raise SettingsError(f"cannot force {bad} (forceable: {', '.join(FORCEABLE)})")
        _check_plain("force", self.force)
        _check_force_values(self.force)
        for stage in _STAGE_SETTINGS:
            d = getattr(self, stage)
            if not isinstance(d, dict):
                raise SettingsError(f"{stage} settings must be a mapping, got {type(d).__name__}")
            _check_plain(stage, d)
            if d:
                self._check_stage(stage, d)

    def _check_stage(self, stage: str, overrides: dict) -> None:
        """Build the stage's settings from the overrides alone and let it validate itself, so
        absurd parameters fail before any work is done."""
        module, cls_name = _STAGE_SETTINGS[stage]
        cls = getattr(importlib.import_module(module), cls_name)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise SettingsError(f"unknown {stage} settings {unknown} (known: {', '.join(sorted(known))})")
        check_types(stage, cls, overrides)
        try:
            obj = cls(**overrides)
            if hasattr(obj, "validate"):
                obj.validate()
        except SettingsError as exc:
            msg = exc.message
            raise SettingsError(msg if msg.startswith(stage) else f"{stage} settings: {msg}") from None
        except (TypeError, ValueError) as exc:
            raise SettingsError(f"bad {stage} settings: {exc}") from None

    # ---- plain JSON
    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "JobSettings":
        if d is None:
            return cls()
        if isinstance(d, JobSettings):
            return d
        if not isinstance(d, dict):
            raise SettingsError(f"job settings must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise SettingsError(f"unknown job settings {unknown} (known: {', '.join(sorted(names))})")
        return cls(**{k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()})

    @classmethod
    def from_file(cls, path: str | Path) -> "JobSettings":
        """Settings from a JSON or TOML file (``pipeline.settings_file``)."""
        path = Path(path)
        data = read_settings_file(path)
        try:
            return cls.from_dict(data)
        except SettingsError as exc:
            raise SettingsError(exc.message, path) from None

    def stage_settings(self, stage: str, **defaults: Any):
        """The settings dataclass of a stage: ``defaults`` (derived from the plan), then this
        job's overrides. Unknown keys and values the class rejects are SettingsErrors."""

        module, cls_name = _STAGE_SETTINGS[stage]
        cls = getattr(importlib.import_module(module), cls_name)
        overrides = getattr(self, stage)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise SettingsError(f"unknown {stage} settings {unknown} (known: {', '.join(sorted(known))})")
        plan = defaults.pop("plan", None)
        kwargs = {k: v for k, v in defaults.items() if k in known}
        kwargs.update(overrides)
        try:
            if plan is not None and hasattr(cls, "from_plan"):
                obj = cls.from_plan(plan, **kwargs)
            else:
                obj = cls(**kwargs)
            if hasattr(obj, "validate"):
                obj.validate()
            return obj
        except SettingsError:
            raise
        except (TypeError, ValueError) as exc:
            raise SettingsError(f"bad {stage} settings: {exc}") from None


def preset_cluster(settings: JobSettings) -> dict[str, Any]:
    """The quality preset's cloud (error bound, angle bound, bark mode) as cluster-stage keywords,
    less what the job's own cluster settings give: an error bound or a billboard count steers the
    cloud's size itself, so the preset's epsilon then stays out."""
    preset = QUALITY_PRESETS[settings.quality]
    given = set(settings.cluster)
    out: dict[str, Any] = {}
    if not {"epsilon", "billboards"} & given:
        out["epsilon"] = preset.epsilon
    for key in ("max_angle", "bark"):
        if key not in given:
            out[key] = preset[key]
    return out


# the job's bake settings that steer the texel density themselves: the preset's floor then stays out
DENSITY_KEYS = ("texels_per_meter", "texels_per_diameter", "target_texels", "min_texels_per_diameter")


def preset_bake(settings: JobSettings) -> dict[str, Any]:
    """The quality preset's bake-stage keywords: its texel-density floor
    (``BakeSettings.min_texels_per_diameter``) unless the job's own bake settings give any texel
    density, and its lighting and sun table resolutions (``sh_scale``, ``sun_table_scale``) unless
    they give them."""
    preset = QUALITY_PRESETS[settings.quality]
    out: dict[str, Any] = {}
    if preset.min_texels_per_diameter is not None and not set(DENSITY_KEYS) & set(settings.bake):
        out["min_texels_per_diameter"] = preset.min_texels_per_diameter
    for key in ("sh_scale", "sun_table_scale"):
        if key not in settings.bake and preset[key] is not None:
            out[key] = preset[key]
    return out


def _check_plain(where: str, d: dict) -> None:
    """Values must be plain JSON (str, bool, finite numbers, lists, dicts)."""

    def walk(v, key):
        if v is None or isinstance(v, (str, bool)):
            return
        if isinstance(v, (int, float)):
            if not math.isfinite(v):
                raise SettingsError(f"{where}.{key} must be finite, got {v}")
            return
        if isinstance(v, (list, tuple)):
            for x in v:
                walk(x, key)
            return
        if isinstance(v, dict):
            for k, x in v.items():
                if not isinstance(k, str):
                    raise SettingsError(f"{where}.{key}: keys must be strings")
                walk(x, f"{key}.{k}")
            return
        raise SettingsError(f"{where}.{key} is not plain JSON ({type(v).__name__})")

    for k, v in d.items():
        if not isinstance(k, str):
            raise SettingsError(f"{where}: keys must be strings")
        walk(v, k)


def _check_force_values(force: dict) -> None:
    for key in ("bands", "samples", "bounces", "covered_density"):
        if key in force:
            check_int(key, force[key], f"force.{key}")


@dataclass
class StageCost:
    """seconds: wall; peak_rss_mb: the stage's peak; cpu_seconds: this process's CPU time in
    the stage, all its threads (the OpenCL CPU device's included), user + system."""

    seconds: float
    peak_rss_mb: float
    cpu_seconds: float | None = None
    # the bake and lod stages' own timers (raster, mips, sun_table, ...; lod: summed over levels)
    parts: dict[str, float] | None = None


@dataclass
class BakeResult:
    """What a bake produced: the published asset and its cost."""

    name: str
    asset_dir: Path
    usda_path: Path
    manifest: dict[str, Any]
    stages: dict[str, StageCost]
    seconds: float
    warnings: list[str]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "asset_dir": str(self.asset_dir),
                "usda_path": str(self.usda_path), "seconds": self.seconds,
                "stages": {k: dataclasses.asdict(v) for k, v in self.stages.items()},
                "statistics": self.manifest.get("statistics", {}), "warnings": self.warnings}


class _Meter:
    """Per-stage wall seconds and peak RSS (see module docstring)."""

    def __init__(self) -> None:
        self.method = "VmHWM after clear_refs reset"
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
            self._hwm()
        except OSError:
            self.method = "ru_maxrss (process peak so far)"

    @staticmethod
    def _hwm() -> float:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
        raise OSError("no VmHWM")

    def reset(self) -> None:
        if self.method.startswith("VmHWM"):
            try:
                with open("/proc/self/clear_refs", "w") as fh:
                    fh.write("5")
            except OSError:
                self.method = "ru_maxrss (process peak so far)"
        self._children0 = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0

    def peak_mb(self) -> float:
        if self.method.startswith("VmHWM"):
            own = self._hwm()
        else:
            own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
        # a child's peak counts only when a new, higher child peak appeared in this stage
        return own + (children if children > self._children0 else 0.0)


def bake_asset(input_path: str | Path, outdir: str | Path,
               settings: JobSettings | dict | None = None,
               progress: Progress | None = None, input_label: str | None = None) -> BakeResult:
    """Bake one plant file into ``outdir/<name>/`` (replacing an older asset of that name
    atomically). On any error nothing is left behind: the temporary folder is removed.

    ``input_label``: how the asset records its input (assetInfo, manifest.json), e.g. the path
    relative to a library folder; default the file name. With the input's SHA-256 beside it,
    the asset names its source without recording this machine's directory layout.
    Output errors are one-line errors: a full disk is ``PlantbakeError("disk full", transient)``,
    any other OS error on the output a ``PlantbakeError`` naming the path."""
    t_all = time.perf_counter()
    settings = JobSettings.from_dict(settings) if not isinstance(settings, JobSettings) else settings
    input_path = Path(input_path)
    if not input_path.is_file():
        raise InputError("input file not found", input_path)
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError("output path exists and is not a folder", outdir)
    label = input_label or input_path.name

    # the stages load when a bake runs, so importing pipeline.job (JobSettings, for batch
    # submission and the CLI) stays cheap
    from pipeline.bake.contact_sheet import write_contact_sheet
    from pipeline.export.manifest import file_sha256, update_manifest
    from pipeline.export.usd_asset import export_asset
    from pipeline.export.validate import validate_asset
    from pipeline.plan.effects import DEFAULT_PROFILE, load_scene_profile

    profile = load_scene_profile(settings.scene) if settings.scene else DEFAULT_PROFILE
    name = settings.name or input_path.stem
    name = Tf.MakeValidIdentifier(name)
    if len(name.encode()) > MAX_NAME_BYTES:
        raise SettingsError(f"asset name is {len(name.encode())} bytes long; file names allow at most "
                            f"{MAX_NAME_BYTES} (give a shorter --name)", input_path)
    final = outdir / name
    if final.exists() and not final.is_dir():
        raise InputError("exists and is not an asset folder; refusing to replace it", final)

    meter = _Meter()
    costs: dict[str, StageCost] = {}

    def run(stage: str, fn, *args, **kwargs):
        signals.check()  # an interrupt a library swallowed still ends the bake
        if progress:
            progress(stage, "start", {})
        meter.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args, **kwargs)
        costs[stage] = StageCost(round(time.perf_counter() - t0, 4), round(meter.peak_mb(), 1),
                                 round(time.process_time() - c0, 4))
        if progress:
            progress(stage, "done", dataclasses.asdict(costs[stage]))
        return out

    created = not outdir.exists()
    tmp = outdir / f".tmp-{_short(name)}-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        _sweep_stale(outdir, name)
        # the stages load when a bake runs, so importing pipeline.job stays cheap
        from pipeline.bake import lod_chain as lod_mod
        from pipeline.bake import stage as bake_mod
        from pipeline.cleanup import meshlab as cleanup_mod
        from pipeline.cluster import stage as cluster_mod
        from pipeline.load import dispatch as load_mod
        from pipeline.transfer import stage as transfer_mod
        from pipeline.plan.effects import make_plan

        sha = file_sha256(input_path)
        plant = run("load", load_mod.load_plant, input_path, settings.stage_settings("load"))
        plant.source_sha256 = plant.source_sha256 or sha
        plant.source = Path(label)  # recorded in the asset: relative, no machine's layout
        plant = run("cleanup", cleanup_mod.cleanup_plant, plant, settings.stage_settings("cleanup"))
        if plant.n_faces == 0:
            raise InputError("no faces left after cleanup: nothing to bake", input_path)
        plan = run("plan", make_plan, plant, profile, settings.quality, settings.force or None)
        tprogress = (lambda frac, msg: progress("transfer", "progress", {"fraction": frac, "message": msg})) \
            if progress else None
        tsettings = settings.stage_settings("transfer", plan=plan, progress=tprogress)
        transfer = run("transfer", transfer_mod.compute_transfer, plant, tsettings)
        csettings = settings.stage_settings("cluster", **preset_cluster(settings))
        creuse: dict = {}  # the cluster stage's elements, reused by the lod stage's clusterings
        cloud = run("cluster", cluster_mod.cluster_plant, plant, csettings, reuse=creuse)
        bprogress = (lambda done, total: progress("bake", "progress", {"fraction": done / max(total, 1),
                                                                       "message": f"billboard {done}/{total}"})) \
            if progress else None
        # per-texel transfer inside the bake reports as part of the bake stage
        btransfer = dataclasses.replace(tsettings, progress=(
            lambda frac, msg: progress("bake", "progress", {"fraction": frac, "message": f"per-texel transfer: {msg}"}))
            if progress else None) if dataclasses.is_dataclass(tsettings) else tsettings
        bsettings = settings.stage_settings("bake", plan=plan, transfer_settings=btransfer,
                                            **preset_bake(settings))
        breuse: dict = {}  # the sun table's ray backend, built once for every level's bake
        baked = run("bake", bake_mod.bake_textures, plant, transfer, cloud, bsettings, progress=bprogress,
                    reuse=breuse)
        costs["bake"].parts = bake_mod.timer_parts([baked])
        # the coarser clouds for far plants, from the same transfer ([] when not wanted)
        chain = run("lod", lod_mod.bake_lod_chain, plant, transfer, cloud, csettings, bsettings, reuse=creuse,
                    bake_reuse=breuse) \
            if settings.lod_chain else run("lod", list)
        costs["lod"].parts = bake_mod.timer_parts([level[2] for level in chain]) if chain else None
        creuse.clear()
        breuse.clear()
        warnings = list(map(str, plant.warnings))
        for art in (transfer, cloud, baked):
            warnings += [str(w) for w in (getattr(art, "stats", {}) or {}).get("warnings", [])]
        extra = {
            "input": {"path": label, "sha256": sha,
                      "bytes": input_path.stat().st_size},
            "settings": settings.to_dict(),
            "scene_profile": profile.to_dict(),
            "memory_method": meter.method,
            "warnings": warnings,
        }
        esettings = settings.stage_settings("export", name=name, manifest_extra=extra)
        if esettings.name is None:
            esettings.name = name
        esettings.manifest_extra = {**extra, **(esettings.manifest_extra or {})}
        usda = run("export", export_asset, plant, transfer, cloud, baked, plan, esettings, tmp,
                   lod_chain=chain)
        problems = run("validate", validate_asset, usda)
        warnings += [f"validation: {p}" for p in problems]
        stages = {k: dataclasses.asdict(v) for k, v in costs.items()}
        total = round(time.perf_counter() - t_all, 3)
        if settings.contact_sheet:
            # the atlas per mip level: colour, alpha, SH bands (a render comparison of the two
            # levels of detail is `plantbake compare`'s picture: pipeline never imports renderer)
            write_contact_sheet(baked, tmp / "contact_sheet.png")
        manifest = update_manifest(tmp, stages=stages, seconds_total=total,
                                   peak_rss_mb=max(c.peak_rss_mb for c in costs.values()),
                                   validation=problems, warnings=warnings)
        signals.check()
        publish_dir(tmp, final)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if created:  # a folder this bake made and left empty goes too
            try:
                outdir.rmdir()
            except OSError:
                pass
        if isinstance(exc, OSError):
            exc = output_error(exc, outdir)
        if isinstance(exc, PlantbakeError) and exc.path and exc.path.startswith(str(tmp)):
            # a file of the removed temporary folder: name the output folder instead
            raise PlantbakeError(exc.message, outdir, transient=exc.transient) from None
        if isinstance(exc, (PlantbakeError, KeyboardInterrupt, SystemExit)):
            raise exc
        if isinstance(exc, MemoryError):
            raise PlantbakeError("out of memory during the bake", input_path, transient=True) from exc
        raise
    return BakeResult(name=name, asset_dir=final, usda_path=final / usda.name, manifest=manifest,
                      stages=costs, seconds=total, warnings=manifest.get("warnings", []))


def _short(name: str) -> str:
    """The part of an asset name used in temporary folder names (which add about 30 bytes)."""
    return name[:TMP_NAME_CHARS]


def _sweep_stale(outdir: Path, name: str) -> None:
    """Remove temporary folders of this asset left by bakes that were killed (their process
    id, part of the folder name, no longer runs)."""
    prefix = f".tmp-{_short(name)}-"
    for p in outdir.glob(f"{prefix}*-*"):
        try:
            pid = int(p.name[len(prefix):].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
        except (ValueError, PermissionError):
            pass
