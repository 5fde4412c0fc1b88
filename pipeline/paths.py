"""One place that resolves and confines every file a plant or an asset refers to.

A path written inside a file (an OBJ's ``mtllib`` / ``map_Kd``, a glTF ``uri``, a USD sublayer,
reference, payload, value clip or texture, an asset's atlas) is resolved here and refused
(``InputError``) unless it lies inside the allowed folder (the input file's folder tree, or the
asset folder) and names an existing *regular* file: a FIFO, a device or a folder is refused
before anything opens it (a FIFO would block a reader forever).

``recording()`` collects every path this module allowed, in order; tests use it to assert that
nothing outside the allowed folders was resolved for reading (every reader opens only paths it
got from ``confine``).
"""
from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path
from typing import Iterator

from pipeline.errors import InputError

_RECORDS: list[list[Path]] = []


def confine(ref: str, base_dir: Path, root: Path, source: Path, what: str = "texture",
            where: str = "the input file's folder") -> Path:
    """Resolve ``ref`` (as written in ``source``, relative to ``base_dir``; ``file://`` and
    backslashes accepted) and return the absolute path, or raise ``InputError`` naming
    ``source`` when it resolves outside ``root`` (symbolic links followed), does not exist or is
    not a regular file."""
    ref = str(ref).strip().strip('"')
    if not ref:
        raise InputError(f"empty {what} path", source)
    if ref.startswith("file://"):
        ref = ref[len("file://"):]
    candidate = Path(ref.replace("\\", "/"))
    full = (candidate if candidate.is_absolute() else Path(base_dir) / candidate).resolve()
    root = Path(root).resolve()
    if full != root and root not in full.parents:
        raise InputError(f"{what} path {ref!r} points outside {where}; refused", source)
    try:
        mode = os.stat(full).st_mode
    except FileNotFoundError:
        raise InputError(f"missing {what} file {ref!r}", source) from None
    except OSError as exc:
        raise InputError(f"cannot read {what} file {ref!r}: {exc.strerror}", source) from None
    if not stat.S_ISREG(mode):
        raise InputError(f"{what} {ref!r} is not a regular file; refused", source)
    for log in _RECORDS:
        log.append(full)
    return full


def inside(path: Path, root: Path) -> bool:
    """True when ``path`` (resolved) lies in the folder tree ``root`` (resolved)."""
    path, root = Path(path).resolve(), Path(root).resolve()
    return path == root or root in path.parents


@contextlib.contextmanager
def recording() -> Iterator[list[Path]]:
    """Collect every path ``confine`` allows while the block runs (for tests and audits)."""
    log: list[Path] = []
    _RECORDS.append(log)
    try:
        yield log
    finally:
        _RECORDS.remove(log)
