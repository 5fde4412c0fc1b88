"""Submitting a batch: settings, content hashes, up-to-date checks, ledger rows, messages."""
from __future__ import annotations

import hashlib
import json
import re
import secrets
import time
from pathlib import Path
from urllib.parse import unquote

from jobs.discover import find_plants, output_names
from jobs.ledger import JobRecord
from jobs.payload import PayloadError, validate_settings
from pipeline import __version__
from pipeline.errors import InputError, SettingsError

#: written into every published output folder: what produced it (the idempotency check)
SIDECAR = "plantbake-job.json"


def load_settings(path: str | Path | None) -> dict:
    """Job settings from a JSON (or TOML) file; {} when no file is given."""
    if path is None:
        return {}
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SettingsError(f"cannot read settings file ({exc.strerror})", path) from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except ValueError as exc:
        raise SettingsError(f"settings file is not valid {path.suffix or 'JSON'}: {exc}",
                            path) from None
    try:
        return validate_settings(data)
    except PayloadError as exc:
        raise SettingsError(str(exc), path) from None


def canonical_settings(settings: dict, kind: str) -> dict:
    """Settings with defaults filled in (JobSettings round trip) so equal settings hash equal."""
    if kind != "bake":
        return dict(settings)
    try:
        from pipeline.job import JobSettings
    except ImportError:  # bake stage not installed yet: hash what was given
        return dict(settings)
    try:
        return JobSettings.from_dict(settings).to_dict()
    except (TypeError, ValueError, KeyError) as exc:
        raise SettingsError(f"invalid job settings: {exc}") from None


_OBJ_REFS = re.compile(r"^\s*(?:mtllib|map_\w+|bump|disp|decal|norm|refl)\s+(.+?)\s*$",
                       re.IGNORECASE | re.MULTILINE)


def _obj_companions(path: Path) -> list[Path]:
    """MTL files an OBJ names, and the textures those MTLs name (option flags skipped)."""
    out: list[Path] = []
    seen = set()
    todo = [path]
    while todo:
        current = todo.pop()
        try:
            text = current.read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        for match in _OBJ_REFS.finditer(text):
            ref = match.group(1).split()[-1]  # "map_Kd -s 1 1 1 leaf.png" -> leaf.png
            candidate = (current.parent / ref).resolve()
            if candidate in seen or not candidate.is_file():
                continue
            seen.add(candidate)
            out.append(candidate)
            if candidate.suffix.lower() == ".mtl":
                todo.append(candidate)
    return out


def _gltf_companions(path: Path) -> list[Path]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    out = []
    for item in (doc.get("buffers") or []) + (doc.get("images") or []):
        uri = item.get("uri") if isinstance(item, dict) else None
        if isinstance(uri, str) and not uri.startswith("data:"):
            candidate = (path.parent / unquote(uri)).resolve()
            if candidate.is_file():
                out.append(candidate)
    return out


def input_files(path: Path) -> list[Path]:
    """The input and the files it pulls in (OBJ: MTL + textures; glTF: buffers + images)."""
    suffix = path.suffix.lower()
    extra = _obj_companions(path) if suffix == ".obj" else (
        _gltf_companions(path) if suffix == ".gltf" else [])
    return [path] + sorted(set(extra) - {path.resolve()})


def content_hash(path: Path, settings: dict, kind: str) -> str:
    """sha256 over the input file(s), the canonical settings, the job kind and the version."""
    h = hashlib.sha256()
    h.update(f"plantbake {__version__}\0kind {kind}\0".encode())
    h.update(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode())
    for f in input_files(path):
        h.update(b"\0file\0" + f.name.encode() + b"\0")
        try:
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        except OSError as exc:
            raise InputError(f"cannot read input ({exc.strerror})", f) from None
    return h.hexdigest()


def output_is_valid(folder: Path) -> bool:
    """A published output: a folder with its sidecar, a parseable manifest.json and, for a
    bake, the USD layer(s) next to them."""
    folder = Path(folder)
    try:
        side = json.loads((folder / SIDECAR).read_text(encoding="utf-8"))
        manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not (isinstance(side, dict) and isinstance(manifest, dict) and side.get("hash")):
        return False
    if side.get("kind") == "bake":
        return any(p.suffix in (".usda", ".usdc", ".usd") for p in folder.iterdir())
    return True


def output_is_current(folder: Path, content_hash_: str) -> bool:
    """True when ``folder`` is a valid output produced from exactly this hash."""
    if not output_is_valid(folder):
        return False
    side = json.loads((Path(folder) / SIDECAR).read_text(encoding="utf-8"))
    return side.get("hash") == content_hash_


def new_batch_id() -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def plan_batch(library: str | Path, outdir: str | Path, settings: dict, kind: str = "bake",
               max_attempts: int = 3, batch_id: str | None = None,
               ledger=None) -> tuple[str, list[JobRecord]]:
    """Ledger rows for every plant file in ``library``.

    Up to date (nothing recomputed): an output folder made from the same content hash is
    ``done``; an input that failed as bad input with the same hash (``ledger`` verdict) is
    ``failed`` again with its earlier reason.
    """
    library = Path(library).resolve()
    outdir = Path(outdir).resolve()
    if max_attempts < 1:
        raise SettingsError(f"max attempts must be >= 1, got {max_attempts}")
    paths = find_plants(library)
    if not paths:
        raise InputError("no plant files found (looked for .obj .glb .gltf .ply .usd .usda "
                         ".usdc .usdz)", library)
    canon = canonical_settings(settings, kind)
    names = output_names(library, paths)
    batch_id = batch_id or new_batch_id()
    records = []
    for i, path in enumerate(paths):
        rec = JobRecord(job_id=f"{batch_id}.{i:05d}", batch_id=batch_id, kind=kind,
                        input_path=str(path), outdir=str(outdir), name=names[path],
                        settings=canon, content_hash=content_hash(path, canon, kind),
                        max_attempts=max_attempts)
        final = outdir / rec.name
        if output_is_current(final, rec.content_hash):
            rec.state, rec.cached, rec.output_path = "done", 1, str(final)
            rec.finished_at = time.time()
        elif ledger is not None:
            verdict = ledger.verdict(str(final))
            if verdict and verdict[0] == rec.content_hash and verdict[2] == "failed":
                earlier = ledger.get(verdict[1])
                rec.state, rec.cached, rec.finished_at = "failed", 1, time.time()
                rec.error = earlier.error if earlier else "failed earlier (bad input)"
        records.append(rec)
    return batch_id, records


def submit_batch(queue, library, outdir, settings: dict | None = None, kind: str = "bake",
                 max_attempts: int = 3) -> tuple[str, list[JobRecord]]:
    """Record a batch in the ledger and send one message per job that needs computing."""
    batch_id, records = plan_batch(library, outdir, settings or {}, kind, max_attempts,
                                   ledger=queue.ledger)
    Path(outdir).mkdir(parents=True, exist_ok=True)
    queue.ledger.add_batch(batch_id, str(Path(library).resolve()),
                           str(Path(outdir).resolve()), records)
    queue.dispatch_due()
    return batch_id, records
