"""What a format reader returns (``RawMesh``) and the helpers every reader shares: confined path
resolution, texture decoding, fan triangulation. One level below ``pipeline.load.dispatch`` so the
readers and the dispatcher import it without a cycle."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from pipeline.errors import InputError
from pipeline.paths import confine
from pipeline.model import Material

# a texture "has real transparency" when at least this fraction of its texels are below alpha 0.5
TRANSPARENT_FRACTION = 1e-3
# largest texture decoded (16384^2 texels, 1 GiB as RGBA): larger headers are refused unread
MAX_TEXTURE_PIXELS = 16384 * 16384


@dataclass
class RawMesh:
    """What a format reader returns, in the file's own frame and units.

    positions (V,3) float64, faces (F,3) int64, uvs (F,3,2) float32 V-up, face_material (F,) int,
    materials: Material objects with texture / alpha / double-sided set but role not yet decided.
    side_known[i]: the file states double-sidedness for material i (glTF, USD) or not (OBJ, PLY).
    """

    positions: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_material: np.ndarray
    materials: list[Material]
    side_known: list[bool]
    up_axis: str = "Y"
    meters_per_unit: float = 1.0
    warnings: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# shared helpers for the readers


def safe_path(ref: str, base_dir: Path, root: Path, source: Path, what: str = "texture") -> Path:
    """Resolve a path ``ref`` written in a file (relative to ``base_dir``) and refuse it unless it
    lies inside ``root`` (the input file's folder tree) and is an existing regular file
    (``pipeline.paths.confine``, the one resolver)."""
    return confine(ref, base_dir, root, source, what)


def read_texture(path: Path, source: Path) -> np.ndarray:
    """(H, W, 4) uint8 straight-alpha RGBA, row 0 = top. Palette PNGs with tRNS become RGBA."""
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise InputError(f"cannot read texture {path.name!r}: {exc.strerror}", source) from None
    with fh:
        return decode_texture(fh, path.name, source)


def decode_texture(fh, label: str, source: Path) -> np.ndarray:
    """Decode an image from a binary file object (a confined file, or bytes embedded in a glTF)
    to (H, W, 4) uint8 RGBA; anything unreadable, or larger than ``MAX_TEXTURE_PIXELS`` (checked
    from the header, before decoding), is an ``InputError`` naming ``source``."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(fh) as img:
                w, h = img.size
                if w * h > MAX_TEXTURE_PIXELS:
                    raise InputError(f"texture {label!r} is {w}x{h}, more than {MAX_TEXTURE_PIXELS} "
                                     "pixels; refused", source)
                img.load()
                return pil_to_rgba(img)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise InputError(f"texture {label!r} is too large ({exc})", source) from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError) as exc:
        raise InputError(f"cannot read texture {label!r}: {exc}", source) from None


def pil_to_rgba(img) -> np.ndarray:
    """PIL image -> (H, W, 4) uint8. 16-bit and float images are scaled to 8 bit first."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(img, dtype=np.float64)
        a = np.clip(a / (65535.0 if a.max() > 255 else 255.0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        img = Image.fromarray(a, "L")
    elif img.mode == "F":
        a = np.clip(np.asarray(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        img = Image.fromarray(a, "L")
    if img.mode == "P" and "transparency" in img.info:
        img = img.convert("PA")  # keeps tRNS as alpha on the way to RGBA
    return np.ascontiguousarray(np.asarray(img.convert("RGBA"), dtype=np.uint8))


def has_real_transparency(texture: np.ndarray | None) -> bool:
    if texture is None:
        return False
    alpha = texture[..., 3]
    return float(np.count_nonzero(alpha < 128)) >= TRANSPARENT_FRACTION * alpha.size


def fan_triangulate(counts: np.ndarray) -> np.ndarray:
    """Polygons with ``counts[p]`` corners stored consecutively -> (T, 3) corner indices of a
    fan triangulation (0, i, i+1). Polygons with fewer than 3 corners must be rejected before."""
    counts = np.asarray(counts, np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    poly = np.repeat(np.arange(len(counts)), ntri)
    tri_start = np.concatenate([[0], np.cumsum(ntri)[:-1]])
    i = np.arange(int(ntri.sum())) - np.repeat(tri_start, ntri) + 1
    s = starts[poly]
    return np.stack([s, s + i, s + i + 1], axis=1)
