"""Where the benchmarks find their plants: one rule for every ``plantbake bench`` command.

A benchmark names plants in ``--plants`` as a comma list. Each entry is

* a path to a plant file (OBJ, glTF/GLB, PLY, USD);
* a file name inside the plant library: ``--library DIR``, or the folder named by the environment
  variable ``PLANTBAKE_LIBRARY`` (e.g. a studio's test set of real plants);
* ``generated:KIND[:TRIANGLES]``: a plant the project generates (``pipeline.examples``, seed 0),
  written once into a cache folder, so every benchmark runs on a fresh checkout without a library.

Without a library a bench's default list is its generated one; with a library, its list of real
plants. A name that resolves to nothing is reported on stderr and left out.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import click

from pipeline.examples.generate import KINDS, write_example

LIBRARY_ENV = "PLANTBAKE_LIBRARY"
GENERATED_PREFIX = "generated:"
PLANT_SUFFIXES = (".obj", ".glb", ".gltf", ".usd", ".usda", ".usdc", ".ply")


def library_option(f):
    """The ``--library DIR`` option (default: $PLANTBAKE_LIBRARY) shared by the benches."""
    return click.option("--library", type=click.Path(file_okay=False), envvar=LIBRARY_ENV, default=None,
                        help=f"Folder of real plants that --plants names refer to (default: ${LIBRARY_ENV}; "
                             "without one the bench runs on generated plants).")(f)


def plants_options(real: str, generated: str):
    """``--plants`` (a comma list; default ``real`` with a library, ``generated`` without) and
    ``--library`` of a bench command."""
    def deco(f):
        f = library_option(f)
        return click.option("--plants", default=None,
                            help=f"Comma list of plants (bench/library.py; default {real} with a library, "
                                 f"else {generated}).")(f)
    return deco


def library_dir(library: str | None) -> Path | None:
    """The library folder, or None when none is given; a given folder that is missing is an error."""
    if not library:
        return None
    path = Path(library)
    if not path.is_dir():
        raise click.UsageError(f"{path}: plant library folder not found")
    return path


def default_plants(library: Path | None, real: str, generated: str) -> str:
    """The bench's real list when a library is given, its generated list otherwise."""
    return real if library is not None else generated


def generated_plant(spec: str, cache: Path | None = None) -> Path:
    """``generated:KIND[:TRIANGLES]`` -> path of that plant as a GLB in ``cache`` (written once)."""
    parts = spec[len(GENERATED_PREFIX):].split(":")
    kind = parts[0]
    if kind not in KINDS:
        raise click.UsageError(f"{spec}: unknown generated kind {kind!r} (one of {', '.join(KINDS)})")
    size = int(parts[1]) if len(parts) > 1 and parts[1] else None
    cache = cache or Path(tempfile.gettempdir()) / "plantbake-bench-plants"
    path = cache / f"{kind}-{size or 'default'}-seed0.glb"
    if not path.exists():
        cache.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.glb")
        write_example(kind, tmp, seed=0, size=size)
        tmp.replace(path)
    return path


def plant_paths(spec: str, library: Path | None = None) -> list[tuple[str, Path]]:
    """Comma list of plants (see the module docstring) -> [(name, path)], missing ones left out."""
    out = []
    for name in [p.strip() for p in spec.split(",") if p.strip()]:
        if name.startswith(GENERATED_PREFIX):
            out.append((name[len(GENERATED_PREFIX):], generated_plant(name)))
            continue
        path = Path(name)
        if not path.exists() and library is not None:
            path = library / name
        if path.exists():
            out.append((name, path))
        else:
            where = f" in {library}" if library is not None else f" (no library: --library or ${LIBRARY_ENV})"
            click.echo(f"skip {name}: not found{where}", err=True)
    return out


def library_plants(library: Path | None) -> list[Path]:
    """Every plant file directly in the library folder (sorted), or [] without a library."""
    if library is None:
        return []
    return sorted(p for p in library.iterdir() if p.suffix.lower() in PLANT_SUFFIXES)
