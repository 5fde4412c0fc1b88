"""The plant a reference renders: a plant file (loaded and cleaned exactly as the bake does,
nothing simplified: twins merged into double-sided faces, the same surface) or a plantbake
asset (its stored cleaned original), plus the asset's UsdLux lights.
"""
from __future__ import annotations

from pathlib import Path

from pipeline.cleanup import cleanup_plant
from pipeline.errors import InputError
from pipeline.load import LoadSettings, load_plant
from pipeline.model import Plant
from pipeline.export.usd_read import read_asset
from renderer.scene import read_lights


def reference_plant(path, material_overrides: dict | None = None) -> tuple[Plant, dict]:
    """(Plant, lights dict of renderer.scene.read_lights) of a plant file or asset."""
    path = Path(path)
    if path.suffix.lower() in (".usda", ".usd", ".usdc") and path.is_file():
        try:
            asset = read_asset(path)
        except InputError as exc:
            if "not a plantbake asset" not in exc.message:
                raise
        else:
            if material_overrides:
                raise InputError("--material applies to plant files; re-bake the asset with it", path)
            return asset.plant, read_lights(path)
    plant = load_plant(path, LoadSettings(material_overrides=material_overrides or {}))
    return cleanup_plant(plant), {}
