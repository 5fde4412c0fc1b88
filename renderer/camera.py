"""Cameras: an orbit around a bounding box, or a UsdGeomCamera of the scene.

``orbit:AZ,EL[,DIST]``: looks at the centre of the bounding box from azimuth AZ (degrees,
0 = from +Z, increasing toward +X) and elevation EL (degrees above the horizon), Y up, at
DIST x the distance at which the bounding sphere exactly fits the vertical field of view
(default DIST 1.05, fov 40 degrees). Matrices are numpy (4, 4), column-vector convention
(p_clip = proj @ view @ p), OpenGL clip space.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import InputError, SettingsError

DEFAULT_FOV = 40.0
DEFAULT_DIST = 1.05


@dataclass
class Camera:
    view: np.ndarray
    proj: np.ndarray
    eye: np.ndarray
    near: float
    far: float
    fov_deg: float
    aspect: float
    spec: str = ""

    @property
    def viewproj(self) -> np.ndarray:
        return self.proj @ self.view

    def frustum_planes(self) -> np.ndarray:
        """(6, 4) inward planes (a, b, c, d), normalised: a*x + b*y + c*z + d >= 0 inside."""
        m = self.viewproj
        p = np.stack([m[3] + m[0], m[3] - m[0], m[3] + m[1], m[3] - m[1], m[3] + m[2], m[3] - m[2]])
        return p / np.linalg.norm(p[:, :3], axis=1, keepdims=True)


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    if abs(np.dot(f, up)) > 0.999:  # looking straight down/up: any horizontal up works
        up = np.array([0.0, 0.0, -1.0])
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / np.tan(np.radians(fov_deg) / 2)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def orthographic(l, r, b, t, n, f) -> np.ndarray:
    m = np.eye(4)
    m[0, 0], m[1, 1], m[2, 2] = 2 / (r - l), 2 / (t - b), -2 / (f - n)
    m[:3, 3] = [-(r + l) / (r - l), -(t + b) / (t - b), -(f + n) / (f - n)]
    return m


def orbit_direction(az_deg: float, el_deg: float) -> np.ndarray:
    """Unit vector from the target toward the eye."""
    a, e = np.radians(az_deg), np.radians(el_deg)
    return np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])


def orbit_camera(bounds: np.ndarray, az: float, el: float, dist: float = DEFAULT_DIST,
                 fov: float = DEFAULT_FOV, aspect: float = 1.0,
                 scene_bounds: np.ndarray | None = None) -> Camera:
    """Orbit camera around the bounding box ``bounds`` (2, 3); ``scene_bounds`` (2, 3) only
    widens the near/far range (e.g. a ground plane)."""
    if not (0 < fov < 179):
        raise SettingsError(f"field of view {fov} must be in (0, 179) degrees")
    if not (dist > 0 and np.isfinite(dist)):
        raise SettingsError(f"orbit distance factor {dist} must be > 0")
    if not -90 <= el <= 90:
        raise SettingsError(f"orbit elevation {el} must be in -90..90 degrees")
    lo, hi = np.asarray(bounds, np.float64)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    d = dist * radius / np.sin(np.radians(fov) / 2)
    eye = centre + d * orbit_direction(az, el)
    sb = np.asarray(scene_bounds if scene_bounds is not None else bounds, np.float64)
    corners = np.array([[sb[i][0], sb[j][1], sb[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    view = look_at(eye, centre)
    depths = -(view[:3, :3] @ corners.T + view[:3, 3:4])[2]
    far = max(float(depths.max()), d + radius) * 1.01
    near = max(float(depths.min()) * 0.99, d - radius * 1.01, far * 1e-4)
    return Camera(view, perspective(fov, aspect, near, far), eye, near, far, fov, aspect,
                  spec=f"orbit:{az:g},{el:g},{dist:g}")


def parse_orbit(spec: str) -> tuple[float, float, float]:
    body = spec.split(":", 1)[1]
    try:
        vals = [float(v) for v in body.split(",")]
    except ValueError:
        raise SettingsError(f"camera {spec!r}: expected orbit:AZ,EL[,DIST]") from None
    if len(vals) not in (2, 3) or not all(np.isfinite(vals)):
        raise SettingsError(f"camera {spec!r}: expected orbit:AZ,EL[,DIST]")
    return vals[0], vals[1], vals[2] if len(vals) == 3 else DEFAULT_DIST


def usd_camera(stage_path, prim_path: str, aspect: float) -> Camera:
    """A UsdGeomCamera prim of a USD file; its own aperture sets the fov, the image aspect
    widens or narrows the horizontal extent."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(stage_path))
    prim = stage.GetPrimAtPath(prim_path) if stage else None
    if prim is None or not prim.IsValid() or not prim.IsA(UsdGeom.Camera):
        raise InputError(f"no UsdGeomCamera at {prim_path}", stage_path)
    gcam = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode.Default())
    fov = float(gcam.GetFieldOfView(gcam.FOVVertical))
    cr = gcam.clippingRange
    near, far = float(cr.min), float(cr.max)
    xf = np.array(gcam.transform, np.float64).T  # Gf is row-vector: transpose to column form
    view = np.linalg.inv(xf)
    return Camera(view, perspective(fov, aspect, near, far), xf[:3, 3].copy(), near, far, fov,
                  aspect, spec=prim_path)


def make_camera(spec: str | None, bounds: np.ndarray, aspect: float, fov: float | None = None,
                stage_path=None, scene_bounds=None) -> Camera:
    """Parse ``--camera`` (orbit:AZ,EL[,DIST] or a camera prim path; default orbit:30,20)."""
    spec = spec or "orbit:30,20"
    if spec.startswith("orbit:"):
        az, el, dist = parse_orbit(spec)
        return orbit_camera(bounds, az, el, dist, DEFAULT_FOV if fov is None else fov, aspect,
                            scene_bounds)
    if spec.startswith("/"):
        if stage_path is None:
            raise SettingsError(f"camera {spec}: a camera prim needs a USD scene")
        cam = usd_camera(stage_path, spec, aspect)
        if fov is not None:
            cam.proj = perspective(fov, aspect, cam.near, cam.far)
            cam.fov_deg = fov
        return cam
    raise SettingsError(f"camera {spec!r}: expected orbit:AZ,EL[,DIST] or a /Camera/Prim path")
