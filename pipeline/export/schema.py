"""Names of plantbake's custom USD attributes, primvars and material inputs, spelled once: the
asset writer (``usd_asset``, ``usd_geom``) and the reader (``usd_read``) both import them.

Everything lives in the ``plantbake:`` namespace; ``attr("a", "b")`` builds ``plantbake:a:b`` for
names made at run time (per-billboard arrays, texture keys, material parameters)."""
from __future__ import annotations

NAMESPACE = "plantbake"


def attr(*parts: str) -> str:
    """``plantbake:<part>:<part>...``."""
    return ":".join((NAMESPACE, *parts))


# bake
BAKE_BANDS = attr("bake", "bands")
BAKE_CHANNELS = attr("bake", "channels")
BAKE_GUTTER = attr("bake", "gutter")
BAKE_PLACEMENTS = attr("bake", "placements")
BAKE_SIDES = attr("bake", "sides")
BAKE_STATS = attr("bake", "stats")
BAKE_TEXELS_PER_METER = attr("bake", "texelsPerMeter")

# billboard
BILLBOARD_COVERAGE = attr("billboard", "coverage")
BILLBOARD_FACE_COUNTS = attr("billboard", "faceCounts")
BILLBOARD_FACES = attr("billboard", "faces")
BILLBOARD_MAX_ERROR = attr("billboard", "maxError")
BILLBOARD_OFFSET = attr("billboard", "offset")

# cloud
CLOUD_BARK_FACES = attr("cloud", "barkFaces")
CLOUD_EPSILON = attr("cloud", "epsilon")
CLOUD_STATS = attr("cloud", "stats")

# mesh
FACE_MATERIAL = attr("faceMaterial")
INDEX = attr("index")
POSITIONS = attr("positions")
TEXTURE_KEYS = attr("textureKeys")

# plant
PLANT_CLEANUP_REPORT = attr("plant", "cleanupReport")
PLANT_DOUBLE_SIDED = attr("plant", "doubleSided")
PLANT_LEAF_ID = attr("plant", "leafId")
PLANT_NAME = attr("plant", "name")
PLANT_SOURCE = attr("plant", "source")
PLANT_SOURCE_METERS_PER_UNIT = attr("plant", "sourceMetersPerUnit")
PLANT_SOURCE_SHA256 = attr("plant", "sourceSha256")
PLANT_SOURCE_UP_AXIS = attr("plant", "sourceUpAxis")
PLANT_WARNINGS = attr("plant", "warnings")

# transfer
TRANSFER_BACKEND = attr("transfer", "backend")
TRANSFER_BOUNCE_SHAPE = attr("transfer", "bounceShape")
TRANSFER_BANDS = attr("transfer", "bands")
TRANSFER_CHANNEL_ORDER = attr("transfer", "channelOrder")
TRANSFER_EFFECTS = attr("transfer", "effects")
TRANSFER_SAMPLES = attr("transfer", "samples")
TRANSFER_SEED = attr("transfer", "seed")
TRANSFER_SHAPE = attr("transfer", "shape")
TRANSFER_STATS = attr("transfer", "stats")
