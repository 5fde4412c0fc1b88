"""Find plant files in a library folder and give each one a unique output name."""
from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from pipeline.errors import InputError

PLANT_EXTENSIONS = (".obj", ".glb", ".gltf", ".ply", ".usd", ".usda", ".usdc", ".usdz")
#: written into every published output folder (see ``jobs.batch``); a folder holding one is
#: an output, never a library input
OUTPUT_SIDECAR = "plantbake-job.json"
#: longest output folder name (the bake adds suffixes inside it; ext4 allows 255 bytes)
MAX_NAME = 200


def find_plants(library: str | Path, exclude: list[Path] | tuple = ()) -> list[Path]:
    """Plant files under ``library`` (recursive, by extension, case-insensitive), sorted.

    Skipped: hidden files and folders (``.name``: the queue, temporary folders), the folders
    in ``exclude`` (an OUTDIR inside the library), and published plantbake outputs (folders
    holding an ``OUTPUT_SIDECAR``), so a re-run never bakes earlier results.
    """
    root = Path(library)
    if not root.is_dir():
        raise InputError("library folder does not exist or is not a folder", root)
    skip = {Path(p).resolve() for p in exclude}
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if here != root and (here.resolve() in skip or OUTPUT_SIDECAR in filenames):
            dirnames[:] = []
            continue
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in filenames:
            path = here / name
            if (not name.startswith(".") and path.suffix.lower() in PLANT_EXTENSIONS
                    and path.is_file()):
                found.append(path)
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


_UNSAFE = re.compile(r"[^A-Za-z0-9_]+")


def _slug(text: str) -> str:
    """A piece of a valid USD identifier (the name is also the asset's prim name)."""
    return _UNSAFE.sub("_", text).strip("_") or "plant"


def _tag(rel: Path) -> str:
    return hashlib.sha1(rel.as_posix().encode()).hexdigest()[:6]


def output_names(library: str | Path, paths: list[Path],
                 notes: list[str] | None = None) -> dict[Path, str]:
    """One folder name per input, from its path relative to the library.

    ``trees/oak.obj`` -> ``trees__oak`` (a valid USD identifier: the bake names the asset's
    root prim after it too). Two inputs sharing a relative stem (``oak.obj`` and ``oak.glb``)
    both get their extension appended (``trees__oak_obj``). Inputs that still clash after
    sanitising (``a b.obj`` and ``a_b.obj``, ``Oak.obj`` and ``oak.OBJ``) each get a tag from
    their relative path (``a_b_obj_1f3c2a``) and a line naming both files goes to ``notes``.
    Names are deterministic for a given library, so a re-run maps each input to the same
    output. Names compare case-insensitively (case-insensitive filesystems).
    """
    root = Path(library)
    rels = {p: p.relative_to(root) for p in paths}
    stems = {p: "__".join([_slug(x) for x in r.parent.parts] + [_slug(r.stem)])
             for p, r in rels.items()}

    def clashes(names: dict[Path, str]) -> dict[str, list[Path]]:
        groups: dict[str, list[Path]] = {}
        for p, n in names.items():
            groups.setdefault(n.lower(), []).append(p)
        return {k: v for k, v in groups.items() if len(v) > 1}

    names = dict(stems)
    for group in clashes(names).values():
        for p in group:
            names[p] = f"{stems[p]}_{p.suffix.lower().lstrip('.')}"
    for group in clashes(names).values():
        before = names[group[0]]
        for p in group:
            names[p] = f"{names[p][:MAX_NAME - 7]}_{_tag(rels[p])}"
        if notes is not None:
            files = " and ".join(str(p) for p in sorted(group))
            chosen = ", ".join(repr(names[p]) for p in sorted(group))
            notes.append(f"{files} map to one output name {before!r}; baked as {chosen}")
    for p, n in names.items():
        if n[0].isdigit():
            n = "_" + n
        names[p] = n[:MAX_NAME]
    if clashes(names):  # cannot happen: the tags differ per relative path
        raise InputError("two inputs map to the same output name after sanitising", root)
    return names
