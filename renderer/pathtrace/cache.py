"""On-disk cache of reference renders: one ``.npy`` per (plant, sky, camera, size, spp, seed,
max depth, CACHE_VERSION), named by the SHA-256 of all of them (the plant's arrays and
textures, the sky's pixels, the camera's matrices), written atomically."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from pipeline.model import Plant
from renderer.camera import Camera

CACHE_VERSION = 1  # bump when the reference's model or integrator changes


def plant_digest(plant: Plant) -> str:
    h = hashlib.sha256()
    for a in (plant.positions, plant.faces, plant.uvs, plant.face_material, plant.double_sided):
        h.update(np.ascontiguousarray(a).tobytes())
    for m in plant.materials:
        h.update(json.dumps([m.name, m.alpha_mode, m.alpha_cutoff, m.role, m.double_sided,
                             np.asarray(m.base_color).tolist(), np.asarray(m.reflectance).tolist(),
                             np.asarray(m.transmittance).tolist()]).encode())
        if m.texture is not None:
            h.update(np.ascontiguousarray(m.texture).tobytes())
    return h.hexdigest()


def reference_key(plant_sha: str, sky: np.ndarray, cam: Camera, size, spp: int, seed: int,
                  max_depth) -> str:
    h = hashlib.sha256()
    h.update(plant_sha.encode())
    h.update(np.ascontiguousarray(sky, np.float32).tobytes())
    h.update(np.ascontiguousarray(cam.view, np.float64).tobytes())
    h.update(np.ascontiguousarray(cam.proj, np.float64).tobytes())
    h.update(json.dumps([list(size), int(spp), int(seed), max_depth, CACHE_VERSION]).encode())
    return h.hexdigest()[:32]


def load(cache_dir, key: str) -> np.ndarray | None:
    if cache_dir is None:
        return None
    p = Path(cache_dir) / f"{key}.npy"
    return np.load(p) if p.is_file() else None


def store(cache_dir, key: str, img: np.ndarray) -> None:
    if cache_dir is None:
        return
    d = Path(cache_dir)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f"{key}.tmp.npy"
    np.save(tmp, np.asarray(img, np.float32))
    tmp.replace(d / f"{key}.npy")
