"""Skies and HDR environments projected to spherical harmonics, and the sun kept out of them.

SH basis, windows and rotations are the project's one copy in ``pipeline.sh`` (the same basis the
transfer is computed in); this module only projects skies and environments into it.

Ringing: a truncated SH expansion of a sky with sharp features (horizon, a bright region) rings
(negative lobes). Coefficients are multiplied per band by a window ("sigma factors"):
``lanczos`` sigma_l = sinc(l / (B + 1)), ``hanning`` sigma_l = (1 + cos(pi l / (B + 1))) / 2, or
``none``. Band 0 always keeps weight 1, so constant environments are reproduced exactly. The sun is
never put into SH (docs/renderer.md: a sun in 9 coefficients gives 7-12 % irradiance error and
negative irradiance on many normals); `split_sun` cuts the brightest compact region of an
HDR out into a directional light instead.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline import daylight
from pipeline.color import LUMA
from pipeline.bake.texture_io import write_via_memory
from pipeline.sh import DEFAULT_WINDOW, sh_basis, window_weights
from pipeline.errors import InputError, SettingsError

# brightest environment radiance accepted (any real sky, the sun disk included, is far below;
# float32 sums and products of larger values overflow to Inf and give garbage images)
MAX_ENVIRONMENT_RADIANCE = 1e12

# --------------------------------------------------------------------------------------------
# projection
# --------------------------------------------------------------------------------------------

def project_latlong(image: np.ndarray, bands: int) -> np.ndarray:
    """(K, bands**2) float64 SH of a lat-long radiance image (H, W, K) (OpenEXR convention)."""
    img = np.asarray(image, np.float64)
    if img.ndim == 2:
        img = img[:, :, None]
    h, w, k = img.shape
    d = daylight.latlong_directions(w, h).reshape(-1, 3)
    omega = daylight.latlong_solid_angles(w, h).reshape(-1)
    y = sh_basis(d, bands)
    return (img.reshape(-1, k) * omega[:, None]).T @ y


def project_function(fn, bands: int, width: int = 256) -> np.ndarray:
    """SH (K, C) of a radiance function fn(directions (N,3)) -> (N,K) on a lat-long grid."""
    d = daylight.latlong_directions(width).reshape(-1, 3)
    return project_latlong(np.asarray(fn(d)).reshape(width // 2, width, -1), bands)


# --------------------------------------------------------------------------------------------
# lighting: what the renderer consumes
# --------------------------------------------------------------------------------------------

@dataclass
class Lighting:
    """Sky SH plus an optional directional sun, in the world frame.

    sky_sh: (3, C) linear RGB SH of the sky radiance (unwindowed, C = bands_max**2).
    sun_direction: (3,) unit vector to the sun; sun_irradiance: (3,) perpendicular irradiance
    (zeros: no sun, the shadow pass is skipped). background: (H, W, 3) float32 lat-long radiance
    shown behind the scene (sun not included; the sun disk is drawn from sun_* when visible).
    window: SH window used by `sky_for`. description: where it came from.
    """

    sky_sh: np.ndarray
    sun_direction: np.ndarray
    sun_irradiance: np.ndarray
    background: np.ndarray
    window: str = DEFAULT_WINDOW
    sun_angle_deg: float = daylight.SUN_ANGLE_DEG
    description: dict = field(default_factory=dict)

    @property
    def bands(self) -> int:
        return int(round(np.sqrt(self.sky_sh.shape[1])))

    @property
    def has_sun(self) -> bool:
        return bool(np.any(self.sun_irradiance > 0)) and self.sun_direction[1] > -0.01

    def sky_for(self, bands: int) -> np.ndarray:
        """(3, bands**2) windowed SH of the sky for an asset of ``bands`` bands."""
        if bands > self.bands:
            raise SettingsError(f"lighting has {self.bands} SH bands, asset needs {bands}")
        return self.sky_sh[:, : bands * bands] * window_weights(bands, self.window)[None, :]


SKY_BANDS = 10  # transfer supports up to 10 bands; projected once at this many bands; truncated and windowed per asset


def daylight_lighting(date="2026-06-21", time="12:00", latitude=48.0, longitude=None,
                      weather="clear", timezone=None, window: str = DEFAULT_WINDOW,
                      width: int = 256, **kw) -> Lighting:
    """Lighting from the analytic daylight model (sun kept out of the SH)."""
    p = daylight.sky_parameters(date, time, latitude, longitude, weather, timezone, **kw)
    img = daylight.sky_latlong(p, width)
    window_weights(2, window)
    return Lighting(
        sky_sh=project_latlong(img, SKY_BANDS), sun_direction=p.sun_direction.copy(),
        sun_irradiance=p.sun_irradiance.copy(), background=img, window=window,
        sun_angle_deg=p.sun_angle_deg, description={"source": "daylight", **p.to_dict()},
    )


def constant_lighting(radiance, window: str = "none") -> Lighting:
    """A uniform environment of radiance L (scalar or RGB) and no sun (white-furnace tests)."""
    rgb = np.broadcast_to(np.asarray(radiance, np.float64), (3,)).copy()
    img = np.broadcast_to(rgb.astype(np.float32), (32, 64, 3)).copy()
    sh = np.zeros((3, SKY_BANDS ** 2))
    sh[:, 0] = rgb * 4 * np.pi * sh_basis(np.array([[0, 0, 1.0]]), 1)[0, 0]
    return Lighting(sh, np.array([0, 1.0, 0]), np.zeros(3), img, window,
                    description={"source": "constant", "radiance": rgb.tolist()})


def read_environment(path) -> np.ndarray:
    """(H, W, 3) float32 linear lat-long image from an EXR/HDR file (OpenImageIO)."""
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise InputError("environment file does not exist", path)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"cannot read environment: {oiio.geterror().strip() or 'unknown format'}", path)
    try:
        spec = inp.spec()
        px = inp.read_image(0, 0, 0, min(spec.nchannels, 3), oiio.FLOAT)
    finally:
        inp.close()
    if px is None or spec.width < 4 or spec.height < 2:
        raise InputError("environment image is empty or unreadable", path)
    img = np.asarray(px, np.float32).reshape(spec.height, spec.width, -1)
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    if abs(spec.width - 2 * spec.height) > 1:
        raise InputError(f"environment is {spec.width}x{spec.height}, a lat-long map is 2N x N", path)
    if not np.all(np.isfinite(img)):
        raise InputError("environment holds NaN or infinite values", path)
    if np.any(img < 0):
        raise InputError("environment holds negative radiance", path)
    peak = float(img.max())
    if peak > MAX_ENVIRONMENT_RADIANCE:
        raise InputError(f"environment holds radiance up to {peak:.3g}, above the "
                         f"{MAX_ENVIRONMENT_RADIANCE:g} accepted (corrupt file?)", path)
    return img


def write_exr(path, image: np.ndarray) -> Path:
    """Write a float image (H, W, C) as a 32-bit float EXR (linear; half floats overflow at the
    sun's radiance), atomically; through memory like the atlases (``texture_io.write_via_memory``:
    a full disk is an ``OSError``, never a hung OpenEXR writer)."""
    import OpenImageIO as oiio

    path = Path(path)
    img = np.ascontiguousarray(image, np.float32)
    h, w, c = img.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A")[:c] if c <= 4 else tuple(f"c{i}" for i in range(c))
    if c == 4:
        spec.alpha_channel = 3
    spec.attribute("compression", "zip")

    def write(target: str) -> None:
        out = oiio.ImageOutput.create("openexr")
        try:
            if out is None or not out.open(target, spec):
                raise InputError(f"cannot write EXR: {oiio.geterror().strip()}", path)
            if not (out.write_image(img) and out.close()):
                raise InputError(f"cannot write EXR: {out.geterror().strip()}", path)
        finally:
            del out

    write_via_memory(path, write)
    return path


def rotate_latlong(image: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate a lat-long map about +Y by ``degrees`` (counter-clockwise seen from above)."""
    h, w = image.shape[:2]
    d = daylight.latlong_directions(w, h).reshape(-1, 3)
    a = np.radians(degrees)
    r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    src = d @ r  # R^T d: where each output direction comes from
    uv = daylight.direction_to_latlong(src)
    return sample_latlong(image, uv).reshape(h, w, -1).astype(np.float32)


def sample_latlong(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup (wrapping in u) of a lat-long image at (N,2) uv -> (N, K)."""
    h, w = image.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = np.clip(uv[:, 1] * h - 0.5, 0, h - 1)
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x1 = (x0 + 1) % w
    x0 %= w
    y1 = np.minimum(y0 + 1, h - 1)
    im = np.asarray(image, np.float64)
    return ((im[y0, x0] * (1 - fx) + im[y0, x1] * fx) * (1 - fy)
            + (im[y1, x0] * (1 - fx) + im[y1, x1] * fx) * fy)


def split_sun(image: np.ndarray, max_angle_deg: float = 3.0, min_ratio: float = 20.0):
    """Cut the brightest compact region of an HDR lat-long out into a directional sun.

    A region counts as a sun when its peak luminance is ``min_ratio`` x the image's 99th
    percentile. Pixels within ``max_angle_deg`` of the peak brighter than that percentile x 4
    are removed (replaced by the median of a ring around them) and their radiance integrated
    into an irradiance (3,) at the radiance-weighted centroid direction.
    Returns (image without the sun, sun_direction (3,) or None, sun_irradiance (3,)).
    """
    img = np.asarray(image, np.float32).copy()
    h, w = img.shape[:2]
    lum = img[:, :, :3] @ LUMA.astype(np.float32)
    ref = float(np.percentile(lum, 99.0))
    peak = np.unravel_index(int(np.argmax(lum)), lum.shape)
    if lum[peak] < min_ratio * max(ref, 1e-12):
        return img, None, np.zeros(3)
    d = daylight.latlong_directions(w, h)
    omega = daylight.latlong_solid_angles(w, h)
    cosang = d @ d[peak]
    near = cosang >= np.cos(np.radians(max_angle_deg))
    sun_px = near & (lum > 4.0 * ref)
    ring = (cosang >= np.cos(np.radians(max_angle_deg * 2))) & ~near
    fill = np.median(img[ring], axis=0) if ring.any() else np.zeros(img.shape[2], np.float32)
    excess = np.maximum(img[sun_px] - fill, 0.0)
    e = (excess * omega[sun_px][:, None]).sum(0)
    wgt = (excess[:, :3] @ LUMA) * omega[sun_px]
    c = (d[sun_px] * wgt[:, None]).sum(0)
    c /= max(np.linalg.norm(c), 1e-12)
    img[sun_px] = fill
    return img, c, e[:3].astype(np.float64)


def environment_lighting(path, rotation_deg: float = 0.0, intensity: float = 1.0,
                         window: str = DEFAULT_WINDOW, sun: bool = False) -> Lighting:
    """Lighting from an HDR lat-long file; ``sun=True`` splits the brightest compact region off
    into a shadow-mapped directional sun (as common IBL pipelines do)."""
    if not np.isfinite(intensity) or intensity < 0:
        raise SettingsError(f"environment intensity {intensity} must be >= 0")
    img = read_environment(path)
    if float(img.max()) * float(intensity) > MAX_ENVIRONMENT_RADIANCE:
        raise SettingsError(f"environment intensity {intensity:g} lifts its radiance above "
                            f"{MAX_ENVIRONMENT_RADIANCE:g}")
    img = img * np.float32(intensity)
    if rotation_deg:
        img = rotate_latlong(img, rotation_deg)
    sd, se = np.array([0, 1.0, 0]), np.zeros(3)
    if sun:
        img, d, e = split_sun(img)
        if d is not None:
            sd, se = d, e
    window_weights(2, window)
    return Lighting(project_latlong(img, SKY_BANDS), sd, se, img.astype(np.float32), window,
                    description={"source": "environment", "path": str(path),
                                 "rotation_deg": rotation_deg, "intensity": intensity,
                                 "sun_split": bool(np.any(se > 0))})
