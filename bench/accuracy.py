"""``plantbake bench accuracy INPUT -o REPORT_DIR [--quick]``: what accuracy costs in time.

Sweeps one knob at a time with the others at the baseline (quality 'default', per-vertex):
samples per point, SH bands, billboard error epsilon, texel density, per-vertex against
per-texel transfer, interreflection bounces, one- against two-sided transfer, and the quality
presets of ``pipeline.plan.QUALITY_PRESETS`` as whole combinations. For every setting:

* seconds and peak RSS of each stage it needs (transfer, cluster, bake, export; load and
  cleanup run once per plant), asset size on disk (the exported folder);
* transfer error: relative RMS of the per-vertex SH transfer against a converged reference
  (``--reference-samples`` rays, 6 bands, 3 bounces, two-sided, another seed), bands beyond the
  setting's counted as error (Parseval: the L2 error of the transfer function on the sphere);
  and the same at random points on the leaves, where the bake uses the transfer (per-vertex:
  interpolated from the vertices; per-texel: computed at the points);
* image error: FLIP mean and PSNR over the plant's pixels, billboard LoD of the setting against
  the original mesh lit with the *reference* transfer (so the figure holds every error of the
  setting, not only the billboarding), three lightings x four orbit views, the renderer's
  cameras, lighting and metrics (``renderer.compare``).

Work is reused: a transfer is computed once per distinct (samples, bands, bounces, sides), a
cloud once per epsilon; the reference (transfer, surface points, images) is cached in
``REPORT_DIR/reference/`` per plant and settings. The translucent-card experiment measures the
SH-band finding of NOTES.md: a two-sided leaf with transmittance ~ reflectance relit by a light
moving from its front to its back, at 2..5 bands against 8 bands and the exact response.

Writes ``REPORT_DIR/report.md``, ``report.json`` and PNG plots (bench/accuracy_plots.py).
Timings are wall seconds on a shared machine: the load average is recorded with each setting.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click
import numpy as np

from pipeline.errors import InputError, SettingsError

KNOBS = ("samples", "bands", "epsilon", "texels", "per_texel", "bounces", "two_sided", "presets")

# Values swept per knob (the baseline's own value is always included).
SWEEP_FULL: dict[str, list] = {
    "samples": [64, 256, 1024, 4096, 16384],
    "bands": [2, 3, 4, 5],
    "epsilon": [0.005, 0.01, 0.02, 0.04, 0.08],
    "texels": [1 << 15, 1 << 17, 1 << 19, 1 << 21],
    "per_texel": [False, True],
    "bounces": [0, 1, 2, 3],
    "two_sided": [True, False],
}
SWEEP_QUICK: dict[str, list] = {
    "samples": [64, 256, 1024],
    "bands": [2, 3, 4],
    "epsilon": [0.01, 0.02, 0.04],
    "texels": [1 << 13, 1 << 17],
    "per_texel": [False, True],
    "bounces": [0, 1, 2],
    "two_sided": [True, False],
}
TEXELS_BASE = {"full": 1 << 18, "quick": 1 << 15}
REFERENCE = {"full": 32768, "quick": 4096}
REFERENCE_BANDS = 6
REFERENCE_BOUNCES = 3
LIGHTINGS = (("07:00 clear", "07:00", "clear"), ("12:00 clear", "12:00", "clear"),
             ("15:00 overcast", "15:00", "overcast"))
VIEW_AZIMUTHS = (0.0, 90.0, 180.0, 270.0)
VIEW_ELEVATION = 20.0
SURFACE_POINTS = 1500


@dataclass(frozen=True)
class Setting:
    """One point of the sweep. texels = target billboard texels of the bake (BakeSettings)."""

    samples: int
    bands: int
    bounces: int
    two_sided: bool
    epsilon: float
    texels: int
    per_texel: bool

    def transfer_key(self) -> tuple:
        return (self.samples, self.bands, self.bounces, self.two_sided)

    def key(self) -> tuple:
        return dataclasses.astuple(self)

    def force(self) -> dict:
        return {"samples": self.samples, "bands": self.bands, "bounces": self.bounces,
                "two_sided": self.two_sided, "per_texel": self.per_texel}

    def label(self) -> str:
        return (f"s{self.samples} b{self.bands} r{self.bounces} {'2s' if self.two_sided else '1s'} "
                f"e{self.epsilon:g} t{self.texels} {'texel' if self.per_texel else 'vertex'}")


def _knob_value(s: Setting, knob: str):
    return {"samples": s.samples, "bands": s.bands, "epsilon": s.epsilon, "texels": s.texels,
            "per_texel": s.per_texel, "bounces": s.bounces, "two_sided": s.two_sided}[knob]


def sweep(baseline: Setting, mode: str, knobs: list[str], presets: dict[str, Setting]) -> list[tuple[str, Any, Setting]]:
    """(knob, value, setting) for each knob, the others at the baseline."""
    table = SWEEP_QUICK if mode == "quick" else SWEEP_FULL
    out = []
    for knob in knobs:
        if knob == "presets":
            out += [("presets", name, s) for name, s in presets.items()]
            continue
        values = list(table[knob])
        base_v = _knob_value(baseline, knob)
        if base_v not in values:
            values.append(base_v)
        values = sorted(values, key=lambda v: (float(v), str(v)))
        for v in values:
            out.append((knob, v, dataclasses.replace(baseline, **{knob: v})))
    return out


# ----------------------------------------------------------------------------------------------
# measurement helpers


class PeakMeter:
    """Peak RSS (MB) while a block runs: VmHWM after a clear_refs reset (as pipeline.job)."""

    def __init__(self) -> None:
        self.resettable = True

    def reset(self) -> None:
        try:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
        except OSError:
            self.resettable = False

    @staticmethod
    def peak_mb() -> float:
        try:
            with open("/proc/self/status") as fh:
                for line in fh:
                    if line.startswith("VmHWM:"):
                        return float(line.split()[1]) / 1024.0
        except OSError:
            pass
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(meter: PeakMeter, fn, *args, **kwargs):
    """(result, seconds, peak MB) of fn(*args, **kwargs)."""
    meter.reset()
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0, meter.peak_mb()


def folder_bytes(path: Path) -> int:
    return int(sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file()))


def _pad(coeffs: np.ndarray, sides: int, channels: int, c: int) -> np.ndarray:
    """(V, S, K, C) -> (V, sides, channels, c): one side serves both, one channel all three,
    missing bands are zero (what a renderer reconstructs from this transfer)."""
    x = np.asarray(coeffs, np.float64)
    if x.shape[1] < sides:
        x = np.repeat(x[:, :1], sides, axis=1)
    if x.shape[2] < channels:
        x = np.repeat(x[:, :, :1], channels, axis=2)
    out = np.zeros(x.shape[:3] + (c,))
    k = min(c, x.shape[3])
    out[..., :k] = x[..., :k]
    return out


def relative_rms(coeffs: np.ndarray, reference: np.ndarray, rows: np.ndarray | None = None,
                 kept_bands: bool = True) -> float:
    """sqrt(sum |T - R|^2 / sum |R|^2) over rows (vertices or points), sides, channels and SH
    coefficients, T padded to R's shape (``_pad``). kept_bands: only the coefficients T has (the
    error a sky of T's bands can see); else all of R's, the missing bands counting as error
    (Parseval: the L2 error of the transfer function over the sphere)."""
    r = np.asarray(reference, np.float64)
    t = _pad(coeffs, r.shape[1], r.shape[2], r.shape[3])
    if kept_bands:
        c = min(np.asarray(coeffs).shape[-1], r.shape[-1])
        t, r = t[..., :c], r[..., :c]
    if rows is not None:
        t, r = t[rows], r[rows]
    den = float(np.sum(r * r))
    return float(math.sqrt(float(np.sum((t - r) ** 2)) / den)) if den > 0 else float("nan")


def surface_points(plant, n: int, seed: int = 0):
    """n random points on the leaf faces (all faces when there are none), area-weighted:
    (points (n,3), face normals (n,3), faces (n,), barycentrics (n,3))."""
    rng = np.random.default_rng(seed)
    area = plant.face_areas()
    leaf = plant.is_leaf_face()
    w = area * (leaf if leaf.any() else 1.0)
    f = rng.choice(plant.n_faces, size=n, p=w / w.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    bary = np.stack([1 - u - v, u, v], axis=1)
    corners = plant.positions[plant.faces[f]]
    pts = np.einsum("nk,nkd->nd", bary, corners)
    return pts, plant.face_normals()[f], f.astype(np.int64), bary


def interpolate_at(coeffs: np.ndarray, plant, faces: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Per-vertex transfer interpolated at points (the bake's per-vertex way): (N, S, K, C)."""
    c = np.asarray(coeffs, np.float64)[plant.faces[faces]]  # (N, 3, S, K, C)
    return np.einsum("nk,nk...->n...", bary, c)


# ----------------------------------------------------------------------------------------------
# rendering: reference images and the billboard renders of a setting


class Imaging:
    """The renderer, lightings and fixed cameras of one plant (cameras from the plant's own
    bounds, so every setting is seen by exactly the same cameras)."""

    def __init__(self, plant, size: int, views: int):
        from renderer.camera import orbit_camera
        from renderer.lights import LightingOptions, resolve_lighting
        from renderer.render import Renderer

        self.renderer = Renderer()
        self.size = size
        self.lightings = {label: resolve_lighting({}, LightingOptions(time=t, weather=w))
                          for label, t, w in LIGHTINGS}
        bounds = plant.bounds()
        pad = 0.05 * (bounds[1] - bounds[0]).max()
        wide = np.stack([bounds[0] - pad, bounds[1] + pad])
        az = [VIEW_AZIMUTHS[i % len(VIEW_AZIMUTHS)] + 45.0 * (i // len(VIEW_AZIMUTHS)) for i in range(views)]
        self.cameras = [orbit_camera(bounds, a, VIEW_ELEVATION, 1.05, 40.0, 1.0, wide) for a in az]

    def render_all(self, proto, lod: str) -> dict[tuple[str, int], np.ndarray]:
        """(label, view) -> (H, W, 4) uint8 sRGB image (alpha = coverage)."""
        from renderer.render import RenderSettings
        from renderer.scene import single_asset_scene

        sc = single_asset_scene(proto)
        st = RenderSettings(self.size, self.size, lod=lod)
        out = {}
        for label, lt in self.lightings.items():
            for vi, cam in enumerate(self.cameras):
                out[(label, vi)] = self.renderer.render(sc, lt, cam, st).image
        self.renderer.release()
        return out


def image_errors(test: dict, reference: dict) -> dict:
    """FLIP and PSNR (renderer.compare) per (lighting, view) and their means, over the plant's
    pixels (union of both coverages) and the whole image."""
    from renderer.compare import flip, psnr

    per = []
    for key, ref in reference.items():
        a = ref[..., :3].astype(np.float32) / 255
        b = test[key][..., :3].astype(np.float32) / 255
        err, mean = flip(a, b)
        mask = (ref[..., 3] > 2) | (test[key][..., 3] > 2)
        per.append({"lighting": key[0], "view": key[1], "flip_mean": mean,
                    "flip_plant": float(err[mask].mean()) if mask.any() else 0.0,
                    "psnr_db": psnr(a, b), "psnr_plant_db": psnr(a, b, mask) if mask.any() else float("inf"),
                    "coverage_ref": float((ref[..., 3] > 127).mean()),
                    "coverage_test": float((test[key][..., 3] > 127).mean())})
    keys = ("flip_mean", "flip_plant", "psnr_db", "psnr_plant_db")
    overall = {k: float(np.mean([p[k] for p in per if np.isfinite(p[k])] or [float("inf")])) for k in keys}
    by_light = {}
    for label in dict.fromkeys(p["lighting"] for p in per):
        sel = [p for p in per if p["lighting"] == label]
        by_light[label] = {k: float(np.mean([p[k] for p in sel if np.isfinite(p[k])] or [float("inf")])) for k in keys}
    return {"overall": overall, "by_lighting": by_light, "per_view": per}


def save_picture(test: dict, reference: dict, path: Path) -> Path:
    """One row per (lighting, view): reference original | billboards | FLIP error (grey)."""
    from PIL import Image

    from renderer.compare import flip

    rows = []
    for key, ref in reference.items():
        a = ref[..., :3].astype(np.float32) / 255
        b = test[key][..., :3].astype(np.float32) / 255
        err, _ = flip(a, b)
        e = np.repeat((np.clip(err, 0, 1) * 255).astype(np.uint8)[..., None], 3, axis=2)
        rows.append(np.concatenate([ref[..., :3], test[key][..., :3], e], axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)
    return path


def _empty_cloud_baked(transfer):
    from pipeline.model import BakedTextures, BillboardCloud

    s, k = transfer.coeffs.shape[1:3]
    return (BillboardCloud([], np.zeros(0, np.int32), None, 0.0),
            BakedTextures([], [], 1.0, int(transfer.bands), int(s), int(k), 1))


# ----------------------------------------------------------------------------------------------
# the reference (cached per plant)


def reference_settings(plan, samples: int):
    from pipeline.transfer.stage import TransferSettings

    return TransferSettings.from_plan(plan, samples=int(samples), bands=REFERENCE_BANDS,
                                      bounces=REFERENCE_BOUNCES, interreflection=True,
                                      two_sided=True, seed=7)


def load_or_make_reference(plant, plan, sha: str, samples: int, imaging: Imaging, cache: Path,
                           log) -> dict:
    """Reference transfer (per vertex and at surface points) and images, cached as .npz."""
    from pipeline.model import Transfer
    from pipeline.transfer.stage import compute_transfer, transfer_at_points
    from renderer.scene import prototype_from_artifacts

    ts = reference_settings(plan, samples)
    key = json.dumps({"sha": sha, "samples": samples, "bands": ts.bands, "bounces": ts.bounces,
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


# ----------------------------------------------------------------------------------------------
# the translucent card (NOTES.md: 2 bands cannot express a leaf that transmits ~ as it reflects)


def translucent_card(bands_list=(2, 3, 4, 5), ref_bands: int = 8, samples: int = 4096,
                     angles: int = 91) -> dict:
    """One two-sided leaf card (default leaf material, transmittance ~ reflectance) in the XY
    plane, normal +Z, relit by a directional light at angle theta from +n (0 = front lit, 180 =
    back lit), through the pipeline's own transfer. Response = the transfer reconstructed in the
    light direction (the renderer's sun term); per band count, the relative RMS over theta
    (sin-weighted: the whole sphere) against the reference bands and against the exact
    (max(0,cos) + r max(0,-cos)) / pi, and the front response at normal vs grazing light."""
    from pipeline import sh
    from pipeline.model import DEFAULT_LEAF_REFLECTANCE, DEFAULT_LEAF_TRANSMITTANCE, Material, Plant
    from pipeline.transfer.stage import TransferSettings, compute_transfer

    rho = np.array(DEFAULT_LEAF_REFLECTANCE, np.float32)
    tau = np.array(DEFAULT_LEAF_TRANSMITTANCE, np.float32)
    mat = Material("leaf", role="leaf", double_sided=True, reflectance=rho, transmittance=tau)
    pos = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0]], np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    uvs = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], np.float32)
    card = Plant("card", pos, faces, uvs, np.zeros(2, np.int32), [mat],
                 double_sided=np.ones(2, bool), leaf_id=np.zeros(2, np.int32))
    theta = np.linspace(0.0, np.pi, angles)
    dirs = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    ratio = (tau / rho).astype(np.float64)
    cos = np.cos(theta)[:, None]
    exact_front = (np.maximum(cos, 0) + ratio[None] * np.maximum(-cos, 0)) / np.pi
    exact_back = (np.maximum(-cos, 0) + ratio[None] * np.maximum(cos, 0)) / np.pi
    w = np.sin(theta) + 1e-12

    def response(b, s):
        t0 = time.perf_counter()
        tr = compute_transfer(card, TransferSettings(samples=s, bands=b, translucency=True,
                                                     two_sided=True, bounces=0, seed=3))
        secs = time.perf_counter() - t0
        c = np.asarray(tr.coeffs, np.float64).mean(0)  # (S, K, C): the 4 corners agree
        if c.shape[1] == 1:
            c = np.repeat(c, 3, axis=1)
        y = sh.sh_basis(dirs, b)  # (A, C)
        return np.einsum("ac,skc->sak", y, c), secs  # (S, A, K)

    ref, _ = response(ref_bands, samples * 4)

    def rel(x, r):
        ww = w[None, :, None]  # x, r: (sides, angles, channels)
        return float(np.sqrt(np.sum(ww * (x - r) ** 2) / np.sum(ww * r ** 2)))

    rows = []
    curves = {"theta_deg": np.degrees(theta).tolist(), "exact_front_green": exact_front[:, 1].tolist(),
              "exact_back_green": exact_back[:, 1].tolist(),
              f"bands_{ref_bands}_front_green": ref[0, :, 1].tolist(),
              f"bands_{ref_bands}_back_green": ref[1, :, 1].tolist()}
    i90 = int(np.argmin(np.abs(theta - np.pi / 2)))
    for b in list(bands_list) + [ref_bands]:
        r, secs = (ref, 0.0) if b == ref_bands else response(b, samples)
        front, back = r[0], r[1]
        rows.append({
            "bands": b, "coefficients": b * b, "seconds": secs,
            "rel_rms_vs_reference": rel(r, ref),
            "rel_rms_vs_exact": rel(r, np.stack([exact_front, exact_back])),
            # green: transmittance/reflectance ~ 1.08, the case NOTES.md names
            "front_normal_green": float(front[0, 1]), "front_grazing_green": float(front[i90, 1]),
            "front_backlit_green": float(front[-1, 1]),
            "directional_swing_green": float((front[:, 1].max() - front[:, 1].min()) /
                                             (exact_front[:, 1].max() - exact_front[:, 1].min())),
        })
        curves[f"bands_{b}_front_green"] = front[:, 1].tolist()
        curves[f"bands_{b}_back_green"] = back[:, 1].tolist()
    return {"ratio_transmit_reflect": ratio.tolist(), "samples": samples, "reference_bands": ref_bands,
            "exact_front_normal_green": float(exact_front[0, 1]),
            "exact_front_grazing_green": float(exact_front[i90, 1]),
            "exact_front_backlit_green": float(exact_front[-1, 1]),
            "rows": rows, "curves": curves}


# ----------------------------------------------------------------------------------------------
# the sweep


class Bench:
    """Stages of one plant with reuse across settings."""

    def __init__(self, plant, sha: str, report_dir: Path, imaging: Imaging, reference: dict,
                 backend: str, log):
        self.plant, self.sha, self.dir, self.imaging, self.ref = plant, sha, report_dir, imaging, reference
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
        from pipeline.plan.effects import make_plan

        return make_plan(self.plant, None, "default", s.force())

    def transfer(self, s: Setting):
        from pipeline.transfer.stage import TransferSettings, compute_transfer

        k = s.transfer_key()
        if k not in self.transfers:
            ts = TransferSettings.from_plan(self.plan(s), backend=self.backend)
            tr, secs, mb = timed(self.meter, compute_transfer, self.plant, ts)
            self.transfers[k] = (tr, ts, secs, mb)
            return tr, ts, secs, mb, False
        return (*self.transfers[k], True)

    def cloud(self, s: Setting):
        from pipeline.cluster.stage import ClusterSettings, cluster_plant

        if s.epsilon not in self.clouds:
            cl, secs, mb = timed(self.meter, cluster_plant, self.plant, ClusterSettings(epsilon=s.epsilon))
            self.clouds[s.epsilon] = (cl, secs, mb)
            return cl, secs, mb, False
        return (*self.clouds[s.epsilon], True)

    def run(self, s: Setting) -> dict:
        if s.key() in self.rows:
            return self.rows[s.key()]
        from pipeline.bake.stage import BakeSettings, bake_textures
        from pipeline.export.usd_asset import ExportSettings, export_asset
        from pipeline.transfer.stage import transfer_at_points
        from renderer.scene import prototype_from_artifacts

        load0 = os.getloadavg()[0]
        plan = self.plan(s)
        tr, ts, t_s, t_mb, t_reused = self.transfer(s)
        cl, c_s, c_mb, c_reused = self.cloud(s)
        bs = BakeSettings.from_plan(plan, target_texels=int(s.texels), per_texel=s.per_texel,
                                    transfer_settings=ts)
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
            "transfer_rel_rms": err_v, "transfer_rel_rms_points": err_p,
            "transfer_rel_rms_all_bands": err_all,
            "flip": img["overall"]["flip_plant"], "flip_image": img["overall"]["flip_mean"],
            "psnr_db": img["overall"]["psnr_plant_db"], "psnr_image_db": img["overall"]["psnr_db"],
            "image_by_lighting": img["by_lighting"], "image_per_view": img["per_view"],
            "seconds_compare": r_s, "load_average": [load0, os.getloadavg()[0]],
        }
        self.rows[s.key()] = row
        self.log(f"  {s.label():50s} {row['seconds_total']:7.1f} s  transfer {err_v:.4f}  "
                 f"FLIP {row['flip']:.4f}  PSNR {row['psnr_db']:.1f} dB  {size / 1e6:.1f} MB")
        return row


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (time, error) no other point beats in both (lower is better),
    sorted by time."""
    idx = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in idx:
        e = points[i][1]
        if np.isfinite(e) and e < best:
            front.append(i)
            best = e
    return front


def preset_settings(plant, baseline: Setting) -> dict[str, Setting]:
    """The quality presets of pipeline.plan.effects as sweep settings (the plan's rules applied: e.g.
    translucent leaves get >= 3 bands; per_texel as the preset says)."""
    from pipeline.plan.effects import QUALITY_PRESETS, make_plan

    out = {}
    for name, preset in QUALITY_PRESETS.items():
        p = make_plan(plant, None, name, {"per_texel": bool(preset["per_texel"])})
        out[name] = Setting(int(p.samples), int(p.bands), int(p.bounces) if p.interreflection else 0,
                            bool(p.two_sided), baseline.epsilon, baseline.texels, bool(p.per_texel))
    return out


def run_bench(input_path: Path, report_dir: Path, quick: bool = False, knobs: list[str] | None = None,
              reference_samples: int | None = None, size: int = 256, views: int = 4,
              texels_base: int | None = None, backend: str = "opencl", plots: bool = True,
              log=None, base: dict | None = None) -> dict:
    """The whole benchmark of one plant; returns the report dict (also written to disk)."""
    from pipeline.cleanup.meshlab import cleanup_plant
    from pipeline.cluster.stage import DEFAULT_EPSILON
    from pipeline.export.usd_asset import file_sha256
    from pipeline.load.dispatch import load_plant
    from pipeline.plan.effects import QUALITY_PRESETS, make_plan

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
                       int(texels_base or TEXELS_BASE[mode]), False)
    if base:
        baseline = dataclasses.replace(baseline, **base)
    ref_samples = int(reference_samples or REFERENCE[mode])
    imaging = Imaging(plant, size, views)
    reference = load_or_make_reference(plant, plan, sha, ref_samples, imaging,
                                       report_dir / "reference", log)
    presets = preset_settings(plant, baseline)
    bench = Bench(plant, sha, report_dir, imaging, reference, backend, log)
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
    fronts = {k: [rows[i]["value"] for i in pareto_front([(r["seconds_total"], r["flip"]) for r in rows])]
              for k, rows in by_knob.items()}
    distinct = list(bench.rows.values())
    gfront = pareto_front([(r["seconds_total"], r["flip"]) for r in distinct])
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
                      "file": Path(reference["path"]).name},
        "imaging": {"size": [size, size], "views": [c.spec for c in imaging.cameras],
                    "lightings": [x[0] for x in LIGHTINGS],
                    "metric": "FLIP (LDR, 67 ppd) and PSNR over the plant's pixels, tone-mapped sRGB; "
                              "billboards of the setting vs the original mesh with the reference transfer"},
        "quality_presets": {k: dict(v) for k, v in QUALITY_PRESETS.items()},
        "presets": {k: dataclasses.asdict(v) for k, v in presets.items()},
        "sweep": sweep_rows,
        "pareto": {"per_knob": fronts, "all": [distinct[i]["label"] for i in gfront]},
        "translucent_card": card,
        "seconds_bench": time.perf_counter() - t_all,
    }
    images = []
    if plots:
        from bench import accuracy_plots

        images = accuracy_plots.write_plots(report, report_dir)
    report["plots"] = [p.name for p in images]
    report["pictures"] = ["compare_baseline.png"] if (report_dir / "compare_baseline.png").is_file() else []
    report["seconds_bench"] = time.perf_counter() - t_all
    (report_dir / "report.json").write_text(json.dumps(_plain(report), indent=1))
    (report_dir / "report.md").write_text(markdown(report))
    return report


# ----------------------------------------------------------------------------------------------
# report


def _fmt_value(knob, v):
    if knob == "texels":
        return f"{int(v):,}"
    if isinstance(v, bool):
        return {"per_texel": {True: "per-texel", False: "per-vertex"},
                "two_sided": {True: "two-sided", False: "one-sided"}}.get(knob, {}).get(v, str(v))
    return f"{v:g}" if isinstance(v, float) else str(v)


def table_lines(report: dict) -> list[str]:
    head = ["knob", "value", "transfer s", "cluster s", "bake s", "export s", "total s", "peak MB",
            "asset MB", "billboards", "transfer err", "err at points", "err incl. missing bands", "FLIP", "PSNR dB", "front", "load"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    fronts = report["pareto"]["per_knob"]
    for r in report["sweep"]:
        st = r["stages"]
        mark = lambda k: f"{st[k]['seconds']:.2f}" + ("*" if st[k]["reused"] else "")
        cells = [r["knob"], _fmt_value(r["knob"], r["value"]) + (" (base)" if r["baseline"] else ""),
                 mark("transfer"), mark("cluster"), mark("bake"), mark("export"),
                 f"{r['seconds_total']:.1f}", f"{r['peak_rss_mb']:.0f}", f"{r['asset_bytes'] / 1e6:.1f}",
                 str(r["billboards"]), f"{100 * r['transfer_rel_rms']:.2f} %",
                 f"{100 * r['transfer_rel_rms_points']:.2f} %", f"{100 * r['transfer_rel_rms_all_bands']:.1f} %",
                 f"{r['flip']:.4f}", f"{r['psnr_db']:.2f}",
                 "yes" if r["value"] in fronts.get(r["knob"], []) else "",
                 f"{r['load_average'][0]:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def markdown(report: dict) -> str:
    p, m, ref = report["plant"], report["machine"], report["reference"]
    b = report["baseline"]
    L = [f"# What accuracy costs: {p['name']}", "",
         f"Generated by `plantbake bench accuracy {p['name']} -o ... {'--quick' if report['mode'] == 'quick' else ''}`"
         f" ({report['mode']} sweep, {report['seconds_bench']:.0f} s in all).", "",
         f"Plant: {p['triangles']:,} triangles, {p['vertices']:,} vertices, diameter {p['diameter_m']:.2f} m, "
         f"translucent leaves: {'yes' if p['translucent'] else 'no'}.",
         f"Machine: {m['platform']}, {m['cpus']} CPUs, Python {m['python']}; load average "
         f"{m['load_average_start'][0]:.1f} at the start, {m['load_average_end'][0]:.1f} at the end "
         f"(shared CPU: timings are noisy, compare ratios within this run).", "",
         f"Baseline (every knob not swept): {b['samples']} samples, {b['bands']} bands, {b['bounces']} "
         f"bounce(s), {'two' if b['two_sided'] else 'one'}-sided, epsilon {b['epsilon']:g}, "
         f"{b['texels']:,} billboard texels, per-{'texel' if b['per_texel'] else 'vertex'} transfer "
         f"(quality 'default' of pipeline/plan.py without the scene rule that turns on per-texel "
         f"transfer for close views; the bench's texel target is below the bake's 2**21 default so that "
         f"per-texel settings stay affordable).", "",
         f"Reference: per-vertex transfer with {ref['samples']:,} samples, {ref['bands']} bands, "
         f"{ref['bounces']} bounces, two-sided, seed {ref['seed']} (another sample set than the sweep), "
         f"{ref['seconds']:.0f} s when computed ({'cached' if ref['cached'] else 'computed in this run'}, "
         f"`reference/{ref['file']}`). Images: {report['imaging']['metric']}; "
         f"{len(report['imaging']['views'])} views x {len(report['imaging']['lightings'])} lightings "
         f"({', '.join(report['imaging']['lightings'])}), {report['imaging']['size'][0]} px.", "",
         "Columns: stage seconds (`*` = reused from an earlier setting, the figure is what it cost "
         "then), total = transfer + cluster + bake + export of that setting, peak MB = largest "
         "per-stage peak RSS, asset MB = exported folder on disk, transfer err = relative RMS of the "
         "per-vertex transfer against the reference over the SH coefficients the setting keeps (what "
         "a sky of that many bands sees: Monte Carlo noise, missing bounces or sides), err at points = "
         "the same at random leaf points where the bake uses it (interpolated from the vertices, or "
         "computed per texel), err incl. missing bands = against all 6 reference bands (the truncated "
         "bands count as error: the L2 error of the transfer function on the sphere), FLIP/PSNR = image error over the plant's pixels, front = on the Pareto front "
         "(time vs FLIP) of its knob, load = load average when the setting started.", "",
         f"Load and cleanup once: {report['once']['load']['seconds']:.1f} s + "
         f"{report['once']['cleanup']['seconds']:.1f} s.", ""]
    L += table_lines(report)
    L += [""]
    for name in report.get("plots", []):
        L += [f"![{name}]({name})", ""]
    if (report.get("pictures") or []):
        L += ["Baseline, one row per lighting and view: original mesh with the reference transfer | "
              "billboards | FLIP error (white = 1):", "", "![compare_baseline.png](compare_baseline.png)", ""]
    L += ["## Per-lighting image error (FLIP over the plant)", ""]
    labels = report["imaging"]["lightings"]
    L += ["| knob | value | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for r in report["sweep"]:
        L.append(f"| {r['knob']} | {_fmt_value(r['knob'], r['value'])} | " +
                 " | ".join(f"{r['image_by_lighting'][lab]['flip_plant']:.4f}" for lab in labels) + " |")
    L += ["", "## Pareto fronts (time vs FLIP)", ""]
    for k, vals in report["pareto"]["per_knob"].items():
        L.append(f"- {k}: {', '.join(_fmt_value(k, v) for v in vals)}")
    L.append(f"- all settings: {'; '.join(report['pareto']['all'])}")
    L += ["", "## Quality presets (pipeline/plan.py QUALITY_PRESETS), measured", ""]
    pres = [r for r in report["sweep"] if r["knob"] == "presets"]
    if pres:
        L += ["| preset | setting | total s | transfer err | FLIP | PSNR dB | asset MB |", "|---|---|---|---|---|---|---|"]
        for r in pres:
            L.append(f"| {r['value']} | {r['label']} | {r['seconds_total']:.1f} | "
                     f"{100 * r['transfer_rel_rms']:.2f} % | {r['flip']:.4f} | {r['psnr_db']:.2f} | "
                     f"{r['asset_bytes'] / 1e6:.1f} |")
    else:
        L.append("(presets not measured in this run)")
    c = report["translucent_card"]
    L += ["", "## SH bands for translucent leaves (measured)", "",
          f"One two-sided leaf card with the default leaf material (transmittance / reflectance = "
          f"{', '.join(f'{x:.2f}' for x in c['ratio_transmit_reflect'])} in R, G, B), relit by a "
          f"directional light moving from its front (0 deg) to its back (180 deg); response = the "
          f"pipeline's transfer ({c['samples']} samples) reconstructed in the light direction (the "
          f"renderer's sun term). Exact green front response: {c['exact_front_normal_green']:.4f} at "
          f"normal light, {c['exact_front_grazing_green']:.4f} at grazing light, "
          f"{c['exact_front_backlit_green']:.4f} lit from behind.", "",
          f"| bands | coefficients | rel. RMS vs {c['reference_bands']} bands | rel. RMS vs exact | front, normal light | "
          "front, grazing | front, back-lit | directional swing (exact = 1) |", "|---|---|---|---|---|---|---|---|"]
    for r in c["rows"]:
        L.append(f"| {r['bands']} | {r['coefficients']} | {100 * r['rel_rms_vs_reference']:.1f} % | "
                 f"{100 * r['rel_rms_vs_exact']:.1f} % | {r['front_normal_green']:.4f} | "
                 f"{r['front_grazing_green']:.4f} | {r['front_backlit_green']:.4f} | "
                 f"{r['directional_swing_green']:.2f} |")
    L += ["", "With 2 bands the odd band (l = 1) of the front and back lobes cancels when the leaf "
          "transmits about as much as it reflects: the response barely changes between a light at the "
          "normal and a grazing light (swing far below 1); from 3 bands on it follows the light.", ""]
    return "\n".join(L) + "\n"


def parse_base(items) -> dict:
    """['bounces=3', 'per_texel=true'] -> {'bounces': 3, 'per_texel': True} (Setting fields)."""
    types = {f.name: f.type for f in dataclasses.fields(Setting)}
    out = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise SettingsError(f"--base {item!r}: use KNOB=VALUE with KNOB one of {', '.join(types)}")
        try:
            if types[key] in (bool, "bool"):
                if raw.strip().lower() not in ("true", "false", "1", "0"):
                    raise ValueError(raw)
                out[key] = raw.strip().lower() in ("true", "1")
            elif types[key] in (float, "float"):
                out[key] = float(raw)
            else:
                out[key] = int(raw)
        except ValueError:
            raise SettingsError(f"--base {item!r}: bad value for {key}") from None
    return out


def _parse_knobs(spec: str | None) -> list[str] | None:
    if not spec:
        return None
    out = [k.strip() for k in spec.split(",") if k.strip()]
    bad = [k for k in out if k not in KNOBS]
    if bad:
        raise SettingsError(f"unknown knob(s) {', '.join(bad)} (use {', '.join(KNOBS)})")
    return out


@click.command("accuracy")
@click.argument("input_path", metavar="INPUT", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "report_dir", required=True, type=click.Path(file_okay=False),
              help="Report folder: report.md, report.json, plots, reference/ cache.")
@click.option("--quick", is_flag=True, help="Fewer values per knob (samples 64..1024), smaller reference, "
              "presets left out unless named in --knobs.")
@click.option("--knobs", default=None, help=f"Comma list of knobs to sweep (default all: {','.join(KNOBS)}).")
@click.option("--reference-samples", type=int, default=None,
              help=f"Rays per point of the converged reference (default {REFERENCE['full']}, quick {REFERENCE['quick']}).")
@click.option("--texels-base", type=int, default=None,
              help=f"Billboard texels of the baseline bake (default {TEXELS_BASE['full']}, quick {TEXELS_BASE['quick']}).")
@click.option("--base", "base", multiple=True, metavar="KNOB=VALUE",
              help="Override the baseline (repeatable), e.g. --base bounces=3 --base epsilon=0.01.")
@click.option("--size", type=int, default=256, show_default=True, help="Image side in pixels.")
@click.option("--views", type=int, default=4, show_default=True, help="Orbit views per lighting.")
@click.option("--backend", type=click.Choice(["opencl", "embree"]), default="opencl", show_default=True)
@click.option("--no-plots", is_flag=True, help="Skip the PNG plots.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None, help="Also write the JSON here.")
@click.option("--json", "as_json", is_flag=True, help="Print the JSON report instead of the table.")
def cmd(input_path, report_dir, quick, knobs, reference_samples, texels_base, base, size, views, backend,
        no_plots, json_out, as_json):
    """Sweep the accuracy knobs of a bake of INPUT: time, memory, size and error per setting."""
    knob_list = _parse_knobs(knobs)
    if reference_samples is not None and not 16 <= reference_samples <= 1 << 20:
        raise SettingsError(f"--reference-samples {reference_samples} must be in 16..1048576")
    if texels_base is not None and not 1024 <= texels_base <= 1 << 24:
        raise SettingsError(f"--texels-base {texels_base} must be in 1024..16777216")
    if not 32 <= size <= 2048:
        raise SettingsError(f"--size {size} must be in 32..2048")
    if not 1 <= views <= 16:
        raise SettingsError(f"--views {views} must be in 1..16")
    report = run_bench(Path(input_path), Path(report_dir), quick, knob_list, reference_samples, size,
                       views, texels_base, backend, plots=not no_plots, base=parse_base(base))
    if json_out:
        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(_plain(report), indent=1))
    if as_json:
        click.echo(json.dumps(_plain(report), indent=1))
    else:
        click.echo("\n".join(table_lines(report)))
        click.echo(f"report: {Path(report_dir) / 'report.md'}")
