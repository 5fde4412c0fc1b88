"""A loaded Plant -> a Mitsuba scene: one mesh per (material, sides), the sky, the camera.

Faces are de-indexed (UVs are per corner) and keep their winding, so Mitsuba's geometric
normal is the pipeline's front (+n). V is flipped (Mitsuba's v = 0 is the top row, the
pipeline's the bottom). Each material becomes a ``bsdf.PlantSurface`` with the leaf model's
bounce albedo, camera tint, alpha cut and sides (pipeline/leaf_model.py); a material's faces
split into a two-sided and a one-sided mesh when its faces differ in ``double_sided``.
"""
from __future__ import annotations

import numpy as np

from pipeline import leaf_model
from pipeline.model import Plant
from renderer.camera import Camera
from renderer.pathtrace.bsdf import PlantSurface
from renderer.pathtrace.integrator import ReferenceIntegrator
from renderer.pathtrace.variant import dr, mi


def surfaces(plant: Plant) -> list[tuple[str, np.ndarray, PlantSurface]]:
    """[(name, face indices, bsdf)] covering every face of the plant once."""
    out = []
    fm = np.asarray(plant.face_material)
    ds = np.asarray(plant.double_sided, bool)
    for mi_, m in enumerate(plant.materials):
        sel_m = np.nonzero(fm == mi_)[0]
        if not len(sel_m):
            continue
        colour = leaf_model.camera_colour(m)
        rho, tau = leaf_model.bounce_albedo(m)
        tint = colour[..., :3] / rho[None, None].astype(np.float32)
        alpha = colour[..., 3] if m.alpha_tested else None
        for two in (True, False):
            sel = sel_m[np.array([leaf_model.has_back_side(m, bool(d)) for d in ds[sel_m]], bool) == two]
            if len(sel):
                out.append((f"{m.name}_{'2' if two else '1'}", sel,
                            PlantSurface(rho, tau, tint, alpha, leaf_model.alpha_cutoff(m), two)))
    return out


def mesh(plant: Plant, faces: np.ndarray, bsdf: PlantSurface, name: str):
    """A Mitsuba mesh of the faces ``faces`` (indices) with the BSDF ``bsdf``."""
    tri = np.asarray(plant.positions, np.float32)[np.asarray(plant.faces)[faces]].reshape(-1, 3)
    uv = np.asarray(plant.uvs, np.float32)[faces].reshape(-1, 2).copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    props = mi.Properties()
    props["bsdf"] = bsdf
    m = mi.Mesh(name, len(tri), len(faces), props=props, has_vertex_normals=False,
                has_vertex_texcoords=True)
    p = mi.traverse(m)
    p["vertex_positions"] = dr.ravel(mi.Point3f(tri.T))
    p["faces"] = dr.ravel(mi.Vector3u(np.arange(len(tri), dtype=np.uint32).reshape(-1, 3).T))
    p["vertex_texcoords"] = dr.ravel(mi.Point2f(uv.T))
    p.update()
    return m


def sensor(cam: Camera, width: int, height: int) -> dict:
    """A perspective sensor on the renderer's camera (same eye, direction, up and vertical fov)."""
    inv = np.linalg.inv(cam.view)
    eye, up, fwd = inv[:3, 3], inv[:3, 1], -inv[:3, 2]
    return {
        "type": "perspective", "fov": float(cam.fov_deg), "fov_axis": "y",
        "near_clip": float(cam.near) * 0.5, "far_clip": float(cam.far) * 2.0,
        "to_world": mi.ScalarTransform4f().look_at(origin=[float(v) for v in eye],
                                                   target=[float(v) for v in eye + fwd],
                                                   up=[float(v) for v in up]),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                 "pixel_format": "rgba", "rfilter": {"type": "box"}},
        "sampler": {"type": "independent"},
    }


def build_scene(plant: Plant, sky: np.ndarray, cam: Camera, width: int, height: int,
                max_depth: int | None = None):
    """Mitsuba scene of ``plant`` under the lat-long ``sky`` (H, W, 3) seen by ``cam``."""
    d = {"type": "scene", "sensor": sensor(cam, width, height),
         "sky": {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(sky, np.float32))}}
    for name, faces, bsdf in surfaces(plant):
        d[f"mesh_{len(d)}"] = mesh(plant, faces, bsdf, name)
    scene = mi.load_dict(d)
    kw = {} if max_depth is None else {"max_depth": max_depth}
    return scene, ReferenceIntegrator(**kw)
