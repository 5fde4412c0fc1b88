"""``plantbake bench sun-spread PLANT``: how the billboards' direct sun per texel compares with the
mean over the leaves the texel holds, for the mean normal alone and with the normals' spread.

The bake's own covered samples (the default cloud, the bake's rasteriser and texel density; each
side's normals turned to its viewer, as ``resolve_sun_surface`` turns them), grouped in blocks of
b x b colour texels (b = 1 .. 32: the finer and coarser mip levels). Per block and sun direction s
the exact direct term is the mean of f(n.s) = max(0, n.s) + r max(0, -n.s); the renderer had
f(m.s) with m the mean normal, and now lights a block with the folded normal of mean m.s and
variance s^T E[n n^T] s - (m.s)^2 (renderer/shaders/common.glsl ``sun_direct_spread``; the same
formula in numpy here). Printed and written: sum over blocks of each rule / sum of the exact term,
per sun (solar times on 21 June at 48 deg N). docs/renderer.md, "The sun".
"""
from __future__ import annotations

import json

import click
import numpy as np
from scipy.special import erf

from pipeline.bake.raster import rasterize_billboard
from pipeline.bake.stage import BakeSettings, billboard_grids, surface_points
from pipeline.cli.common import load_clean
from pipeline.cluster.stage import ClusterSettings, cluster_plant
from pipeline.daylight import sun_direction
from pipeline.leaf_model import transmission_ratio
from pipeline.plan.effects import QUALITY_PRESETS

BLOCKS = (1, 2, 4, 8, 16, 32)
TIMES = ("07:30", "09:30", "12:00", "16:00")


def mean_abs_cos(mu: np.ndarray, var: np.ndarray) -> np.ndarray:
    """E|c| of a normal distribution of mean mu and variance var (the folded normal); |mu| at 0."""
    sd = np.sqrt(np.maximum(var, 0.0))
    safe = np.maximum(sd, 1e-4)
    z = mu / (safe * np.sqrt(2.0))
    folded = safe * np.sqrt(2.0 / np.pi) * np.exp(-z * z) + mu * erf(z)
    return np.where(sd < 1e-4, np.abs(mu), folded)


def covered_samples(plant, cloud, settings=None):
    """Per billboard and side: (cell index (N,), cell width, turned unit normals (N, 3), grey
    translucency ratio (N,), world points (N, 3), faces (N,)) of its covered samples."""

    settings = settings or BakeSettings()
    translucent = any(m.translucent for m in plant.materials)
    ratio = np.array([transmission_ratio(m, translucent).mean() for m in plant.materials] or [0.0])
    fn = plant.face_normals().astype(np.float64)
    for bb, grid in zip(cloud.billboards, billboard_grids(plant, cloud, settings)[3]):
        texels, front, back = rasterize_billboard(plant, bb, grid)
        for side, buf in enumerate((front, back)):
            rows, col = np.nonzero(buf.face >= 0)
            if not len(rows):
                continue
            face = buf.face[rows, col].astype(np.int64)
            toward = np.asarray(bb.normal, np.float64) * (1.0 if side == 0 else -1.0)
            n = fn[face]
            n = np.where((n @ toward >= 0.0)[:, None], n, -n)
            b = buf.bary[rows, col].astype(np.float64)
            yield (texels[rows], grid.cell_w, n, ratio[plant.face_material[face]],
                   surface_points(plant, face, b[:, 0], b[:, 1]), face)


def measure(plant, cloud, suns: np.ndarray, blocks=BLOCKS, settings=None) -> dict:
    """{b: {"mean_normal": (len(suns),), "spread": (len(suns),)}} sums of each rule over the
    exact sum, for blocks of b x b texels (of BakeSettings ``settings``, default its defaults)."""
    acc = {b: np.zeros((3, len(suns))) for b in blocks}
    for cell, cw, n, r, _, _ in covered_samples(plant, cloud, settings):
        c = n @ suns.T                                           # (N, suns)
        exact = np.maximum(c, 0) + r[:, None] * np.maximum(-c, 0)
        for b in blocks:
            key = (cell // cw // b) * (cw // b + 1) + (cell % cw) // b
            _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
            mean = lambda x: np.stack([np.bincount(inv, x[:, j], len(cnt)) for j in range(x.shape[1])], 1) / cnt[:, None]
            mu, m2, rb = mean(c), mean(c * c), mean(r[:, None])
            rule_m = np.maximum(mu, 0) + rb * np.maximum(-mu, 0)
            a = mean_abs_cos(mu, m2 - mu * mu)
            rule_s = 0.5 * (a + mu) + rb * 0.5 * (a - mu)
            acc[b] += [exact.sum(0), (rule_m * cnt[:, None]).sum(0), (rule_s * cnt[:, None]).sum(0)]
    return {b: {"mean_normal": (v[1] / v[0]).tolist(), "spread": (v[2] / v[0]).tolist()} for b, v in acc.items()}


@click.command(name="sun-spread")
@click.argument("plants", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, json_out):
    """The billboards' direct sun per texel block against the mean over its leaves (PLANTS: mesh files)."""

    preset = QUALITY_PRESETS["default"]
    suns = np.stack([sun_direction(time=t) for t in TIMES])
    out = {"times": list(TIMES), "plants": {}}
    click.echo("| plant | rule | " + " | ".join(f"b = {b}" for b in BLOCKS) + " |")
    click.echo("|---|---|" + "---|" * len(BLOCKS))
    for path in plants:
        plant = load_clean(path)
        cloud = cluster_plant(plant, ClusterSettings(epsilon=preset.epsilon, max_angle=preset.max_angle, bark=preset.bark))
        res = measure(plant, cloud, suns)
        out["plants"][str(path)] = res
        for rule in ("mean_normal", "spread"):
            cells = [f"{min(res[b][rule]):.4f}-{max(res[b][rule]):.4f}" for b in BLOCKS]
            click.echo(f"| {click.format_filename(path).split('/')[-1]} | {rule} | " + " | ".join(cells) + " |")
    if json_out:
        with open(json_out, "w") as f:
            json.dump(out, f, indent=1)
