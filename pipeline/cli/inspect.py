"""``plantbake inspect FILE [--json]``: what was loaded, and what cleanup did."""
from __future__ import annotations

import click


def describe(path: str, clean: bool = True) -> dict:
    """JSON-able description of a plant file (load, then cleanup unless ``clean`` is False)."""
    import numpy as np

    # imported when the command runs: keeps `plantbake --help` fast
    from pipeline.cleanup.meshlab import cleanup_plant
    from pipeline.load.dispatch import load_plant, material_summary

    plant = load_plant(path)
    raw_faces, raw_vertices = plant.n_faces, plant.n_vertices
    counts = np.bincount(plant.face_material, minlength=len(plant.materials))
    if clean:
        plant = cleanup_plant(plant)
    lo, hi = plant.bounds()
    mats = []
    for i, m in enumerate(plant.materials):
        d = material_summary(m)
        d["triangles_loaded"] = int(counts[i])
        mats.append(d)
    leaf = plant.is_leaf_face()
    return {
        "path": str(path),
        "name": plant.name,
        "source_sha256": plant.source_sha256,
        "triangles": raw_faces,
        "vertices": raw_vertices,
        "triangles_after_cleanup": plant.n_faces if clean else None,
        "vertices_after_cleanup": plant.n_vertices if clean else None,
        "leaf_triangles": int(leaf.sum()),
        "bark_triangles": int((~leaf).sum()),
        "materials": mats,
        "bounds_m": {"min": [round(float(x), 6) for x in lo], "max": [round(float(x), 6) for x in hi]},
        "size_m": [round(float(x), 6) for x in hi - lo],
        "units": {"frame": "Y up, metres", "source_up_axis": plant.source_up_axis,
                  "source_meters_per_unit": plant.source_meters_per_unit},
        "warnings": plant.warnings,
        "cleanup": plant.cleanup_report if clean else None,
    }


@click.command(name="inspect")
@click.argument("path", metavar="FILE", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.option("--no-cleanup", is_flag=True, help="Only load; skip the cleanup stage.")
def inspect_cmd(path, as_json, no_cleanup):
    """Show what plantbake reads from FILE (OBJ, glTF/GLB, PLY, USD): triangles, vertices,
    materials (alpha mode, cutoff, texture size, double-sided, leaf/bark role), bounds, units,
    and the cleanup report (what each cleanup operation changed)."""
    import json

    info = describe(path, clean=not no_cleanup)
    if as_json:
        click.echo(json.dumps(info, indent=2))
        return
    echo = click.echo
    echo(f"{info['path']}  (sha256 {info['source_sha256'][:12]}...)")
    echo(f"  triangles {info['triangles']:,}  vertices {info['vertices']:,}  "
         f"(leaf {info['leaf_triangles']:,} / bark {info['bark_triangles']:,})")
    b = info["bounds_m"]
    echo(f"  bounds min {b['min']}  max {b['max']}  size {info['size_m']} m")
    u = info["units"]
    echo(f"  units: {u['frame']} (source up axis {u['source_up_axis']}, "
         f"{u['source_meters_per_unit']} m per unit)")
    echo("  materials:")
    for m in info["materials"]:
        tex = "x".join(map(str, m["texture_size"])) if m["texture_size"] else "none"
        echo(f"    {m['name']:<20} {m['role']:<4}  alpha {m['alpha_mode']:<6} cutoff {m['alpha_cutoff']:.2f}  "
             f"texture {tex:<9}  {'double-sided' if m['double_sided'] else 'one-sided'}  "
             f"{m['triangles_loaded']:,} triangles")
    for w in info["warnings"]:
        echo(f"  warning: {w}")
    c = info["cleanup"]
    if c:
        echo(f"  cleanup -> {c['output']['faces']:,} triangles, {c['output']['vertices']:,} vertices, "
             f"{c['output']['leaf_cards']:,} leaf cards, {c['output']['double_sided_faces']:,} double-sided faces "
             f"({c['seconds']['total']} s)")
        for name, op in c["operations"].items():
            pairs = [f"{k}={v}" for k, v in op.items() if k != "tool" and not isinstance(v, float)]
            echo(f"    {name:<30} {' '.join(pairs)}")
        a = c["area_check"]
        echo(f"    area {c['output']['area_m2']:.6g} m^2, expected {a['expected_m2']:.6g} "
             f"(relative error {a['relative_error']:.1e}, {'ok' if a['ok'] else 'NOT OK'})")
