"""Find plant files in a library folder and give each one a unique output name."""
from __future__ import annotations

import re
from pathlib import Path

from pipeline.errors import InputError

PLANT_EXTENSIONS = (".obj", ".glb", ".gltf", ".ply", ".usd", ".usda", ".usdc", ".usdz")


def find_plants(library: str | Path) -> list[Path]:
    """Plant files under ``library`` (recursive, by extension, case-insensitive), sorted.

    Hidden files and folders (``.name``) are skipped, so a queue or output folder inside the
    library is never picked up as input.
    """
    root = Path(library)
    if not root.is_dir():
        raise InputError("library folder does not exist or is not a folder", root)
    found = []
    for path in root.rglob("*"):
        rel = path.relative_to(root)
        if any(part.startswith(".") for part in rel.parts):
            continue
        if path.suffix.lower() in PLANT_EXTENSIONS and path.is_file():
            found.append(path)
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


_UNSAFE = re.compile(r"[^A-Za-z0-9_]+")


def _slug(text: str) -> str:
    """A piece of a valid USD identifier (the name is also the asset's prim name)."""
    return _UNSAFE.sub("_", text).strip("_") or "plant"


def output_names(library: str | Path, paths: list[Path]) -> dict[Path, str]:
    """One folder name per input, from its path relative to the library.

    ``trees/oak.obj`` -> ``trees__oak`` (a valid USD identifier: the bake names the asset's
    root prim after it too); when two inputs share a relative stem (``oak.obj`` and
    ``oak.glb`` side by side) both get their extension appended (``trees__oak_obj``). Names are
    deterministic for a given library, so a re-run maps each input to the same output.
    """
    root = Path(library)
    stems = {}
    for p in paths:
        rel = p.relative_to(root)
        parts = [_slug(x) for x in rel.parent.parts] + [_slug(rel.stem)]
        stems[p] = "__".join(parts)
    counts: dict[str, int] = {}
    for s in stems.values():
        counts[s.lower()] = counts.get(s.lower(), 0) + 1
    names = {}
    for p, s in stems.items():
        if counts[s.lower()] > 1:
            s = f"{s}_{p.suffix.lower().lstrip('.')}"
        if s[0].isdigit():
            s = "_" + s
        names[p] = s[:200]
    if len({n.lower() for n in names.values()}) != len(names):  # pathological slugs
        raise InputError("two inputs map to the same output name after sanitising", root)
    return names
