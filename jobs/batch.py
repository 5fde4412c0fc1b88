"""Planning and submitting a batch: settings, the files each input pulls in, content hashes,
up-to-date checks, memory estimates, ledger rows.

An input's *companions* (an OBJ's MTL files and the textures they name, a glTF's buffers and
images, a USD layer's sublayers, references, payloads and asset-valued attributes) go into its
content hash, so a re-run recomputes a plant whose texture changed. A companion is only read
when it lies inside the input's folder tree (the loader's rule, ``pipeline.load.safe_path``):
a reference that points elsewhere fails that job at once with the reason, and the file it
names is never opened.
"""
from __future__ import annotations

import hashlib
import json
import re
import secrets
import time
from pathlib import Path
from urllib.parse import unquote

from jobs.discover import OUTPUT_SIDECAR, find_plants, output_names
from jobs.ledger import JobRecord
from jobs.payload import PayloadError, validate_settings
from jobs.resources import estimate_mem_mb
from pipeline import __version__
from pipeline.errors import InputError, PlantbakeError, SettingsError
from pipeline.job import JobSettings
from pipeline.load.obj import map_filename
from pipeline.load.raw import safe_path
from pipeline.settings_file import read_settings_file

#: written into every published output folder: what produced it (the idempotency check)
SIDECAR = OUTPUT_SIDECAR


def load_settings(path: str | Path | None) -> dict:
    """Job settings from a JSON (or TOML) file; {} when no file is given."""
    if path is None:
        return {}
    path = Path(path)
    data = read_settings_file(path)
    try:
        return validate_settings(data)
    except PayloadError as exc:
        raise SettingsError(str(exc), path) from None


def canonical_settings(settings: dict, kind: str) -> dict:
    """Settings with defaults filled in (JobSettings round trip) so equal settings hash equal."""
    if kind != "bake":
        return dict(settings)
    try:
        return JobSettings.from_dict(settings).to_dict()
    except (TypeError, ValueError, KeyError) as exc:
        raise SettingsError(f"invalid job settings: {exc}") from None


# ---- companions ---------------------------------------------------------------------------

_MTL_KEYS = re.compile(r"^\s*(mtllib|map_\w+|bump|disp|decal|norm|refl)\s+(.+?)\s*$",
                       re.IGNORECASE | re.MULTILINE)


def _obj_refs(path: Path, text: str) -> list[tuple[str, str]]:
    refs = []
    for key, rest in _MTL_KEYS.findall(text):
        key = key.lower()
        if key == "mtllib":  # one name with spaces, or several libraries: hash what exists
            names = [rest.strip()] + (rest.split() if len(rest.split()) > 1 else [])
            refs += [("material library", n) for n in names]
        else:
            refs.append(("texture", map_filename(rest)))  # as the loader reads it
    return refs


def _gltf_refs(path: Path, text: str) -> list[tuple[str, str]]:
    try:
        doc = json.loads(text)
    except ValueError:
        return []  # the loader reports the broken JSON
    refs = []
    for what in ("buffers", "images"):
        for item in doc.get(what) or [] if isinstance(doc, dict) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri and not uri.startswith("data:"):
                refs.append(("buffer" if what == "buffers" else "texture", unquote(uri)))
    return refs


def _usd_refs(path: Path) -> list[tuple[str, str]]:
    """Sublayers, references, payloads and asset-valued attributes written in one layer."""
    from pxr import Sdf  # heavy (usd-core): only for USD inputs

    layer = Sdf.Layer.FindOrOpen(str(path))
    if layer is None:
        return []
    refs = [("layer", p) for p in layer.GetCompositionAssetDependencies()]

    def visit(spec_path):
        spec = layer.GetObjectAtPath(spec_path)
        if not isinstance(spec, Sdf.AttributeSpec):
            return
        value = spec.default
        if spec.typeName == Sdf.ValueTypeNames.AssetArray and value:
            values = list(value)
        elif spec.typeName == Sdf.ValueTypeNames.Asset:
            values = [value]
        else:
            return
        refs.extend(("texture", v.path) for v in values
                    if isinstance(v, Sdf.AssetPath) and v.path)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return refs


def input_files(path: Path) -> list[Path]:
    """The input and the files it pulls in (OBJ: MTL + textures; glTF: buffers + images;
    USD text/crate layers: sublayers, references, payloads, asset attributes), every one
    inside the input's folder tree. Raises InputError naming a reference that points outside
    it (that file is not opened) or a companion that cannot be read."""
    path = Path(path)
    root = path.parent.resolve()
    out = [path]
    seen = {path.resolve()}
    todo = [path]
    while todo:
        current = todo.pop()
        suffix = current.suffix.lower()
        if suffix in (".obj", ".mtl", ".gltf"):
            try:
                text = current.read_text(encoding="utf-8", errors="replace")
            except OSError as exc:
                raise InputError(f"cannot read ({exc.strerror})", current) from None
            refs = _gltf_refs(current, text) if suffix == ".gltf" else _obj_refs(current, text)
        elif suffix in (".usd", ".usda", ".usdc"):
            refs = _usd_refs(current)
        else:
            continue
        for what, ref in refs:
            if not ref or "://" in ref.replace("file://", ""):
                continue  # empty, or a URL resolved by some other system: not a local file
            try:
                full = safe_path(ref, current.parent, root, current, what=what)
            except InputError as exc:
                if "missing" in exc.message:
                    continue  # a missing file: the loader says so (or does not need it)
                raise
            if full in seen:
                continue
            seen.add(full)
            out.append(full)
            if full.suffix.lower() in (".mtl", ".usd", ".usda", ".usdc"):
                todo.append(full)
    return [path] + sorted(out[1:])


def content_hash(path: Path, settings: dict, kind: str,
                 files: list[Path] | None = None) -> str:
    """sha256 over the input file(s), the canonical settings, the job kind and the version."""
    h = hashlib.sha256()
    h.update(f"plantbake {__version__}\0kind {kind}\0".encode())
    h.update(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode())
    for f in files if files is not None else input_files(path):
        h.update(b"\0file\0" + f.name.encode() + b"\0")
        try:
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        except OSError as exc:
            raise InputError(f"cannot read input ({exc.strerror})", f) from None
    return h.hexdigest()


# ---- outputs --------------------------------------------------------------------------------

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


def _job_mem_mb(files: list[Path], settings: dict, kind: str) -> int:
    if kind == "bake":
        return estimate_mem_mb(files)
    try:  # test kinds: the estimate is a setting (memory-limit tests)
        return max(0, int(settings.get("mem_mb", 0)))
    except (TypeError, ValueError):
        raise SettingsError(f"mem_mb must be a whole number, got {settings['mem_mb']!r}") from None


def plan_batch(library: str | Path, outdir: str | Path, settings: dict, kind: str = "bake",
               max_attempts: int = 3, batch_id: str | None = None,
               ledger=None, notes: list[str] | None = None) -> tuple[str, list[JobRecord]]:
    """Ledger rows for every plant file in ``library`` (OUTDIR and published outputs inside
    it are not inputs).

    Up to date (nothing recomputed): an output folder made from the same content hash is
    ``done``; an input that failed as bad input with the same hash (``ledger`` verdict) is
    ``failed`` again with its earlier reason; an input whose references leave its folder is
    ``failed`` at once. ``notes`` collects one line per input-name clash.
    """
    library = Path(library).resolve()
    outdir = Path(outdir).resolve()
    if max_attempts < 1:
        raise SettingsError(f"max attempts must be >= 1, got {max_attempts}")
    paths = find_plants(library, exclude=[outdir])
    if not paths:
        raise InputError("no plant files found (looked for .obj .glb .gltf .ply .usd .usda "
                         ".usdc .usdz)", library)
    canon = canonical_settings(settings, kind)
    names = output_names(library, paths, notes)
    batch_id = batch_id or new_batch_id()
    records = []
    for i, path in enumerate(paths):
        rec = JobRecord(job_id=f"{batch_id}.{i:05d}", batch_id=batch_id, kind=kind,
                        input_path=str(path), outdir=str(outdir), name=names[path],
                        settings=canon, content_hash="0" * 64, max_attempts=max_attempts,
                        label=path.relative_to(library).as_posix())
        records.append(rec)
        try:
            files = input_files(path)
            rec.content_hash = content_hash(path, canon, kind, files)
        except PlantbakeError as exc:
            rec.state, rec.error, rec.finished_at = "failed", exc.line(), time.time()
            rec.content_hash = hashlib.sha256(str(path).encode()).hexdigest()
            continue
        rec.mem_mb = _job_mem_mb(files, canon, kind)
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
    return batch_id, records


def submit_batch(queue, library, outdir, settings: dict | None = None, kind: str = "bake",
                 max_attempts: int = 3,
                 notes: list[str] | None = None) -> tuple[str, list[JobRecord]]:
    """Record a batch in the ledger: its queued rows are the work workers claim."""
    batch_id, records = plan_batch(library, outdir, settings or {}, kind, max_attempts,
                                   ledger=queue.ledger, notes=notes)
    try:
        Path(outdir).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SettingsError(f"cannot create the output folder ({exc.strerror})",
                            outdir) from None
    queue.ledger.add_batch(batch_id, str(Path(library).resolve()),
                           str(Path(outdir).resolve()), records)
    return batch_id, records
