"""Load stage: a plant file (OBJ+MTL, glTF/GLB, PLY, USD) -> one raw ``Plant``.

Entry point ``load_plant(path, settings) -> Plant``. The per-format readers live in
``pipeline.load.obj``, ``.gltf``, ``.ply`` and ``.usd``; each returns a ``RawMesh``
(``pipeline.load.raw``, with the helpers the readers share) in the
file's own frame, and this module validates it, normalises it to Y up and metres, decides the
leaf/bark role of every material and applies the user's material overrides.

Role rule (documented default): a material is a *leaf* when it is alpha-tested (alpha mode MASK
or BLEND with a texture, or a texture with real transparency) or when its name contains one of
``LoadSettings.leaf_name_patterns`` (leaf, leav, needle, foliage, ...); otherwise *bark*. Leaves
get ``DEFAULT_LEAF_REFLECTANCE`` / ``DEFAULT_LEAF_TRANSMITTANCE``, bark gets
``DEFAULT_BARK_ALBEDO`` and transmittance 0. ``LoadSettings.material_overrides`` changes any of
this per role (keys "leaf", "bark") or per material name.

Safety: a texture, buffer or material library whose path resolves outside the input file's
folder tree is refused (``InputError``); nothing outside is ever opened.
"""
from __future__ import annotations

import hashlib
import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import InputError, SettingsError
from pipeline.load.raw import RawMesh, has_real_transparency
from pipeline.model import (
    DEFAULT_BARK_ALBEDO,
    DEFAULT_LEAF_REFLECTANCE,
    DEFAULT_LEAF_TRANSMITTANCE,
    Material,
    Plant,
)

# largest |coordinate| accepted after unit conversion, metres (far beyond any plant or its offset
# from the origin; squares and cross products of larger values overflow float64 / float32)
MAX_COORDINATE_M = 1e9
SUPPORTED_SUFFIXES = (".obj", ".gltf", ".glb", ".ply", ".usd", ".usda", ".usdc", ".usdz")
# suffix -> (reader module, function); .glb reads as .gltf, .usda/.usdc/.usdz as .usd
READERS = {".obj": ("pipeline.load.obj", "read_obj"), ".gltf": ("pipeline.load.gltf", "read_gltf"),
           ".ply": ("pipeline.load.ply", "read_ply"), ".usd": ("pipeline.load.usd", "read_usd")}
# A texture has "real transparency" when at least this fraction of its texels is below 50 % alpha.
_OVERRIDE_KEYS = {
    "role", "reflectance", "transmittance", "albedo", "alpha_mode", "alpha_cutoff",
    "double_sided", "base_color",
}


@dataclass
class LoadSettings:
    """How to read a plant file.

    up_axis / meters_per_unit: override what the file says (None = trust the file; OBJ and PLY
        carry no metadata and are taken as Y up, metres).
    material_overrides: {"leaf": {...}, "bark": {...}, "<material name>": {...}} with keys
        role, reflectance, transmittance, albedo (bark reflectance), alpha_mode, alpha_cutoff,
        double_sided, base_color. Role-wide entries apply first, per-name entries win.
    leaf_name_patterns: lower-case substrings of a material name that make it a leaf.
    leaves_double_sided: leaf materials of formats that cannot say (OBJ, PLY) are two-sided.
    """

    up_axis: str | None = None
    meters_per_unit: float | None = None
    material_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    leaf_name_patterns: tuple[str, ...] = ("leaf", "leav", "needle", "foliage", "frond", "blade", "petal", "flower")
    leaves_double_sided: bool = True

    def __post_init__(self) -> None:
        if self.up_axis is not None and self.up_axis.upper() not in ("Y", "Z"):
            raise SettingsError(f"up_axis must be 'Y' or 'Z', not {self.up_axis!r}")
        if self.meters_per_unit is not None and not (
            np.isfinite(self.meters_per_unit) and self.meters_per_unit > 0
        ):
            raise SettingsError(f"meters_per_unit must be a positive number, not {self.meters_per_unit!r}")
        for key, ov in self.material_overrides.items():
            if not isinstance(ov, dict):
                raise SettingsError(f"material override {key!r} must be a mapping, not {ov!r}")
            unknown = set(ov) - _OVERRIDE_KEYS
            if unknown:
                raise SettingsError(
                    f"material override {key!r}: unknown keys {sorted(unknown)} (allowed: {sorted(_OVERRIDE_KEYS)})"
                )
            # every value checked now, before any stage runs (not when a material meets it)
            _apply_override(Material(name=str(key), base_color=np.ones(4, np.float32)), ov)


# ---------------------------------------------------------------------------------------------
# entry point


def load_plant(path: str | Path, settings: LoadSettings | None = None) -> Plant:
    """Read a plant file into a raw ``Plant`` (Y up, metres, per-corner UVs, roles decided)."""
    settings = settings or LoadSettings()
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", path)
    if not path.is_file():
        raise InputError("not a file", path)
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise InputError(
            f"unsupported format {suffix or '(no suffix)'!r} (supported: {' '.join(SUPPORTED_SUFFIXES)})",
            path,
        )
    data = path.read_bytes()
    if len(data) == 0:
        raise InputError("empty file", path)

    # Readers are imported on first use: each pulls in a heavy library (trimesh, pxr) that the
    # other formats do not need.
    module, func = READERS[".gltf" if suffix == ".glb" else suffix if suffix in READERS else ".usd"]
    reader = getattr(importlib.import_module(module), func)
    try:
        raw = reader(path, data)
    except InputError:
        raise
    except MemoryError:
        raise InputError("file too large to load", path, transient=True) from None
    except Exception as exc:  # a library choking on corrupt data: still one clear line
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"corrupt or unreadable {suffix[1:].upper()} file ({msg[:200]})", path) from None

    plant = _finish(raw, path, settings)
    plant.source_sha256 = hashlib.sha256(data).hexdigest()
    return plant


def _finish(raw: RawMesh, path: Path, settings: LoadSettings) -> Plant:
    positions = np.asarray(raw.positions, np.float64).reshape(-1, 3)
    faces = np.asarray(raw.faces, np.int64).reshape(-1, 3)
    if len(faces) == 0 or len(positions) == 0:
        raise InputError("empty mesh: no triangles", path)
    if faces.min() < 0 or faces.max() >= len(positions):
        raise InputError("face index out of range (truncated or corrupt file?)", path)
    used = np.zeros(len(positions), bool)
    used[faces.ravel()] = True
    if not np.all(np.isfinite(positions[used])):
        bad = int(np.count_nonzero(~np.isfinite(positions[used]).all(axis=1)))
        raise InputError(f"{bad} vertices have NaN or infinite coordinates", path)
    uvs = np.asarray(raw.uvs, np.float32).reshape(len(faces), 3, 2)
    if not np.all(np.isfinite(uvs)):
        raise InputError("NaN or infinite texture coordinates", path)
    face_material = np.asarray(raw.face_material, np.int64)
    if len(face_material) != len(faces) or face_material.min() < 0 or face_material.max() >= len(raw.materials):
        raise InputError("face material index out of range", path)

    # units and up axis
    up = (settings.up_axis or raw.up_axis or "Y").upper()
    # explicit None checks: a file's metersPerUnit = 0 is invalid, not 'unset'
    mpu = float(settings.meters_per_unit if settings.meters_per_unit is not None else
                (raw.meters_per_unit if raw.meters_per_unit is not None else 1.0))
    if not (np.isfinite(mpu) and mpu > 0):
        raise InputError(f"invalid metersPerUnit {mpu!r}", path)
    biggest = float(np.abs(positions[used]).max()) * mpu  # Python float: inf, not a warning
    if biggest > MAX_COORDINATE_M:
        raise InputError(f"coordinates reach {biggest:.3g} m, beyond the {MAX_COORDINATE_M:g} m the "
                         "pipeline handles (corrupt file or wrong units?)", path)
    if up == "Z":  # rotate -90 deg about X: (x, y, z) -> (x, z, -y), keeps handedness
        positions = np.stack([positions[:, 0], positions[:, 2], -positions[:, 1]], axis=1)
    elif up != "Y":
        raise InputError(f"unsupported up axis {up!r}", path)
    if mpu != 1.0:
        positions = positions * mpu

    # unreferenced vertices stay (cleanup removes and reports them); unused materials go
    materials = [decide_material(m, known, settings) for m, known in zip(raw.materials, raw.side_known)]
    used_mat = np.unique(face_material)
    remap = np.full(len(materials), -1, np.int64)
    remap[used_mat] = np.arange(len(used_mat))
    materials = [materials[i] for i in used_mat]
    face_material = remap[face_material]

    plant = Plant(
        name=path.stem,
        positions=np.ascontiguousarray(positions),
        faces=faces.astype(np.int32),
        uvs=uvs,
        face_material=face_material.astype(np.int32),
        materials=materials,
        source=path.resolve(),
        source_up_axis=raw.up_axis,
        source_meters_per_unit=float(raw.meters_per_unit),
        warnings=list(raw.warnings),
    )
    return plant


def apply_optical_overrides(m: Material, ov: dict) -> Material:
    """Set reflectance (or bark albedo) and transmittance of ``m`` in place from an override
    mapping ({"reflectance": x | [r, g, b], "albedo": ..., "transmittance": ...}); the rest of
    the mapping is left to the caller. Shared by the loader and the renderer's --material."""
    if "reflectance" in ov:
        m.reflectance = _vec(ov["reflectance"], 3, "reflectance")
    if "albedo" in ov:
        m.reflectance = _vec(ov["albedo"], 3, "albedo")
    if "transmittance" in ov:
        m.transmittance = _vec(ov["transmittance"], 3, "transmittance")
    return m


def _vec(value, n: int, what: str) -> np.ndarray:
    try:
        a = np.asarray(value, np.float32).ravel()
    except (TypeError, ValueError):
        a = np.zeros(0, np.float32)
    if a.size == 1:
        a = np.repeat(a, n)
    if a.size != n or not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
        raise SettingsError(f"material override {what} must be {n} numbers in [0, 1], not {value!r}")
    return a


def _apply_override(m: Material, ov: dict) -> Material:
    """Every key of one material override mapping applied to ``m`` (in place; values checked)."""
    apply_optical_overrides(m, ov)
    if "base_color" in ov:
        m.base_color = _vec(ov["base_color"], 4, "base_color")
    if "alpha_mode" in ov:
        mode = str(ov["alpha_mode"]).upper()
        if mode not in ("OPAQUE", "MASK", "BLEND"):
            raise SettingsError(f"material override alpha_mode must be OPAQUE, MASK or BLEND, not {mode!r}")
        m.alpha_mode = mode
    if "alpha_cutoff" in ov:
        m.alpha_cutoff = float(_vec(ov["alpha_cutoff"], 1, "alpha_cutoff")[0])
    if "double_sided" in ov:
        if not isinstance(ov["double_sided"], bool):
            raise SettingsError(f"material override double_sided must be true or false, not {ov['double_sided']!r}")
        m.double_sided = ov["double_sided"]
    if "role" in ov and ov["role"] not in ("leaf", "bark"):
        raise SettingsError(f"material override {m.name!r}: role must be 'leaf' or 'bark', not {ov['role']!r}")
    return m


def decide_material(m: Material, side_known: bool, settings: LoadSettings) -> Material:
    """Decide role, optical defaults and overrides of one material (in place, returned)."""
    per_name = settings.material_overrides.get(m.name, {})
    name = m.name.lower()
    if m.texture is not None and m.alpha_mode == "OPAQUE" and not side_known and has_real_transparency(m.texture):
        # formats without an alpha mode (OBJ without map_d, PLY): a cut-out texture means MASK
        m.alpha_mode = "MASK"
    alpha_tested = m.texture is not None and m.alpha_mode in ("MASK", "BLEND") and has_real_transparency(m.texture)
    alpha_tested = alpha_tested or (m.texture is not None and m.alpha_mode == "MASK")
    role = "leaf" if alpha_tested or any(p in name for p in settings.leaf_name_patterns) else "bark"
    role = per_name.get("role", role)
    if role not in ("leaf", "bark"):
        raise SettingsError(f"material override {m.name!r}: role must be 'leaf' or 'bark', not {role!r}")
    m.role = role
    if role == "leaf":
        m.reflectance = np.array(DEFAULT_LEAF_REFLECTANCE, np.float32)
        m.transmittance = np.array(DEFAULT_LEAF_TRANSMITTANCE, np.float32)
        if not side_known and settings.leaves_double_sided:
            m.double_sided = True
    else:
        m.reflectance = np.array(DEFAULT_BARK_ALBEDO, np.float32)
        m.transmittance = np.zeros(3, np.float32)
    for ov in (settings.material_overrides.get(role, {}), per_name):
        _apply_override(m, ov)
    if np.any(m.reflectance + m.transmittance > 1.0):
        raise SettingsError(f"material {m.name!r}: reflectance + transmittance exceeds 1")
    return m


def material_summary(m: Material) -> dict[str, Any]:
    """JSON-able description of a material (used by ``plantbake inspect``)."""
    return {
        "name": m.name,
        "role": m.role,
        "alpha_mode": m.alpha_mode,
        "alpha_cutoff": float(m.alpha_cutoff),
        "double_sided": bool(m.double_sided),
        "texture_size": None if m.texture is None else [int(m.texture.shape[1]), int(m.texture.shape[0])],
        "texture_path": m.texture_path,
        "base_color": [round(float(x), 6) for x in np.asarray(m.base_color).ravel()],
        "reflectance": [round(float(x), 6) for x in np.asarray(m.reflectance).ravel()],
        "transmittance": [round(float(x), 6) for x in np.asarray(m.transmittance).ravel()],
    }
