"""Skies and HDR environments projected to spherical harmonics, and the sun kept out of them.

SH basis: real spherical harmonics, index ``i = l*l + l + m`` (pipeline/model.py), in the
standard real form of the complex ``scipy.special.sph_harm_y`` (Condon-Shortley phase cancelled)
with the polar axis along world **+Z** and azimuth phi = atan2(y, x), i.e. evaluated on the
world-frame direction vector as is: Y_1,-1 ~ y, Y_1,0 ~ z, Y_1,1 ~ x.

Ringing: a truncated SH expansion of a sky with sharp features (horizon, a bright region) rings
(negative lobes). Coefficients are multiplied per band by a window ("sigma factors"):
``lanczos`` sigma_l = sinc(l / (B + 1)), ``hanning`` sigma_l = (1 + cos(pi l / (B + 1))) / 2, or
``none``. Band 0 always keeps weight 1, so constant environments are reproduced exactly. The sun is
never put into SH (NOTES.md: it breaks SH); `split_sun` cuts the brightest compact region of an
HDR out into a directional light instead.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from math import factorial
from pathlib import Path

import numpy as np

from pipeline import daylight
from pipeline import sh as _pipeline_sh
from pipeline.bake.texture_io import write_via_memory
from pipeline.errors import InputError, SettingsError

WINDOWS = ("lanczos", "hanning", "none")
# brightest environment radiance accepted (any real sky, the sun disk included, is far below;
# float32 sums and products of larger values overflow to Inf and give garbage images)
MAX_ENVIRONMENT_RADIANCE = 1e12
DEFAULT_WINDOW = "lanczos"


# --------------------------------------------------------------------------------------------
# basis
# --------------------------------------------------------------------------------------------

def sh_basis(directions: np.ndarray, bands: int) -> np.ndarray:
    """(N, bands**2) float64 real SH at unit directions (N, 3): the project's one basis
    (pipeline.sh, the same the transfer is computed in)."""
    return _pipeline_sh.sh_basis(np.asarray(directions, np.float64).reshape(-1, 3), bands)


def band_of(bands: int) -> np.ndarray:
    """(bands**2,) int band index l of each coefficient."""
    return np.concatenate([np.full(2 * l + 1, l) for l in range(bands)])


def window_weights(bands: int, window: str = DEFAULT_WINDOW) -> np.ndarray:
    """(bands**2,) per-coefficient sigma factors of ``window`` for a ``bands``-band expansion."""
    if window not in WINDOWS:
        raise SettingsError(f"SH window {window!r} is not one of {', '.join(WINDOWS)}")
    l = band_of(bands).astype(np.float64)
    if window == "none":
        return np.ones_like(l)
    if window == "lanczos":
        return np.sinc(l / (bands + 1))
    return 0.5 * (1.0 + np.cos(np.pi * l / (bands + 1)))


def cosine_lobe(normal: np.ndarray, bands: int) -> np.ndarray:
    """(bands**2,) SH of max(0, n.w) / pi (unoccluded diffuse transfer of a surface facing n)."""
    a = np.zeros(bands)
    a[0] = np.pi
    if bands > 1:
        a[1] = 2 * np.pi / 3
    for l in range(2, bands):
        if l % 2 == 0:  # Ramamoorthi & Hanrahan 2001
            a[l] = 2 * np.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * (
                factorial(l) / (2 ** l * factorial(l // 2) ** 2))
    return a[band_of(bands)] * sh_basis(np.asarray(normal)[None], bands)[0] / np.pi


# --------------------------------------------------------------------------------------------
# rotation
# --------------------------------------------------------------------------------------------

_ROT_DIRS = None


def sh_rotation(rotations: np.ndarray, bands: int) -> np.ndarray:
    """(N, C, C) block-diagonal D with  sh(w -> f(R w)) = D @ sh(f)  for rotations R (N,3,3).

    I.e. if L holds the SH of a function f in the world frame, D @ L is the SH of the same
    function seen in the local frame of an instance whose local->world rotation is R (its axes
    are the columns of R). Fitted per band by least squares on fixed directions (exact: each
    band is closed under rotation).
    """
    global _ROT_DIRS
    r = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
    c = bands * bands
    if _ROT_DIRS is None:
        rng = np.random.default_rng(12345)
        v = rng.normal(size=(64, 3))
        _ROT_DIRS = v / np.linalg.norm(v, axis=1, keepdims=True)
    y0 = sh_basis(_ROT_DIRS, bands)  # (M, C)
    rd = np.einsum("nij,mj->nmi", np.transpose(r, (0, 2, 1)), _ROT_DIRS)  # R^T w
    y1 = sh_basis(rd.reshape(-1, 3), bands).reshape(len(r), len(_ROT_DIRS), c)
    out = np.zeros((len(r), c, c))
    for l in range(bands):
        s = slice(l * l, (l + 1) * (l + 1))
        pinv = np.linalg.pinv(y0[:, s])  # (2l+1, M)
        # y1[:, :, s] = y0[:, s] @ A^T  ->  A^T = pinv @ y1
        out[:, s, s] = np.transpose(np.einsum("km,nmj->nkj", pinv, y1[:, :, s]), (0, 2, 1))
    return out


def rotate_sh(coeffs: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """SH of f(R^T w) (f rotated by R) from the SH of f; coeffs (..., C)."""
    c = coeffs.shape[-1]
    bands = int(round(np.sqrt(c)))
    # sh(f o R^T)_i = int f(R^T w) Y_i(w) dw = int f(w') Y_i(R w') dw' -> uses Y(R w)
    d = sh_rotation(np.asarray(rotation).T[None], bands)[0]
    return coeffs @ d.T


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
    lum = img[:, :, :3] @ daylight._RGB_LUMA.astype(np.float32)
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
    wgt = (excess[:, :3] @ daylight._RGB_LUMA) * omega[sun_px]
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
