"""``plantbake bench conditioning``: the transfer and the billboard count through rounded files.

Per plant: the loaded plant is moved (rewritten unchanged, scaled by 1e-3 and 1e3, translated by
(1e4, 1e4, -1e4), every welded position moved by 1e-6 of the diameter in a random direction),
written as OBJ with 9 significant digits and as glTF (float32), loaded and cleaned again, and its
transfer (OpenCL, 64 samples, 3 bands, seed 7, shadowing + translucency + 1 bounce) compared with
the original's as relative RMS over all coefficients, sqrt(mean((a - b)^2)) / sqrt(mean(b^2));
the billboard count is ``cluster_plant``'s with default settings. For scale, the same transfer
with the next seed (the Monte Carlo noise), and each moved file also against the unchanged rewrite
in the same format (so what the writer and loader change cancels). When the cleanup welds a rounded file into another
vertex count, each original vertex is compared with the nearest moved one (marked ~). With
``--flips``: the direct pass's rays of the plant and of the plant moved by 1e-6 (same points), how
many change direction or occlusion, and each flip's cause by the oracle. Counts and ratios, not timings:
the load does not change them (docs/transfer.md "Conditioning through files").
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import click
import numpy as np
from scipy.spatial import cKDTree

from bench.library import default_plants, library_dir, library_option, plant_paths
from pipeline.cli.common import load_clean
from pipeline.cleanup import cleanup_plant
from pipeline.cluster.stage import cluster_plant
from pipeline.examples.generate import write_plant
from pipeline.load import load_plant
from pipeline.model import Plant
from pipeline.transfer import oracle
from pipeline.transfer import stage as transfer
from pipeline.transfer.rays import corner_position_ids
from pipeline.transfer.stage import TransferSettings, compute_transfer

OBJ_DIGITS = 9
TRANSLATION = np.array([1e4, 1e4, -1e4])
PERTURBATION = 1e-6  # of the bounding-sphere diameter
DEFAULT_PLANTS = "aspen_small.obj"
DEFAULT_GENERATED = "generated:broadleaf:6000"
MOVES = ("unchanged", "scale 1e-3", "scale 1e3", "translate 1e4", "perturb 1e-6")


def settings(samples: int = 64, seed: int = 7) -> TransferSettings:
    return TransferSettings(backend="opencl", samples=samples, bands=3, seed=seed, shadowing=True,
                            translucency=True, interreflection=True, bounces=1)


def rel_rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def perturbation(plant: Plant, rel: float, seed: int = 0) -> np.ndarray:
    """(V, 3) displacement of ``rel`` of the diameter in a random direction per welded position
    (copies of one position, within the transfer's weld tolerance, move together: a perturbation
    of the geometry, not a tear of the mesh)."""
    p = plant.positions.astype(np.float64)
    lo, hi = p.min(0), p.max(0)
    vid, _ = corner_position_ids((p - 0.5 * (lo + hi)) / (0.5 * np.linalg.norm(hi - lo)), plant.faces)
    noise = np.random.default_rng(seed).normal(size=(int(vid.max()) + 1, 3))
    noise /= np.linalg.norm(noise, axis=1, keepdims=True)
    return (noise * rel * plant.bounding_sphere_diameter())[vid]


def moved_positions(plant: Plant, move: str) -> np.ndarray:
    p = plant.positions.astype(np.float64)
    if move == "scale 1e-3":
        return p * 1e-3
    if move == "scale 1e3":
        return p * 1e3
    if move == "translate 1e4":
        return p + TRANSLATION
    if move == "perturb 1e-6":
        return p + perturbation(plant, PERTURBATION)
    return p


def undo_move(positions: np.ndarray, plant: Plant, move: str) -> np.ndarray:
    """Positions of a moved plant taken back to the original's coordinates (the perturbation is
    left in: it is below any vertex spacing)."""
    p = np.asarray(positions, np.float64)
    if move == "scale 1e-3":
        return p / 1e-3
    if move == "scale 1e3":
        return p / 1e3
    if move == "translate 1e4":
        return p - TRANSLATION
    return p


def compare(plant: Plant, coeffs: np.ndarray, ref_plant: Plant, ref: np.ndarray, raw: Plant, move: str) -> dict:
    """relative_rms of ``coeffs`` against ``ref`` vertex for vertex, or, when the cleanup welded the
    rounded file into another vertex count, relative_rms_nearest over the nearest vertices."""
    if plant.n_vertices == ref_plant.n_vertices:
        return {"relative_rms": rel_rms(coeffs, ref)}
    back = undo_move(plant.positions, raw, move)
    near = cKDTree(back).query(ref_plant.positions)[1]
    return {"relative_rms": None, "relative_rms_nearest": rel_rms(coeffs[near], ref), "vertices": plant.n_vertices}


def direct_rays(plant: Plant, st: TransferSettings):
    """Every ray of the direct pass (local frame): scene, origins, directions, skip, OpenCL occlusion."""
    sc = transfer.prepare_scene(plant, st)
    pts = transfer.sample_points(plant, sc, st)
    batch = transfer.point_batch(sc, pts.rows(pts.cast_rows()), st, transfer.ray_sets(st))
    o_, d_, s_ = [], [], []
    for hemi, sel, local in batch.groups(np.arange(len(batch))):
        o, d = batch.hemisphere(sel, hemi, local)
        n = d.shape[1]
        o_.append(np.repeat(o, n, 0))
        d_.append(d.reshape(-1, 3))
        s_.append(np.repeat(batch.skip[sel], n, 0))
    o, d, skip = (np.concatenate(x) for x in (o_, d_, s_))
    return sc, o, d, skip, transfer.make_backend(sc, st).occluded(o, d, skip)


def ray_flips(path: Path, rel: float = PERTURBATION, samples: int = 64) -> dict | None:
    """The direct pass of the plant and of the plant moved by ``rel`` of its diameter (before
    cleanup, same points): rays whose direction changed, rays whose occlusion flipped, and each
    flip's cause by the oracle at the move's margins in either plant (None when the cleanup gives
    the two plants different vertex counts)."""
    st = settings(samples)
    a = load_clean(path)
    raw = load_plant(path)
    raw.positions = raw.positions + perturbation(raw, rel)
    b = cleanup_plant(raw)
    if a.n_vertices != b.n_vertices:
        return None
    ra, rb = direct_rays(a, st), direct_rays(b, st)
    if len(ra[1]) != len(rb[1]):
        return None
    same = np.all(ra[2] == rb[2], axis=1)
    fi = np.flatnonzero(ra[4] != rb[4])
    fragile = np.zeros(len(fi), np.int64)
    for sc, o, d, skip, _ in (ra, rb):
        hits = oracle.trace(oracle.oracle_scene(sc, sc.corners), o[fi], d[fi][:, None, :], skip[fi],
                            oracle.PERTURBATION_1E6)
        fragile |= np.asarray(hits.fragile).ravel()
    causes: dict[str, int] = {}
    for name, kept in zip(oracle.name_causes(fragile), same[fi]):
        key = ("alpha at texel edge" if "alpha" in name else "triangle edge" if "triangle edge" in name else name)
        key += "" if kept else " (direction changed)"
        causes[key] = causes.get(key, 0) + 1
    return {"rays": int(len(same)), "directions_changed": int((~same).sum()), "flips": int(len(fi)),
            "flips_same_direction": int(same[fi].sum()), "causes": causes}


def through_file(plant: Plant, positions: np.ndarray, suffix: str, folder: Path) -> Plant:
    """The plant with ``positions``, written as OBJ (9 digits) or GLB, loaded and cleaned."""
    moved = load_plant(plant.source)
    moved.positions = positions
    # the float64 positions printed with 9 digits (the examples' writer keeps float32's 7,
    # which at 1e4 m is a 1e-2 m grid: the earlier tables' "9 digits" were 7; docs/transfer.md)
    path = write_plant(moved, folder / f"moved{suffix}", obj_digits=OBJ_DIGITS)
    return cleanup_plant(load_plant(path))


def measure(path: Path, moves=MOVES, formats=(".obj", ".glb"), samples: int = 64) -> dict:
    st = settings(samples)
    ref_plant = load_clean(path)
    ref = compute_transfer(ref_plant, st).coeffs
    # the Monte Carlo noise for scale: the same plant with the next seed
    noise = rel_rms(compute_transfer(ref_plant, settings(samples, st.seed + 1)).coeffs, ref)
    out = {"billboards": len(cluster_plant(ref_plant).billboards), "seed_noise": noise, "moves": {}}
    click.echo(f"  seed {st.seed} vs {st.seed + 1}: relative RMS {noise:.2e}", err=True)
    raw = load_plant(path)
    rewritten = {}  # per format: the unchanged rewrite (plant, transfer)
    with tempfile.TemporaryDirectory() as tmp:
        for move in moves:
            row = {}
            for suffix in formats:
                folder = Path(tmp) / f"{len(out['moves'])}{suffix[1:]}"
                folder.mkdir()
                plant = through_file(raw, moved_positions(raw, move), suffix, folder)
                cell = {"billboards": len(cluster_plant(plant).billboards)}
                coeffs = compute_transfer(plant, st).coeffs
                if move == "unchanged":
                    rewritten[suffix] = (plant, coeffs)
                cell.update(compare(plant, coeffs, ref_plant, ref, raw, move))
                if suffix in rewritten and move != "unchanged":
                    # against the unchanged rewrite of the same format: what the writer and
                    # loader change (materials, welding, the 9-digit rounding) cancels
                    base_plant, base = rewritten[suffix]
                    cell.update({k + "_vs_rewrite": v for k, v in
                                 compare(plant, coeffs, base_plant, base, raw, move).items()})
                row[suffix[1:]] = cell
                click.echo(f"  {move:14s} {suffix[1:]}: {cell}", err=True)
            out["moves"][move] = row
    return out


def _fmt(cell: dict, tail: str) -> str:
    r = cell.get("relative_rms" + tail)
    if r is not None:
        return f"{r:.2e}"
    near = cell.get("relative_rms_nearest" + tail)
    return "-" if near is None else f"~{near:.2e}"


@click.command(name="conditioning")
@click.option("--plants", default=None,
              help=f"Comma list of plants (bench/library.py; default {DEFAULT_PLANTS} with a library, "
                   f"else {DEFAULT_GENERATED}).")
@library_option
@click.option("--moves", default=",".join(MOVES), show_default=True, help="Comma list of moves.")
@click.option("--formats", default="obj,glb", show_default=True)
@click.option("--samples", type=int, default=64, show_default=True)
@click.option("--flips/--no-flips", default=False,
              help="Also the direct pass's rays under the 1e-6 move (in memory), each flip's cause.")
@click.option("--json-out", type=click.Path(dir_okay=False), default=None)
def cmd(plants, library, moves, formats, samples, flips, json_out):
    """Relative RMS of the transfer and billboard counts through rounded, moved files."""
    mv = [m.strip() for m in moves.split(",") if m.strip()]
    bad = set(mv) - set(MOVES)
    if bad:
        raise click.BadParameter(f"unknown move(s) {sorted(bad)}; choose from {MOVES}")
    fm = tuple("." + f.strip().lstrip(".") for f in formats.split(",") if f.strip())
    report = {"samples": samples, "plants": {}}
    lib = library_dir(library)
    for name, path in plant_paths(plants or default_plants(lib, DEFAULT_PLANTS, DEFAULT_GENERATED), lib):
        click.echo(f"{name}:", err=True)
        report["plants"][name] = measure(path, mv, fm, samples)
        if flips:
            report["plants"][name]["ray_flips"] = ray_flips(path, PERTURBATION, samples)
            click.echo(f"  ray flips under the 1e-6 move: {report['plants'][name]['ray_flips']}", err=True)
    click.echo(f"{'plant':22s} {'move':14s} " + " ".join(f"{f[1:] + ' vs original':>16s} {'vs rewrite':>10s} {'bb':>4s}"
                                                        for f in fm))
    for name, e in report["plants"].items():
        for move, row in e["moves"].items():
            cells = []
            for f in fm:
                c = row[f[1:]]
                cells.append(f"{_fmt(c, ''):>16s} {_fmt(c, '_vs_rewrite'):>10s} {c['billboards']:>4d}")
            click.echo(f"{Path(name).name:22s} {move:14s} " + " ".join(cells))
        click.echo(f"{Path(name).name:22s} original: {e['billboards']} billboards; seed-to-seed noise {e['seed_noise']:.2e}"
                   " (~: vertices welded differently, nearest vertices compared)")
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=2))
