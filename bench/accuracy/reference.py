"""The converged transfer reference of one plant (per vertex, at surface points, its images),
cached per plant and settings."""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np

from bench.accuracy.imaging import Imaging
from bench.accuracy.measure import surface_points
from bench.accuracy.settings import LIGHTINGS, REFERENCE_BANDS, REFERENCE_BOUNCES, SURFACE_POINTS
from pipeline.model import BakedTextures, BillboardCloud
from pipeline.transfer.stage import TransferSettings, compute_transfer, transfer_at_points
from renderer.scene import prototype_from_artifacts


def _empty_cloud_baked(transfer):
    s, k = transfer.coeffs.shape[1:3]
    return (BillboardCloud([], np.zeros(0, np.int32), None, 0.0),
            BakedTextures([], [], 1.0, int(transfer.bands), int(s), int(k), 1))


# ----------------------------------------------------------------------------------------------
# the reference (cached per plant)


def reference_settings(plan, samples: int):
    """The converged transfer: ``samples`` rays per leaf vertex, spread over the plan's covered
    points per vertex (so its per-vertex fit is the baseline's own; settings with another
    density differ from it per vertex by their fit too: compare those at the surface points)."""
    density = int(plan.covered_density)
    return TransferSettings.from_plan(plan, samples=max(1, int(samples) // density), bands=REFERENCE_BANDS,
                                      bounces=REFERENCE_BOUNCES, interreflection=True,
                                      two_sided=True, seed=7, covered_density=density)


def load_or_make_reference(plant, plan, sha: str, samples: int, imaging: Imaging, cache: Path,
                           log) -> dict:
    """Reference transfer (per vertex and at surface points) and images, cached as .npz."""

    ts = reference_settings(plan, samples)
    key = json.dumps({"sha": sha, "samples": samples, "bands": ts.bands, "bounces": ts.bounces,
                      "covered_density": ts.covered_density,
                      "effects": ts.effects(), "seed": ts.seed, "points": SURFACE_POINTS,
                      "size": imaging.size, "views": len(imaging.cameras),
                      "lightings": [x[0] for x in LIGHTINGS], "v": 1}, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    path = cache / f"reference-{sha[:12]}-{digest}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            images = {(lab, int(v)): z[f"img_{i}"] for i, (lab, v) in enumerate(meta["image_keys"])}
            log(f"reference: cached {path.name} ({meta['seconds']:.0f} s when computed)")
            return {"coeffs": z["coeffs"], "points_coeffs": z["points_coeffs"], "images": images,
                    "meta": meta, "path": str(path), "cached": True}
    log(f"reference: {samples} samples, {ts.bands} bands, {ts.bounces} bounces (computed once, cached)")
    t0 = time.perf_counter()
    tr = compute_transfer(plant, ts)
    t_vertex = time.perf_counter() - t0
    pts, nrm, faces, _ = surface_points(plant, SURFACE_POINTS)
    at = transfer_at_points(plant, pts, nrm, ts, faces=faces, vertex_transfer=tr)
    cloud, baked = _empty_cloud_baked(tr)
    images = imaging.render_all(prototype_from_artifacts(plant, tr, cloud, baked), "original")
    seconds = time.perf_counter() - t0
    keys = list(images)
    meta = {"key": json.loads(key), "seconds": seconds, "seconds_vertex_transfer": t_vertex,
            "image_keys": [[k[0], k[1]] for k in keys], "stats": _plain(tr.stats)}
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez_compressed(tmp, coeffs=tr.coeffs, points_coeffs=at, meta=np.array(json.dumps(meta)),
                        **{f"img_{i}": images[k] for i, k in enumerate(keys)})
    tmp.replace(path)
    return {"coeffs": tr.coeffs, "points_coeffs": at, "images": images, "meta": meta,
            "path": str(path), "cached": False}


def _plain(d):
    return json.loads(json.dumps(d, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
