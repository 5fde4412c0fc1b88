"""Export stage: USD component assets, forest scenes, and reading assets back.

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.export.manifest import file_sha256, update_manifest
from pipeline.export.usd_asset import ExportSettings, asset_name, export_asset
from pipeline.export.validate import validate_asset

__all__ = ["ExportSettings", "asset_name", "export_asset", "file_sha256", "update_manifest",
           "validate_asset"]
