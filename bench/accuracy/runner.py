"""Running the sweep of one plant: stages reused across settings, every row measured."""
from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import click
import numpy as np

from pipeline.errors import InputError
from bench.accuracy import plots as accuracy_plots
from bench.accuracy.card import translucent_card
from bench.accuracy.imaging import Imaging, image_errors, save_picture
from bench.accuracy.measure import PeakMeter, folder_bytes, interpolate_at, relative_rms, surface_points, timed
from bench.accuracy.pareto import image_error, image_error_name, pareto_front
from bench.accuracy.pathtraced import DEFAULT_SPP, SEEDS, PathtracedReference
from bench.accuracy.reference import _plain, load_or_make_reference
from bench.accuracy.report import markdown
from bench.accuracy.settings import (KNOBS, LIGHTINGS, REFERENCE, REFERENCE_BANDS, REFERENCE_BOUNCES,
                                     SURFACE_POINTS, TEXELS_BASE, Setting, preset_settings, sweep)
from pipeline.plan.effects import make_plan, QUALITY_PRESETS
from pipeline.transfer.stage import TransferSettings, compute_transfer, transfer_at_points
from pipeline.cluster.stage import ClusterSettings, cluster_plant, DEFAULT_EPSILON
from pipeline.bake.stage import BakeSettings, bake_textures
from pipeline.export.manifest import file_sha256
from pipeline.export.usd_asset import ExportSettings, export_asset
from renderer.scene import prototype_from_artifacts
from pipeline.cleanup.meshlab import cleanup_plant
from pipeline.load.dispatch import load_plant


class Bench:
    """Stages of one plant with reuse across settings."""

    def __init__(self, plant, sha: str, report_dir: Path, imaging: Imaging, reference: dict,
                 backend: str, log, pathtraced: PathtracedReference | None = None):
        self.plant, self.sha, self.dir, self.imaging, self.ref = plant, sha, report_dir, imaging, reference
        self.pathtraced = pathtraced
        self.backend, self.log = backend, log
        self.baseline: Setting | None = None
        self.meter = PeakMeter()
        self.transfers: dict[tuple, tuple] = {}
        self.clouds: dict[float, tuple] = {}
        self.rows: dict[tuple, dict] = {}
        self.points = surface_points(plant, SURFACE_POINTS)
        self.used = np.zeros(plant.n_vertices, bool)
        self.used[np.unique(plant.faces)] = True

    def plan(self, s: Setting):
        return make_plan(self.plant, None, "default", s.force())

    def transfer(self, s: Setting):
        k = s.transfer_key()
        if k not in self.transfers:
            ts = TransferSettings.from_plan(self.plan(s), backend=self.backend)
            tr, secs, mb = timed(self.meter, compute_transfer, self.plant, ts)
            self.transfers[k] = (tr, ts, secs, mb)
            return tr, ts, secs, mb, False
        return (*self.transfers[k], True)

    def cloud(self, s: Setting):
        k = (s.epsilon, s.max_angle, s.bark)
        if k not in self.clouds:
            cl, secs, mb = timed(self.meter, cluster_plant, self.plant,
                                 ClusterSettings(epsilon=s.epsilon, max_angle=s.max_angle, bark=s.bark))
            self.clouds[k] = (cl, secs, mb)
            return cl, secs, mb, False
        return (*self.clouds[k], True)

    def run(self, s: Setting) -> dict:
        if s.key() in self.rows:
            return self.rows[s.key()]

        load0 = os.getloadavg()[0]
        plan = self.plan(s)
        tr, ts, t_s, t_mb, t_reused = self.transfer(s)
        cl, c_s, c_mb, c_reused = self.cloud(s)
        bs = BakeSettings.from_plan(plan, target_texels=int(s.texels), per_texel=s.per_texel,
                                    transfer_settings=ts, sun_table=s.sun_table,
                                    min_texels_per_diameter=s.floor, sh_scale=s.sh_scale,
                                    sun_table_scale=s.sun_table_scale)
        baked, b_s, b_mb = timed(self.meter, bake_textures, self.plant, tr, cl, bs)
        tmp = self.dir / "assets" / f"tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            usda, e_s, e_mb = timed(self.meter, export_asset, self.plant, tr, cl, baked, plan,
                                    ExportSettings(name="bench_asset"), tmp)
            size = folder_bytes(tmp)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        # transfer errors
        ref = self.ref["coeffs"]
        err_v = relative_rms(tr.coeffs, ref, self.used)
        err_all = relative_rms(tr.coeffs, ref, self.used, kept_bands=False)
        pts, nrm, faces, bary = self.points
        if s.per_texel:
            at = transfer_at_points(self.plant, pts, nrm, ts, faces=faces, vertex_transfer=tr)
        else:
            at = interpolate_at(tr.coeffs, self.plant, faces, bary)
        err_p = relative_rms(at, self.ref["points_coeffs"])
        # image errors
        t0 = time.perf_counter()
        imgs = self.imaging.render_all(prototype_from_artifacts(self.plant, tr, cl, baked), "billboards")
        img = image_errors(imgs, self.ref["images"])
        pt = None
        if self.pathtraced is not None:
            proto = prototype_from_artifacts(self.plant, tr, cl, baked)
            pt = self.pathtraced.errors(self.imaging.render_all(proto, "billboards", linear=True))
        r_s = time.perf_counter() - t0
        if s == self.baseline:
            save_picture(imgs, self.ref["images"], self.dir / "compare_baseline.png")
        stages = {"transfer": {"seconds": t_s, "peak_rss_mb": t_mb, "reused": t_reused},
                  "cluster": {"seconds": c_s, "peak_rss_mb": c_mb, "reused": c_reused},
                  "bake": {"seconds": b_s, "peak_rss_mb": b_mb, "reused": False},
                  "export": {"seconds": e_s, "peak_rss_mb": e_mb, "reused": False}}
        row = {
            "setting": dataclasses.asdict(s), "label": s.label(), "stages": stages,
            "seconds_total": t_s + c_s + b_s + e_s,
            "peak_rss_mb": max(v["peak_rss_mb"] for v in stages.values()),
            "asset_bytes": size, "billboards": len(cl.billboards),
            "rays": int(tr.stats.get("rays", 0)), "coefficients": int(tr.coeffs.shape[-1]),
            "transfer_shape": list(tr.coeffs.shape),
            "atlas_texels": int(baked.stats.get("atlas_texels", 0)),
            # what the bake's "auto" rules decided for this setting's cloud and texels
            "sun_table_baked": bool(baked.stats.get("sun_table")), "relief_kept": bool(baked.stats.get("relief")),
            "relief_slab_texels": baked.stats.get("relief_slab_texels"),
            "transfer_rel_rms": err_v, "transfer_rel_rms_points": err_p,
            "transfer_rel_rms_all_bands": err_all,
            "flip": img["overall"]["flip_plant"], "flip_image": img["overall"]["flip_mean"],
            "psnr_db": img["overall"]["psnr_plant_db"], "psnr_image_db": img["overall"]["psnr_db"],
            "image_by_lighting": img["by_lighting"], "image_per_view": img["per_view"],
            "seconds_compare": r_s, "load_average": [load0, os.getloadavg()[0]],
        }
        if pt is not None:
            row.update({f"{k}_pathtraced": v for k, v in pt["overall"].items()})
            row["image_pathtraced_per_view"] = pt["per_view"]
        self.rows[s.key()] = row
        ptxt = f"FLIP vs path tracer {row['flip_pathtraced']:.4f}  " if pt is not None else ""
        self.log(f"  {s.label():50s} {row['seconds_total']:7.1f} s  transfer {err_v:.4f}  {ptxt}"
                 f"FLIP {row['flip']:.4f}  PSNR {row['psnr_db']:.1f} dB  {size / 1e6:.1f} MB")
        return row




def run_bench(input_path: Path, report_dir: Path, quick: bool = False, knobs: list[str] | None = None,
              reference_samples: int | None = None, size: int = 256, views: int = 4,
              texels_base: int | None = None, backend: str = "opencl", plots: bool = True,
              log=None, base: dict | None = None, pathtraced_spp: int = DEFAULT_SPP) -> dict:
    """The whole benchmark of one plant; returns the report dict (also written to disk).
    ``pathtraced_spp`` > 0: every setting is also measured against the path-traced original
    (bench/accuracy/pathtraced.py) at that many samples per pixel and seed."""
    log = log or (lambda m: click.echo(m, err=True))
    mode = "quick" if quick else "full"
    # --quick leaves the presets out unless asked for: 'high' (per-texel, 4096 samples) alone
    # would take longer than the rest of the quick sweep
    knobs = list(knobs or (KNOBS if not quick else [k for k in KNOBS if k != "presets"]))
    input_path = Path(input_path)
    if not input_path.is_file():
        raise InputError("input file not found", input_path)
    report_dir = Path(report_dir)
    if report_dir.exists() and not report_dir.is_dir():
        raise InputError("report path exists and is not a folder", report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    load_start = os.getloadavg()
    meter = PeakMeter()
    sha = file_sha256(input_path)
    raw, l_s, l_mb = timed(meter, load_plant, input_path)
    raw.source = raw.source or input_path
    plant, cu_s, cu_mb = timed(meter, cleanup_plant, raw)
    if plant.n_faces == 0:
        raise InputError("no faces left after cleanup: nothing to measure", input_path)
    log(f"{input_path.name}: {plant.n_faces} triangles, {plant.n_vertices} vertices "
        f"(load {l_s:.1f} s, cleanup {cu_s:.1f} s); load average {load_start[0]:.1f}")
    plan = make_plan(plant, None, "default", {"per_texel": False})
    baseline = Setting(int(plan.samples), int(plan.bands), int(plan.bounces) if plan.interreflection else 0,
                       bool(plan.two_sided), float(DEFAULT_EPSILON),
                       int(texels_base or TEXELS_BASE[mode]), False,
                       covered_density=int(plan.covered_density))
    if base:
        baseline = dataclasses.replace(baseline, **base)
    ref_samples = int(reference_samples or REFERENCE[mode])
    imaging = Imaging(plant, size, views)
    reference = load_or_make_reference(plant, plan, sha, ref_samples, imaging,
                                       report_dir / "reference", log)
    presets = preset_settings(plant, baseline)
    pathtraced = (PathtracedReference(plant, imaging, pathtraced_spp, report_dir / "reference" / "pathtraced", log)
                  if pathtraced_spp > 0 else None)
    bench = Bench(plant, sha, report_dir, imaging, reference, backend, log, pathtraced)
    bench.baseline = baseline
    entries = sweep(baseline, mode, knobs, presets)
    log(f"{len(entries)} settings, {len({s.key() for _, _, s in entries})} distinct; baseline {baseline.label()}")
    sweep_rows = []
    for knob, value, s in entries:
        row = bench.run(s)
        sweep_rows.append({"knob": knob, "value": value, "baseline": s == baseline, **row})
    log("translucent card: bands 2..5 against 8")
    card = translucent_card(samples=1024 if quick else 4096)
    by_knob: dict[str, list[dict]] = {}
    for r in sweep_rows:
        by_knob.setdefault(r["knob"], []).append(r)
    fronts = {k: [rows[i]["value"] for i in pareto_front([(r["seconds_total"], image_error(r)) for r in rows])]
              for k, rows in by_knob.items()}
    distinct = list(bench.rows.values())
    gfront = pareto_front([(r["seconds_total"], image_error(r)) for r in distinct])
    report = {
        "plant": {"input": str(input_path), "name": input_path.name, "sha256": sha,
                  "triangles": plant.n_faces, "vertices": plant.n_vertices,
                  "diameter_m": plant.bounding_sphere_diameter(),
                  "translucent": bool(plan.translucency), "two_sided": bool(plan.two_sided)},
        "mode": mode,
        "machine": {"platform": platform.platform(), "python": sys.version.split()[0],
                    "cpus": os.cpu_count(), "load_average_start": list(load_start),
                    "load_average_end": list(os.getloadavg()),
                    "note": "shared CPU: timings are noisy; ratios within one run are what to compare"},
        "once": {"load": {"seconds": l_s, "peak_rss_mb": l_mb}, "cleanup": {"seconds": cu_s, "peak_rss_mb": cu_mb}},
        "baseline": dataclasses.asdict(baseline),
        "reference": {"samples": ref_samples, "bands": REFERENCE_BANDS, "bounces": REFERENCE_BOUNCES,
                      "seed": 7, "cached": reference["cached"], "seconds": reference["meta"]["seconds"],
                      "file": Path(reference["path"]).name,
                      "pathtraced": None if pathtraced is None else {
                          "spp": pathtraced.spp, "seeds": list(SEEDS), "seconds": pathtraced.seconds,
                          "renderer": "mitsuba llvm_ad_rgb (renderer/pathtrace)"}},
        "imaging": {"size": [size, size], "views": [c.spec for c in imaging.cameras],
                    "lightings": [x[0] for x in LIGHTINGS],
                    "metric": "FLIP (LDR, 67 ppd) and PSNR over the plant's pixels, tone-mapped sRGB; "
                              "billboards of the setting vs the original mesh with the reference transfer"},
        "quality_presets": {k: dict(v) for k, v in QUALITY_PRESETS.items()},
        "presets": {k: dataclasses.asdict(v) for k, v in presets.items()},
        "sweep": sweep_rows,
        "pareto": {"per_knob": fronts, "all": [distinct[i]["label"] for i in gfront],
                   "error": image_error_name(distinct)},
        "translucent_card": card,
        "seconds_bench": time.perf_counter() - t_all,
    }
    images = []
    if plots:
        images = accuracy_plots.write_plots(report, report_dir)
    report["plots"] = [p.name for p in images]
    report["pictures"] = ["compare_baseline.png"] if (report_dir / "compare_baseline.png").is_file() else []
    report["seconds_bench"] = time.perf_counter() - t_all
    (report_dir / "report.json").write_text(json.dumps(_plain(report), indent=1))
    (report_dir / "report.md").write_text(markdown(report))
    return report
