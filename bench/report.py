"""``plantbake bench report``: what the library report costs for 100 and 500 assets.

Making hundreds of real bakes is too slow on a small machine, so a handful of distinct small
plants (grass, shrub, broadleaf, conifer: tiny draft bakes) are baked once and their asset
folders replicated under distinct names (hard links, with a ledger row each and ~1 % failed
inputs) into one output folder per library size. Every replica is still a real asset: its
thumbnails are really rendered (the cache is per asset folder), so the cold build does the full
work of a real library of that size.

Measured per library size:
  build, cold: ``build_report`` with an empty thumbnail cache (renders every asset);
  build, warm: the same again (every thumbnail cached: collect + copy + write);
  page load: headless Chromium (jobs.report.browser) opens index.html from disk; Navigation
  Timing (``performance.getEntriesByType('navigation')``: domContentLoadedEventEnd,
  loadEventEnd) and the page's own ``plantbake-report-ready`` mark (all cards and rows built),
  milliseconds from navigation start; median of ``--loads`` loads (the first one reported too).

Prints a table and writes JSON (``--json-out``).
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import click

from jobs.ledger import JobRecord
from jobs.queue import open_queue
from jobs.report import build_report
from jobs.report.browser import headless_chromium
from pipeline.examples.generate import generate_plant, write_plant
from pipeline.job import bake_asset

SEEDS = (("grass", 150), ("shrub", 200), ("broadleaf", 300), ("conifer", 300))
TINY = {"quality": "draft", "bake": {"target_texels": 16384, "supersample": 2}}
FAILED_EVERY = 100  # one failed input per this many assets

NAV_JS = """
var n = performance.getEntriesByType('navigation')[0];
var m = performance.getEntriesByName('plantbake-report-ready')[0];
return {dom_ms: n.domContentLoadedEventEnd, load_ms: n.loadEventEnd,
        ready_ms: m ? m.startTime : null, cards: document.querySelectorAll('article.card').length,
        images: document.querySelectorAll('img').length,
        images_loaded: Array.from(document.images).filter(i => i.complete && i.naturalWidth).length};
"""


def bake_seeds(root: Path) -> list[Path]:
    """Bake the distinct plants once; returns their asset folders."""
    lib, out = root / "seed-lib", root / "seed-out"
    lib.mkdir(parents=True)
    dirs = []
    for kind, size in SEEDS:
        path = lib / f"{kind}.obj"
        write_plant(generate_plant(kind, 0, size), path)
        dirs.append(bake_asset(path, out, TINY).asset_dir)
    return dirs


def replicate(seeds: list[Path], outdir: Path, n: int) -> None:
    """``n`` assets in ``outdir`` (hard-linked copies of the seeds under distinct names) and a
    ledger batch naming them, one in FAILED_EVERY a failed input instead."""
    outdir.mkdir(parents=True)
    queue = open_queue(outdir, create=True)
    records = []
    try:
        for i in range(n):
            seed = seeds[i % len(seeds)]
            name = f"{seed.name}_{i:04d}"
            rec = JobRecord(job_id=f"bench.{i:05d}", batch_id="bench", kind="bake",
                            input_path=f"/library/{name}.obj", outdir=str(outdir), name=name,
                            settings=TINY, content_hash=f"{i:064x}", attempts=1)
            if i % FAILED_EVERY == FAILED_EVERY - 1:
                rec.state, rec.error = "failed", f"/library/{name}.obj: vertex 1: bad number"
            else:
                shutil.copytree(seed, outdir / name, copy_function=os.link)
                rec.state, rec.output_path = "done", str(outdir / name)
            records.append(rec)
        queue.ledger.add_batch("bench", "/library", str(outdir), records)
    finally:
        queue.close()


def page_load(page: Path, loads: int) -> dict:
    driver = headless_chromium()
    try:
        runs = []
        for _ in range(loads):
            driver.get("about:blank")
            driver.get(page.as_uri())
            runs.append(driver.execute_script(NAV_JS))
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    out = {k: statistics.median(r[k] for r in runs) for k in ("dom_ms", "load_ms", "ready_ms")}
    out.update({"first_load_ms": runs[0]["load_ms"], "loads": loads, "cards": runs[-1]["cards"],
                "images": runs[-1]["images"], "images_loaded_at_load": runs[-1]["images_loaded"],
                "console_errors": len(errors)})
    return out


@click.command("report")
@click.option("--assets", "sizes", default="100,500", show_default=True,
              help="comma list of library sizes")
@click.option("--size", "thumb", default=64, show_default=True, help="thumbnail side, pixels")
@click.option("--loads", default=5, show_default=True, help="page loads per size (median)")
@click.option("--workdir", type=click.Path(file_okay=False), default=None,
              help="where the libraries go (default: a temporary folder, removed)")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(sizes, thumb, loads, workdir, json_out):
    """Report build time (cold and warm thumbnail cache) and page load time for generated
    libraries of each size."""
    counts = [int(s) for s in sizes.split(",") if s.strip()]
    root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="plantbake-bench-report-"))
    load_before = os.getloadavg()[0]
    rows = []
    try:
        click.echo(f"baking {len(SEEDS)} distinct plants ...", err=True)
        t0 = time.perf_counter()
        seeds = bake_seeds(root)
        seed_s = time.perf_counter() - t0
        for n in counts:
            out = root / f"lib{n}"
            replicate(seeds, out, n)
            click.echo(f"{n} assets: cold build ...", err=True)
            cold = build_report(out, out / "report", size=thumb)
            click.echo(f"{n} assets: warm build ...", err=True)
            warm = build_report(out, out / "report", size=thumb)
            click.echo(f"{n} assets: page load ...", err=True)
            page = page_load(out / "report" / "index.html", loads)
            index_bytes = (out / "report" / "report-index.js").stat().st_size
            rows.append({"assets": cold["assets"], "failed": cold["failed"],
                         "cold_s": cold["seconds"], "cold_thumbnails": cold["thumbnails"],
                         "warm_s": warm["seconds"], "warm_thumbnails": warm["thumbnails"],
                         "index_kb": round(index_bytes / 1024, 1), **page})
    finally:
        if not workdir:
            shutil.rmtree(root, ignore_errors=True)
    report = {"command": "plantbake bench report --assets " + sizes + f" --size {thumb} --loads {loads}",
              "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
              "date": time.strftime("%Y-%m-%d"), "load_before": load_before,
              "load_after": os.getloadavg()[0], "seed_bake_s": round(seed_s, 1),
              "distinct_plants": len(SEEDS), "thumbnail_size": thumb, "rows": rows}
    click.echo(f"{'assets':>6} {'failed':>6} {'cold build s':>12} {'warm build s':>12} "
               f"{'index KB':>8} {'DOM ms':>7} {'load ms':>7} {'ready ms':>8} {'1st load':>8}")
    for r in rows:
        click.echo(f"{r['assets']:>6} {r['failed']:>6} {r['cold_s']:>12.1f} {r['warm_s']:>12.2f} "
                   f"{r['index_kb']:>8.0f} {r['dom_ms']:>7.0f} {r['load_ms']:>7.0f} "
                   f"{r['ready_ms']:>8.0f} {r['first_load_ms']:>8.0f}")
    click.echo(f"load average {report['load_before']:.1f} before, {report['load_after']:.1f} after")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=1))
