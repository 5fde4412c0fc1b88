"""The report folder: a static page that opens from a file share (no server, no network).

    REPORT_DIR/index.html        the page (markup only)
    REPORT_DIR/report.css        styles      (copied from jobs/report/static/)
    REPORT_DIR/report.js         vanilla JS: totals, failures, sortable/filterable table, cards
    REPORT_DIR/report-index.js   the one index: ``window.PLANTBAKE_REPORT = {...};`` (a script,
                                 because browsers block fetch() of file:// URLs)
    REPORT_DIR/index.json        the same index as plain JSON, for tools
    REPORT_DIR/thumbs/<asset>/   the asset's thumbnails (hard links to the cache when the
                                 file system allows, else copies)

Every file is written to a temporary name and renamed into place; the index goes last, so an
interrupted build leaves the previous report readable.
"""
from __future__ import annotations

import html
import json
import os
import shutil
from pathlib import Path

STATIC = Path(__file__).with_name("static")
STATIC_FILES = ("report.css", "report.js")
THUMBS = "thumbs"
INDEX_JS = "report-index.js"
INDEX_JSON = "index.json"

PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<link rel="icon" href="data:,">
<link rel="stylesheet" href="report.css">
</head>
<body>
<header><h1>{title}</h1><div class="sub">{sub}</div></header>
<main>
<h2>Totals</h2>
<dl class="totals" id="totals"></dl>
<h2>Failed inputs</h2>
<table id="failed"><thead><tr><th>input</th><th>file</th><th>reason</th></tr></thead><tbody></tbody></table>
<p id="pending" class="count"></p>
<h2>All assets</h2>
<div class="controls">
<input type="search" id="filter" placeholder="filter: name, input, warning or plan reason" aria-label="filter">
<select id="only" aria-label="show"><option value="all">all assets</option>
<option value="warnings">with warnings</option><option value="reference">with a reference</option></select>
<span class="count" id="shown"></span>
</div>
<table id="assets"><thead><tr></tr></thead><tbody></tbody></table>
<h2>Assets</h2>
<div class="cards" id="cards"></div>
</main>
<script src="{index_js}"></script>
<script src="report.js"></script>
</body>
</html>
"""


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _link_or_copy(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:  # another file system, or links not allowed
        shutil.copyfile(src, tmp)
    tmp.replace(dst)


def publish_thumbs(report_dir: Path, name: str, files: list[Path]) -> str:
    """Put one asset's thumbnail files under ``thumbs/<name>/``; returns that folder relative to
    the page, with a trailing slash. Files of an older render not in ``files`` are removed."""
    folder = report_dir / THUMBS / name
    folder.mkdir(parents=True, exist_ok=True)
    keep = set()
    for src in files:
        dst = folder / src.name
        keep.add(dst.name)
        try:
            same = dst.exists() and os.path.samefile(src, dst)
        except OSError:
            same = False
        if not same:
            _link_or_copy(src, dst)
    for old in folder.iterdir():
        if old.name not in keep:
            old.unlink(missing_ok=True)
    return f"{THUMBS}/{name}/"


def remove_stale(report_dir: Path, names: set[str]) -> None:
    """Drop thumbnail folders of assets no longer in the report."""
    root = report_dir / THUMBS
    if root.is_dir():
        for d in root.iterdir():
            if d.is_dir() and d.name not in names:
                shutil.rmtree(d, ignore_errors=True)


def write_page(report_dir: Path, index: dict) -> Path:
    """Write the page, its static files and the index (last); returns index.html's path."""
    report_dir.mkdir(parents=True, exist_ok=True)
    for name in STATIC_FILES:
        _write_text(report_dir / name, (STATIC / name).read_text(encoding="utf-8"))
    title = f"plantbake report: {Path(index['outdir']).name}"
    sub = (f"{index['outdir']} \u00b7 {len(index['assets'])} assets, {len(index['failed'])} "
           f"failed \u00b7 generated {index['generated_at']} by plantbake "
           f"{index['plantbake_version']}")
    page = report_dir / "index.html"
    _write_text(page, PAGE.format(title=html.escape(title),
                                  sub=html.escape(sub),
                                  index_js=INDEX_JS))
    text = json.dumps(index, separators=(",", ":"), allow_nan=False)
    _write_text(report_dir / INDEX_JSON, text)
    # "</" cannot end the script early: JSON allows the escaped form
    _write_text(report_dir / INDEX_JS, "window.PLANTBAKE_REPORT = " + text.replace("</", "<\\/") + ";\n")
    return page
