"""``manifest.json`` of an asset (what was made, from what, how, and what it cost) and the JSON
encoding of the numpy values it holds."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline import __version__
from pipeline.model import BakedTextures, BillboardCloud, EffectPlan, Plant, Transfer

if TYPE_CHECKING:
    from pipeline.export.usd_asset import ExportSettings

ASSET_VERSION = 1
MANIFEST_VERSION = 1


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def source_label(plant: Plant) -> str:
    """How an asset records its input: the path as the job gave it when relative (e.g. relative
    to the library), else only the file name (with the SHA-256 beside it, never this machine's
    absolute directory layout)."""
    if not plant.source:
        return ""
    src = Path(plant.source)
    return src.name if src.is_absolute() else src.as_posix()


def to_json(obj: Any) -> str:
    return json.dumps(obj, default=json_default, sort_keys=True)


def json_default(o: Any):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    return str(o)


def write_manifest(outdir: Path, name: str, plant: Plant, transfer: Transfer,
                    cloud: BillboardCloud, baked: BakedTextures, plan: EffectPlan,
                    settings: ExportSettings, atlas_files: list[dict[str, str]]) -> Path:
    files = sorted(p.relative_to(outdir).as_posix() for p in outdir.rglob("*")
                   if p.is_file() and p.name != "manifest.json")
    tex_bytes = sum((outdir / f).stat().st_size for f in files if f.startswith("textures/"))
    bark_tris = int(len(cloud.bark_mesh.faces)) if cloud.bark_mesh is not None else 0
    errors = [float(b.max_error) for b in cloud.billboards]
    manifest: dict[str, Any] = {
        "manifest_version": MANIFEST_VERSION,
        "name": name,
        "asset_version": ASSET_VERSION,
        "plantbake_version": __version__,
        "root_layer": f"{name}.usda",
        "input": {"path": source_label(plant) or None,
                  "sha256": plant.source_sha256},
        "settings": settings.to_dict(),
        "plan": plan.to_dict(),
        "stages": {},
        "statistics": {
            "triangles_in": int(plant.n_faces),
            "vertices_in": int(plant.n_vertices),
            "billboards": len(cloud.billboards),
            "bark_triangles": bark_tris,
            "triangles_out": 2 * len(cloud.billboards) + bark_tris,
            "max_error_m": max(errors) if errors else 0.0,
            "epsilon": float(cloud.epsilon),  # as the cluster stage defines it (fraction of the diameter)
            # separate plants in the asset, each clustered with epsilon times its own diameter
            "parts": int(cloud.stats.get("parts", 1)),
            # the cloud's angle bound (degrees) and bark mode (the quality preset's unless steered)
            "max_angle": cloud.stats.get("max_angle"),
            "bark": cloud.stats.get("bark"),
            "atlases": len(baked.atlases),
            "atlas_sizes": [list(a.size) for a in baked.atlases],
            "texture_bytes": int(tex_bytes),
            # the billboards' relief kept, and the slab that decided it (pipeline.bake.relief)
            "relief": bool(baked.stats.get("relief", False)),
            "relief_slab_texels": baked.stats.get("relief_slab_texels"),
            # how "auto" decided: "bound" (the faces' corners), "pass" (a raster pass), "setting"
            "relief_decided_by": baked.stats.get("relief_decided_by"),
            "sun_table": bool(baked.stats.get("sun_table", False)),
            "bands": int(baked.bands), "sides": int(baked.sides), "channels": int(baked.channels),
            "transfer_samples": int(transfer.samples),
            "transfer_covered_density": int(transfer.stats.get("covered_density", 1)),
        },
        "atlas_files": atlas_files,
        "files": files + ["manifest.json"],
        "warnings": list(map(str, plant.warnings)),
    }
    extra = dict(settings.manifest_extra)
    for key, value in extra.items():
        if key == "warnings":
            manifest["warnings"] = manifest["warnings"] + [w for w in value if w not in manifest["warnings"]]
        elif key == "statistics":
            manifest["statistics"].update(value)
        else:
            manifest[key] = value
    path = outdir / "manifest.json"
    tmp = outdir / ".manifest.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2, default=json_default, sort_keys=False))
    os.replace(tmp, path)
    return path


def update_manifest(asset_dir: str | Path, **fields: Any) -> dict:
    """Merge fields into an asset's manifest.json (the job adds the export stage's cost)."""
    path = Path(asset_dir) / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest.update(fields)
    tmp = path.with_name(".manifest.json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, default=json_default))
    os.replace(tmp, path)
    return manifest
