"""Bake stage: colour and SH textures per billboard, mip chains, atlases.

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.bake.stage import BakeSettings, bake_textures

__all__ = ["BakeSettings", "bake_textures"]
