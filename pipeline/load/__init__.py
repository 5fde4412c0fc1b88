"""Load stage: a plant file (OBJ+MTL, glTF/GLB, PLY, USD) -> one raw ``Plant``."""
