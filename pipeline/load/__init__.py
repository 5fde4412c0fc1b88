"""Load stage: a plant file (OBJ+MTL, glTF/GLB, PLY, USD) -> one raw ``Plant``.

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.load.dispatch import LoadSettings, load_plant

__all__ = ["LoadSettings", "load_plant"]
