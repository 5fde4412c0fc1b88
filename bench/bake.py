"""``plantbake bench bake``: per-stage seconds and peak memory of ``plantbake bake`` at one quality
(default: 'default') for every plant in the plant library (``--library`` or $PLANTBAKE_LIBRARY,
bench/library.py) and a generated 500k-triangle plant.

Each plant is baked by a fresh ``plantbake bake`` process (``python -m pipeline.cli.main``), so its
peak memory is its own: the figure is that process's ru_maxrss (os.wait4), beside the
per-stage peaks the job records in the manifest (VmHWM with a reset per stage). Prints a table,
writes JSON (--json-out) and the Markdown report (--doc, default docs/benchmarks-bake.md).
"""
from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click
from bench.library import library_dir, library_option, library_plants
from pipeline.examples.generate import write_example

REPO = Path(__file__).resolve().parents[1]
STAGES = ("load", "cleanup", "plan", "transfer", "cluster", "bake", "export", "validate")


def _bake(path: Path, outdir: Path, quality: str, timeout: float, extra: list[str],
          checkout: Path | None = None) -> dict:
    """One `plantbake bake` process; ``checkout``: run that source tree's code instead (PYTHONPATH)."""
    cmd = [sys.executable, "-m", "pipeline.cli", "bake", str(path), "-o", str(outdir),
           "--quality", quality, "--json", "-q", *extra]
    env = dict(os.environ, PYTHONPATH=str(checkout)) if checkout else None
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=env, cwd=checkout)
        deadline = t0 + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.2)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    row = {"plant": path.name, "input": str(path), "exit_code": proc.returncode,
           "wall_s": round(wall, 2), "cpu_s": round(usage.ru_utime + usage.ru_stime, 2),
           "max_rss_mb": round(usage.ru_maxrss / 1024.0, 1)}
    if proc.returncode != 0:
        row["error"] = (stderr.strip().splitlines() or ["(no output)"])[-1]
        if wall >= timeout:
            row["error"] = f"timed out after {timeout:.0f} s"
        return row
    result = json.loads(stdout)
    manifest = json.loads((Path(result["asset_dir"]) / "manifest.json").read_text())
    row.update(asset_dir=result["asset_dir"], stages=manifest["stages"], statistics=manifest["statistics"],
               validation=manifest.get("validation", []), seconds_total=manifest.get("seconds_total"),
               memory_method=manifest.get("memory_method"))
    # the job resets the kernel's high-water mark before each stage (clear_refs), which also
    # resets what wait4 reports: the process peak is the largest stage peak
    row["max_rss_mb"] = max(row["max_rss_mb"], *(c["peak_rss_mb"] for c in row["stages"].values()))
    return row


def _table(rows: list[dict]) -> list[str]:
    head = ["plant", "tris in", "billboards", "tris out"] + [f"{s} s" for s in STAGES] + \
           ["total s", "wall s", "peak MB", "valid"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r.get("exit_code") != 0:
            lines.append(f"| {r['plant']} | failed: {r.get('error', '')} |" + " |" * (len(head) - 2))
            continue
        st, s = r["stages"], r["statistics"]
        cells = [r["plant"], f"{s['triangles_in']:,}", str(s["billboards"]), f"{s['triangles_out']:,}"]
        cells += [f"{st[k]['seconds']:.1f}" if k in st else "-" for k in STAGES]
        cells += [f"{r['seconds_total']:.1f}", f"{r['wall_s']:.1f}", f"{r['max_rss_mb']:.0f}",
                  "yes" if not r["validation"] else f"{len(r['validation'])} errors"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _memory_table(rows: list[dict]) -> list[str]:
    head = ["plant"] + [f"{s} MB" for s in STAGES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r.get("exit_code") == 0:
            st = r["stages"]
            lines.append("| " + " | ".join([r["plant"]] + [f"{st[k]['peak_rss_mb']:.0f}" if k in st else "-"
                                                           for k in STAGES]) + " |")
    return lines


@click.command(name="bake")
@library_option
@click.option("--plants", "plants_dir", type=click.Path(file_okay=False), default=None,
              help="Same as --library (the folder of real plants to bake).")
@click.option("--only", multiple=True, help="Bake only plants whose file name contains this.")
@click.option("--generated-size", type=int, default=500_000, show_default=True,
              help="Triangles of the generated plant (0: none).")
@click.option("--generated-kind", default="broadleaf", show_default=True)
@click.option("--quality", type=click.Choice(["draft", "default", "high"]), default="default",
              show_default=True)
@click.option("--timeout", type=float, default=1800.0, show_default=True, help="Seconds per plant.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Write JSON here.")
@click.option("--doc", type=click.Path(dir_okay=False), default=str(REPO / "docs" / "benchmarks-bake.md"),
              show_default=True, help="Markdown report to write ('' for none).")
@click.option("--bake-args", default="", help="Extra `plantbake bake` flags, e.g. '--per-vertex'.")
@click.option("--from-json", type=click.Path(dir_okay=False), default=None,
              help="Rebuild the table and report from an earlier --json-out instead of baking.")
@click.option("--keep", type=click.Path(file_okay=False), default=None,
              help="Keep the baked assets in this folder (default: a temporary folder).")
@click.option("--against", type=click.Path(file_okay=False, exists=True), default=None,
              help="Another source checkout (e.g. a `git worktree` of an older commit): bake every "
                   "plant with both trees, alternating, and print per-stage ratios.")
@click.option("--against-bake-args", default=None,
              help="With --against: the other tree's `plantbake bake` flags (default: --bake-args), "
                   "e.g. a settings file that the older tree understands.")
@click.option("--repeats", type=int, default=2, show_default=True,
              help="With --against: bakes per tree and plant (the fastest of each is compared).")
def cmd(library, plants_dir, only, generated_size, generated_kind, quality, timeout, json_out, doc, bake_args,
        from_json, keep, against, against_bake_args, repeats):
    """Per-stage seconds and peak memory of `plantbake bake` for real and generated plants."""
    if from_json:
        report = json.loads(Path(from_json).read_text())
        for r in report["rows"]:
            if r.get("exit_code") == 0:
                r["max_rss_mb"] = max(r["max_rss_mb"], *(c["peak_rss_mb"] for c in r["stages"].values()))
        lines = _table(report["rows"])
        click.echo("\n".join(lines))
        if json_out:
            Path(json_out).write_text(json.dumps(report, indent=2))
        if doc:
            _write_doc(Path(doc), report, lines)
        return
    inputs = library_plants(library_dir(plants_dir or library))
    if only:
        inputs = [p for p in inputs if any(o in p.name for o in only)]
    with tempfile.TemporaryDirectory(prefix="bench-bake-") as tmp:
        work = Path(keep) if keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if generated_size > 0:
            gen = work / "inputs" / f"generated_{generated_kind}_{generated_size // 1000}k.glb"
            gen.parent.mkdir(parents=True, exist_ok=True)
            click.echo(f"generating {gen.name} ...", err=True)
            write_example(generated_kind, gen, seed=0, size=generated_size)
            inputs.append(gen)
        if against:
            other_args = shlex.split(bake_args if against_bake_args is None else against_bake_args)
            _compare(inputs, work, quality, timeout, shlex.split(bake_args), Path(against).resolve(),
                     repeats, json_out, other_args)
            return
        rows = []
        for p in inputs:
            click.echo(f"baking {p.name} (quality {quality}) ...", err=True)
            row = _bake(p, work / "assets", quality, timeout, shlex.split(bake_args))
            click.echo(f"  {row['wall_s']:.1f} s, peak {row['max_rss_mb']:.0f} MB"
                       + (f", FAILED: {row.get('error')}" if row["exit_code"] else ""), err=True)
            rows.append(row)
    report = {"benchmark": "bake", "quality": quality, "bake_args": bake_args, "machine": {
        "cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "date": time.strftime("%Y-%m-%d %H:%M"), "rows": rows}
    lines = _table(rows)
    click.echo("\n".join(lines))
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=2))
    if doc:
        _write_doc(Path(doc), report, lines)


def _asset_bytes(row: dict) -> int:
    """Bytes of the asset folder a bake wrote (every file under it)."""
    return sum(f.stat().st_size for f in Path(row["asset_dir"]).rglob("*") if f.is_file())


def _compare(inputs: list[Path], work: Path, quality: str, timeout: float, extra: list[str], other: Path,
             repeats: int, json_out: str | None, other_extra: list[str]) -> None:
    """Each plant baked ``repeats`` times by this tree and by ``other``, alternating (so a change
    of load hits both alike); the fastest bake of each is compared stage by stage."""
    out = []
    for p in inputs:
        best: dict[str, dict] = {}
        for i in range(repeats):
            for side, tree, args in (("this", None, extra), ("against", other, other_extra)):
                click.echo(f"baking {p.name} with {tree or REPO} (round {i + 1}) ...", err=True)
                row = _bake(p.resolve(), (work / side / str(i)).resolve(), quality, timeout, args, tree)
                if row["exit_code"] != 0:
                    raise click.ClickException(f"{p}: bake with {tree or REPO} failed: {row.get('error')}")
                row["load_1min"] = os.getloadavg()[0]
                if side not in best or row["seconds_total"] < best[side]["seconds_total"]:
                    best[side] = row
        a, b = best["this"], best["against"]
        stages = [k for k in STAGES if k in a["stages"] or k in b["stages"]]
        stages += sorted(set(a["stages"]) - set(stages))
        cmp = {k: {"this_s": a["stages"].get(k, {}).get("seconds"), "against_s": b["stages"].get(k, {}).get("seconds"),
                   # the stage's CPU seconds (a tree whose manifest has them): load-proof work
                   "this_cpu_s": a["stages"].get(k, {}).get("cpu_seconds"),
                   "against_cpu_s": b["stages"].get(k, {}).get("cpu_seconds")}
               for k in stages}
        cmp["total"] = {"this_s": a["seconds_total"], "against_s": b["seconds_total"]}
        # the whole process (import and start-up included): wall and CPU (user + system) seconds
        cmp["process wall"] = {"this_s": a["wall_s"], "against_s": b["wall_s"]}
        cmp["process cpu"] = {"this_s": a.get("cpu_s"), "against_s": b.get("cpu_s")}
        for v in cmp.values():
            v["ratio"] = (v["this_s"] / v["against_s"]) if v["this_s"] is not None and v["against_s"] else None
        size = {k: _asset_bytes(r) for k, r in (("this", a), ("against", b))}
        out.append({"plant": p.name, "stages": cmp, "peak_mb": {"this": a["max_rss_mb"], "against": b["max_rss_mb"]},
                    "asset_bytes": size,
                    "billboards": {"this": a["statistics"]["billboards"], "against": b["statistics"]["billboards"]},
                    "load_1min": [a["load_1min"], b["load_1min"]]})
        click.echo(f"\n{p.name}: this tree ({REPO}) against {other}, fastest of {repeats} each")
        click.echo("| stage | this s | against s | ratio | this CPU s | against CPU s |\n|---|---|---|---|---|---|")
        for k, v in cmp.items():
            f = (lambda x: "-" if x is None else f"{x:.2f}")
            click.echo(f"| {k} | {f(v['this_s'])} | {f(v['against_s'])} | {f(v['ratio'])} | "
                       f"{f(v.get('this_cpu_s'))} | {f(v.get('against_cpu_s'))} |")
        click.echo(f"asset MB {size['this'] / 1e6:.1f} / {size['against'] / 1e6:.1f}; "
                   f"peak MB {a['max_rss_mb']:.0f} / {b['max_rss_mb']:.0f}; billboards "
                   f"{a['statistics']['billboards']} / {b['statistics']['billboards']}")
    if json_out:
        Path(json_out).write_text(json.dumps({"benchmark": "bake --against", "quality": quality, "against": str(other),
                                              "bake_args": extra, "against_bake_args": other_extra,
                                              "repeats": repeats, "rows": out}, indent=2))


def _write_doc(path: Path, report: dict, lines: list[str]) -> None:
    rows = report["rows"]
    ok = [r for r in rows if r.get("exit_code") == 0]
    text = [
        "# Bake benchmark: per-stage seconds and peak memory",
        "",
        f"`plantbake bench bake --quality {report['quality']}"
        + (f" --bake-args '{report['bake_args']}'" if report.get("bake_args") else "")
        + f"` on {report['date']}, "
        f"{report['machine']['cpus']} CPUs, Python {report['machine']['python']}. Each plant is baked "
        "by its own `plantbake bake` process. The CPU is shared with other work, so times are noisy.",
        "",
        *lines,
        "",
        "Per-stage peaks (below) are the bake process's resident high-water mark while the stage "
        "ran (`/proc/self/status` VmHWM, reset through `/proc/self/clear_refs` before each stage), "
        "so they include the artifacts earlier stages keep in memory. Peak MB above is the largest "
        "of them (the reset also resets the `ru_maxrss` that `wait4` reports, so that figure alone "
        "would only cover the last stage).",
        "",
        *_memory_table(rows),
        "",
        f"{len(ok)} of {len(rows)} plants baked; "
        f"{sum(1 for r in ok if not r['validation'])} assets validate with zero errors under all "
        "`pxr.UsdValidation` validators with every texture resolved.",
        "",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(text))
