"""The lights of a USD stage (UsdLux DistantLight / DomeLight with plantbake:* daylight
attributes) as plain data for renderer.lights, and the local-to-world matrix of a prim."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def xform_matrix(prim) -> np.ndarray:
    from pxr import Usd, UsdGeom

    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    return np.array(m, np.float64).T


def read_lights(path) -> dict[str, Any]:
    """UsdLux lights of a stage: {'sun': {...}, 'dome': {...}} (plantbake:* daylight attributes,
    DistantLight direction/intensity/angle, DomeLight texture file resolved to a path)."""
    from pxr import Usd, UsdLux

    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    out: dict[str, Any] = {}
    for prim in stage.Traverse():
        daylight = {}
        for a in prim.GetAttributes():
            n = a.GetName()
            if n.startswith("plantbake:") and a.HasAuthoredValue():
                v = a.Get()
                daylight[n.split(":", 1)[1]] = v if isinstance(v, (str, int, float, bool)) else str(v)
        if prim.IsA(UsdLux.DistantLight):
            light = UsdLux.DistantLight(prim)
            m = xform_matrix(prim)
            to_sun = m[:3, :3] @ np.array([0.0, 0.0, 1.0])  # light shines along its -Z
            to_sun /= max(np.linalg.norm(to_sun), 1e-12)
            out["sun"] = {
                "direction": to_sun.tolist(),
                "intensity": float(light.GetIntensityAttr().Get() or 0.0),
                "exposure": float(light.GetExposureAttr().Get() or 0.0),
                "color": [float(v) for v in (light.GetColorAttr().Get() or (1, 1, 1))],
                "angle": float(light.GetAngleAttr().Get() or 0.53),
                "prim": str(prim.GetPath()), "daylight": daylight,
            }
        elif prim.IsA(UsdLux.DomeLight):
            light = UsdLux.DomeLight(prim)
            tex = light.GetTextureFileAttr().Get()
            tex_path = None
            if tex is not None and tex.path:
                tex_path = tex.resolvedPath or str((Path(path).parent / tex.path).resolve())
            out["dome"] = {
                "texture": tex_path,
                "intensity": float(light.GetIntensityAttr().Get() or 1.0),
                "exposure": float(light.GetExposureAttr().Get() or 0.0),
                "prim": str(prim.GetPath()), "daylight": daylight,
                "rotation_deg": _dome_yaw(xform_matrix(prim)),
            }
    return out


def _dome_yaw(m: np.ndarray) -> float:
    """Rotation about +Y (degrees) of a dome light's transform."""
    r = m[:3, :3]
    return float(np.degrees(np.arctan2(r[0, 2], r[2, 2])))
