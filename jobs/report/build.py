"""``build_report``: collect the index, render or reuse thumbnails, write the page.

Each asset record of the index (jobs.report.collect) gains:
``thumbs {base, size, views [{distance, time, original, billboards, flip, flip_plant,
coverage_ratio}]} | null``, ``lod {flip, coverage_ratio}`` (billboards against the original
mesh, from the thumbnails), ``error`` and ``error_source`` (the figure the report sorts by:
FLIP against the reference when the asset has one, else FLIP billboards vs mesh; null when
neither), ``coverage`` (same choice), ``reference_images`` (page-relative paths).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from jobs.report.collect import collect, totals
from jobs.report.html import publish_thumbs, remove_stale, write_page
from jobs.report.thumbnails import LODS, VIEWS_FILE, Thumbnailer, ThumbnailSettings
from pipeline.errors import InputError

REFERENCE_IMAGE_GLOBS = ("*pathtraced*.png", "*pathtraced*.jpg", "*reference*.png",
                         "*reference*.jpg")


def _reference_images(asset_dir: Path) -> list[Path]:
    found: list[Path] = []
    for pattern in REFERENCE_IMAGE_GLOBS:
        found += [p for p in sorted(asset_dir.glob(pattern)) if p not in found]
    return found


def _decorate(rec: dict, data: dict | None, folder: Path | None, report_dir: Path) -> None:
    files = []
    if data is not None:
        files = [folder / v[lod] for v in data["views"] for lod in LODS]
    refs = _reference_images(Path(rec["dir"]))
    base = publish_thumbs(report_dir, rec["name"], files + refs)
    rec["reference_images"] = [base + p.name for p in refs]
    if data is None:
        rec["thumbs"], rec["lod"] = None, None
    else:
        rec["thumbs"] = {"base": base, "size": data["size"], "views": data["views"]}
        rec["lod"] = {"flip": data["flip"], "coverage_ratio": data["coverage_ratio"]}
    ref = rec.get("reference") or {}
    if ref.get("flip") is not None:
        rec["error"], rec["error_source"] = ref["flip"], ref.get("against") or "reference"
    elif rec["lod"] is not None:
        rec["error"], rec["error_source"] = rec["lod"]["flip"], "mesh"
    else:
        rec["error"], rec["error_source"] = None, None
    rec["coverage"] = ref.get("coverage") if ref.get("coverage") is not None else \
        (rec["lod"] or {}).get("coverage_ratio")


def build_report(outdir: str | Path, report_dir: str | Path | None = None, *,
                 size: int = ThumbnailSettings.size, render: bool = True,
                 queue_url: str | None = None,
                 progress: Callable[[int, int, str, str], None] | None = None) -> dict:
    """Write the static report of the batch output folder ``outdir`` into ``report_dir``
    (default ``outdir/report``). ``size``: thumbnail side in pixels; ``render=False`` uses
    cached thumbnails only. ``progress(done, total, asset, how)`` after each asset.

    Returns a summary {report, index, assets, failed, pending, thumbnails {rendered, cached,
    skipped, failed}, seconds}. InputError (nothing written) when ``outdir`` is not a batch
    output folder or a manifest cannot be read.
    """
    t0 = time.perf_counter()
    outdir = Path(outdir).resolve()
    report_dir = Path(report_dir).resolve() if report_dir is not None else outdir / "report"
    settings = ThumbnailSettings(size=size).validate()
    index = collect(outdir, queue_url)  # everything is read before anything is written
    if report_dir.exists() and not report_dir.is_dir():
        raise InputError("report path exists and is not a folder", report_dir)
    if any(Path(a["dir"]) == report_dir for a in index["assets"]):
        raise InputError("report folder would overwrite an asset folder", report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    thumbs = Thumbnailer(settings, render=render, progress=progress)
    try:
        for rec, (data, folder) in zip(index["assets"], thumbs.run(index["assets"])):
            _decorate(rec, data, folder, report_dir)
    finally:
        thumbs.close()
    remove_stale(report_dir, {a["name"] for a in index["assets"]})
    index["assets"].sort(key=lambda a: (a["error"] is None, -(a["error"] or 0.0), a["name"]))
    index["totals"] = totals(index)
    index["thumbnail_settings"] = {"size": settings.size, "times": list(settings.times),
                                   "distances": [list(d) for d in settings.distances],
                                   "cache": f"<asset>/.report/<key>/{VIEWS_FILE}"}
    page = write_page(report_dir, index)
    return {"report": str(page), "index": str(report_dir / "report-index.js"),
            "assets": len(index["assets"]), "failed": len(index["failed"]),
            "pending": len(index["pending"]), "thumbnails": dict(thumbs.counts),
            "seconds": round(time.perf_counter() - t0, 3)}
