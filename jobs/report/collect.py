"""Read a converted library (a batch output folder) into one plain-JSON index.

Sources, per output folder ``OUTDIR``:

- the job ledger (the embedded queue ``OUTDIR/.plantbake/queue.sqlite``, or a Redis queue
  named by URL): for every output name the job of the newest batch decides whether the input
  is done, failed (with its one-line reason) or still pending;
- every asset folder ``OUTDIR/<name>/`` holding a ``manifest.json``
  (pipeline.export.manifest): stage seconds and peak memory, triangle counts, billboards,
  texture bytes, the effect plan and its reasons, warnings. Folders baked without a batch (``plantbake bake -o OUTDIR``) count too;
- optional image-error figures beside an asset against a reference (``compare.json`` and
  kin, see ``reference_figures``), read tolerantly: any file layout that names FLIP, coverage or
  luminance figures is accepted, a file that is not JSON is noted as a warning, never fatal.

Asset record fields (one dict per asset, all plain JSON; sizes in MB are 10**6 bytes):
``name`` (the folder's name), ``prim`` (the USD asset name), ``dir, input, input_bytes, quality, triangles_in, triangles_out, bark_triangles,
billboards, atlases, atlas_sizes, texture_mb, disk_mb, seconds_total, stages {stage: seconds},
stage_peak_mb {stage: MB}, peak_rss_mb, plan {effect: value}, reasons {effect: text},
warnings [text], reference {flip, coverage, luminance, source} | {}, content_key``.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from jobs.batch import SIDECAR
from jobs.queue import QUEUE_DIRNAME, open_queue, sqlite_path_for
from jobs.redact import Redactor
from pipeline import __version__
from pipeline.errors import InputError

INDEX_VERSION = 1
MANIFEST = "manifest.json"
#: files beside an asset that may hold image-error figures against a reference, first wins
REFERENCE_FILES = ("compare.json", "compare_pathtraced.json", "reference.json")
REFERENCE_GLOB = "*compare*.json"
MB = 1e6


def _read_manifest(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read manifest ({exc.strerror})", path) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"manifest is not valid JSON ({exc})", path) from None
    if not isinstance(data, dict):
        raise InputError("manifest is not a JSON object", path)
    return data


def content_key(asset_dir: Path) -> str:
    """sha256 over the asset's manifest and job sidecar: any re-bake changes it (the manifest
    carries the input hash, the settings and the bake's timings)."""
    h = hashlib.sha256(f"plantbake {__version__}\0".encode())
    for name in (MANIFEST, SIDECAR):
        try:
            h.update(name.encode() + b"\0" + (asset_dir / name).read_bytes())
        except OSError:
            h.update(name.encode() + b"\0missing")
    return h.hexdigest()


def _num(v) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _flatten(d: Any, path: tuple = ()) -> list[tuple[tuple, float]]:
    """Numeric leaves of nested dicts as (lower-cased key path, value); list items are skipped
    (they are per-view rows, the summary sits in a dict)."""
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out += _flatten(v, path + (str(k).lower(),))
    else:
        v = _num(d)
        if v is not None and path:
            out.append((path, v))
    return out


# figure -> leaf key names, best first (exact match on the last key of a path)
_FIGURE_KEYS = {
    "flip": ("flip_mean_plant", "flip_plant", "flip_mean", "mean_flip", "flip"),
    "coverage": ("coverage_ratio", "coverage", "coverage_billboards"),
    "luminance": ("luminance_ratio", "luminance", "luminance_covered", "luminance_billboards"),
    "flip_floor": ("flip_floor", "flip_noise_floor"),  # the reference's own noise (two seeds)
}
_PREFER = ("billboard", "overall", "summary", "mean", "pathtraced", "reference")
_AVOID = ("original", "mesh", "noise", "floor", "seed")


def _pick(flat: list[tuple[tuple, float]], names: tuple[str, ...]) -> tuple[str, float] | None:
    best = None
    for path, value in flat:
        leaf = path[-1]
        if leaf not in names:
            continue
        rank = (names.index(leaf),
                sum(any(a in p for p in path) for a in _AVOID),
                -sum(any(w in p for p in path) for w in _PREFER), len(path))
        if best is None or rank < best[0]:
            best = (rank, ".".join(path), value)
    return (best[1], best[2]) if best else None


def reference_figures(asset_dir: Path) -> tuple[dict, list[str]]:
    """({flip, coverage, luminance, flip_floor, source, keys}, warnings) from the first file
    beside the asset; ({}, []) when there is none. Unknown layouts give what could be found."""
    candidates = [asset_dir / n for n in REFERENCE_FILES]
    candidates += sorted(p for p in asset_dir.glob(REFERENCE_GLOB) if p not in candidates)
    for path in candidates:
        if not path.is_file():
            continue
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            return {}, [f"{path.name}: unreadable image-error figures ({type(exc).__name__})"]
        flat = _flatten(data)
        out: dict[str, Any] = {"source": path.name, "keys": {}}
        for figure, names in _FIGURE_KEYS.items():
            found = _pick(flat, names)
            if found:
                out["keys"][figure], out[figure] = found
        if isinstance(data, dict):
            ref = data.get("reference") or data.get("against")
            if isinstance(ref, str):
                out["against"] = ref
        if len(out) > 2:
            return out, []
    return {}, []


def _disk_bytes(folder: Path) -> int:
    total = 0
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if not d.startswith(".")]  # the report's own cache
        for f in files:
            try:
                total += os.stat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def asset_record(asset_dir: Path) -> dict:
    """One asset's card data from its manifest (InputError when the manifest is unreadable)."""
    m = _read_manifest(asset_dir / MANIFEST)
    stats = m.get("statistics") or {}
    plan = m.get("plan") or {}
    stages = m.get("stages") or {}
    settings = m.get("settings") or {}
    tex = _num(stats.get("texture_bytes"))
    warnings = [str(w) for w in (m.get("warnings") or [])]
    warnings += [f"validation: {p}" for p in (m.get("validation") or [])
                 if f"validation: {p}" not in warnings]
    ref, ref_warnings = reference_figures(asset_dir)
    return {
        "name": asset_dir.name,  # the output name: unique in OUTDIR, the ledger's key
        "prim": str(m.get("name") or ""),
        "dir": str(asset_dir),
        "root_layer": str(m.get("root_layer") or ""),
        "input": str((m.get("input") or {}).get("path") or ""),
        "input_bytes": _num((m.get("input") or {}).get("bytes")),
        "quality": settings.get("quality"),
        "triangles_in": _num(stats.get("triangles_in")),
        "triangles_out": _num(stats.get("triangles_out")),
        "bark_triangles": _num(stats.get("bark_triangles")),
        "billboards": _num(stats.get("billboards")),
        "atlases": _num(stats.get("atlases")),
        "atlas_sizes": stats.get("atlas_sizes") or [],
        "texture_mb": round(tex / MB, 3) if tex is not None else None,
        "disk_mb": round(_disk_bytes(asset_dir) / MB, 3),
        "seconds_total": _num(m.get("seconds_total")),
        "stages": {k: _num((v or {}).get("seconds")) for k, v in stages.items()
                   if isinstance(v, dict)},
        "stage_peak_mb": {k: _num((v or {}).get("peak_rss_mb")) for k, v in stages.items()
                          if isinstance(v, dict)},
        "peak_rss_mb": _num(m.get("peak_rss_mb")),
        "plan": {k: v for k, v in plan.items() if k not in ("reasons", "forced")},
        "forced": list(plan.get("forced") or []),
        "reasons": {str(k): str(v) for k, v in (plan.get("reasons") or {}).items()},
        "warnings": warnings + ref_warnings,
        "reference": ref,
        "content_key": content_key(asset_dir),
    }


def _ledger_jobs(outdir: Path, queue_url: str | None) -> tuple[list[dict], list[dict]]:
    """(batches, newest job per output name) of this output folder from the ledger; ([], [])
    when the folder has no embedded queue and no URL was given."""
    if queue_url is None and not sqlite_path_for(outdir).exists():
        return [], []
    queue = open_queue(queue_url or outdir)
    try:
        redactor = Redactor.for_url(queue.url)
        batches, newest = [], {}
        for b in queue.ledger.batches():
            if Path(b["outdir"]).resolve() != outdir:
                continue
            records = queue.ledger.jobs(b["batch_id"])
            counts = {s: sum(r.state == s for r in records)
                      for s in ("queued", "running", "done", "failed")}
            batches.append({**b, "counts": counts})
            for r in records:  # batches come oldest first: a newer batch's job wins
                newest[r.name] = {"name": r.name, "input": r.input_path, "state": r.state,
                                  "error": redactor(r.error), "attempts": r.attempts,
                                  "cached": bool(r.cached), "job_id": r.job_id,
                                  "batch_id": r.batch_id, "output": r.output_path}
        return batches, list(newest.values())
    finally:
        queue.close()


def is_asset_dir(p: Path) -> bool:
    return p.is_dir() and not p.name.startswith(".") and (p / MANIFEST).is_file()


def collect(outdir: str | Path, queue_url: str | None = None) -> dict:
    """The report index of ``outdir`` (see the module docstring). InputError when ``outdir``
    is not a batch output folder (no ledger and no asset folder) or a manifest is unreadable."""
    outdir = Path(outdir).resolve()
    if not outdir.is_dir():
        raise InputError("not a folder", outdir)
    batches, jobs = _ledger_jobs(outdir, queue_url)
    asset_dirs = sorted((p for p in outdir.iterdir() if is_asset_dir(p)), key=lambda p: p.name)
    if not batches and not asset_dirs:
        raise InputError(f"not a batch output folder (no {QUEUE_DIRNAME}/ ledger and no asset "
                         f"folder with a {MANIFEST})", outdir)
    by_name = {j["name"]: j for j in jobs}
    assets, failed, pending = [], [], []
    for d in asset_dirs:
        job = by_name.get(d.name)  # a failed newest job leaves an older asset: both are shown
        try:
            rec = asset_record(d)
        except InputError:
            if not (d / MANIFEST).exists():  # replaced by a re-bake publishing right now
                continue
            raise
        rec["job"] = {k: job[k] for k in ("job_id", "batch_id", "cached", "attempts")} if job else None
        assets.append(rec)
    have = {d.name for d in asset_dirs}
    for job in jobs:
        if job["state"] == "failed":
            failed.append({"name": job["name"], "input": job["input"],
                           "error": (job["error"] or "failed").splitlines()[0],
                           "attempts": job["attempts"], "job_id": job["job_id"],
                           "older_asset": job["name"] in have})
        elif job["state"] in ("queued", "running"):
            pending.append({"name": job["name"], "input": job["input"], "state": job["state"]})
        elif job["name"] not in have:
            failed.append({"name": job["name"], "input": job["input"],
                           "error": "ledger says done but the asset folder is missing",
                           "attempts": job["attempts"], "job_id": job["job_id"],
                           "older_asset": False})
    return {"index_version": INDEX_VERSION, "plantbake_version": __version__,
            "generated_at": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "outdir": str(outdir),
            "batches": batches, "assets": assets, "failed": failed, "pending": pending}


def totals(index: dict) -> dict:
    """Sums and extremes over the assets of an index (plain JSON; None where no asset has it)."""
    assets = index["assets"]

    def total(key):
        vals = [a[key] for a in assets if a.get(key) is not None]
        return round(sum(vals), 3) if vals else None

    errors = [a["error"] for a in assets if a.get("error") is not None]
    peaks = [a["peak_rss_mb"] for a in assets if a.get("peak_rss_mb") is not None]
    return {"assets": len(assets), "failed": len(index["failed"]),
            "pending": len(index["pending"]),
            "triangles_in": total("triangles_in"), "triangles_out": total("triangles_out"),
            "billboards": total("billboards"), "texture_mb": total("texture_mb"),
            "disk_mb": total("disk_mb"), "bake_seconds": total("seconds_total"),
            "peak_rss_mb_max": max(peaks) if peaks else None,
            "error_max": max(errors) if errors else None,
            "error_mean": round(sum(errors) / len(errors), 5) if errors else None,
            "with_warnings": sum(bool(a["warnings"]) for a in assets)}
