"""Cleanup stage (pymeshlab): ``cleanup_plant(plant, settings) -> Plant``.

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.cleanup.meshlab import CleanupSettings, cleanup_plant

__all__ = ["CleanupSettings", "cleanup_plant"]
