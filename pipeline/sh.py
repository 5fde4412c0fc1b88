"""Real spherical harmonics (float64 numpy), projection helpers and analytic zonal coefficients.

Convention (pipeline/model.py): index ``i = l*l + l + m`` for band l = 0..B-1, -l <= m <= l; real
basis built from the complex one as

    Y_{l,m>0} = sqrt(2) (-1)^m Re Y_l^m,   Y_{l,0} = Y_l^0,   Y_{l,m<0} = sqrt(2) (-1)^m Im Y_l^|m|

with the Condon-Shortley phase inside Y_l^m (scipy's convention). For this choice
Y_{1,-1} ~ y, Y_{1,0} ~ z, Y_{1,1} ~ x (-ish signs; see the test against scipy). Polar axis is +Z of
the direction vector; the world's up axis (Y) has no special role in the basis itself.

The associated Legendre functions come from the standard stable recurrences (never factorials), so
the basis stays accurate to high bands in float64 and (the same code in the kernels) in float32.
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.errors import SettingsError


def n_coeffs(bands: int) -> int:
    """Number of SH coefficients for ``bands`` bands (l = 0..bands-1)."""
    return bands * bands


def _norm_table(bands: int) -> np.ndarray:
    """(bands, bands) K[l, m] = sqrt((2l+1)/(4pi) (l-m)!/(l+m)!), m <= l, computed by a product."""
    k = np.zeros((bands, bands))
    for l in range(bands):
        ratio = 1.0  # (l-m)!/(l+m)!
        for m in range(l + 1):
            if m > 0:
                ratio /= (l - m + 1) * (l + m)
            k[l, m] = math.sqrt((2 * l + 1) / (4 * math.pi) * ratio)
    return k


def sh_basis(dirs: np.ndarray, bands: int) -> np.ndarray:
    """Real SH basis at unit directions.

    dirs: (..., 3) unit vectors (x, y, z). Returns (..., bands**2) float64.
    Uses P_m^m = (-1)^m (2m-1)!! (1-z^2)^{m/2} via the running product, then the upward
    recurrence (l-m) P_l^m = z (2l-1) P_{l-1}^m - (l+m-1) P_{l-2}^m, and cos/sin(m phi) from the
    Chebyshev-like recurrence on (x, y) so no atan2 and no division by sin(theta).
    """
    d = np.asarray(dirs, np.float64)
    shape = d.shape[:-1]
    d = d.reshape(-1, 3)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    n = d.shape[0]
    out = np.zeros((n, bands * bands))
    knorm = _norm_table(bands)
    # c_m + i s_m = (x + i y)^m = sin^m(theta) e^{i m phi}; P_m^m carries the (1-z^2)^{m/2} factor
    # already, so use the "sin-free" Legendre Q_l^m = P_l^m / sin^m(theta) times (c_m, s_m).
    cm, sm = np.ones(n), np.zeros(n)
    pmm = np.ones(n)  # Q_m^m = (-1)^m (2m-1)!!
    sqrt2 = math.sqrt(2.0)
    for m in range(bands):
        if m > 0:
            cm, sm = cm * x - sm * y, cm * y + sm * x
            pmm = pmm * (-(2 * m - 1))
        # l = m
        q_lm2 = None
        q_lm1 = pmm.copy() if np.ndim(pmm) else np.full(n, pmm)
        for l in range(m, bands):
            if l == m:
                q = q_lm1
            elif l == m + 1:
                q = z * (2 * m + 1) * q_lm1
                q_lm2, q_lm1 = q_lm1, q
            else:
                q = (z * (2 * l - 1) * q_lm1 - (l + m - 1) * q_lm2) / (l - m)
                q_lm2, q_lm1 = q_lm1, q
            if m == 0:
                out[:, l * l + l] = knorm[l, 0] * q
            else:
                # (-1)^m of the real-basis definition cancels the Condon-Shortley phase in q
                f = sqrt2 * knorm[l, m] * (-1) ** m * q
                out[:, l * l + l + m] = f * cm
                out[:, l * l + l - m] = f * sm
    return out.reshape(shape + (bands * bands,))


def band_of(bands: int) -> np.ndarray:
    """(bands**2,) int band l of each coefficient index."""
    return np.concatenate([np.full(2 * l + 1, l) for l in range(bands)]).astype(np.int64)


def parity(bands: int) -> np.ndarray:
    """(bands**2,) float64 (-1)^l: Y(-w) = parity * Y(w)."""
    return np.where(band_of(bands) % 2 == 0, 1.0, -1.0)


def clamped_cosine_zonal(bands: int) -> np.ndarray:
    """(bands,) zonal coefficients z_l of f(theta) = max(0, cos theta) / pi about +Z.

    z_l = 2 pi K_l int_0^1 P_l(t) t dt / pi. Closed form: z_0 = 1/(2 sqrt(pi)),
    z_1 = 1/sqrt(3 pi) ... computed here from the Legendre moments, exact in float64.
    """
    z = np.zeros(bands)
    for l in range(bands):
        # integral_0^1 P_l(t) t dt: l=0 -> 1/2, l=1 -> 1/3, odd l>1 -> 0,
        # even l>=2 -> (-1)^(l/2+1) (l-2)!! ... use exact Gauss-Legendre (polynomial degree l+1).
        t, w = np.polynomial.legendre.leggauss(l // 2 + 2)
        t = 0.5 * (t + 1.0)
        w = 0.5 * w
        pl = np.polynomial.legendre.legval(t, np.eye(l + 1)[l])
        moment = float(np.sum(w * pl * t))
        z[l] = 2.0 * math.pi * math.sqrt((2 * l + 1) / (4 * math.pi)) * moment / math.pi
    return z


def zonal_rotate(zonal: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """SH coefficients of a zonal function (coefficients ``zonal`` (B,) about +Z) turned to point
    along each unit normal: f_lm = sqrt(4 pi / (2l+1)) z_l Y_lm(n). normals (..., 3) -> (..., B*B)."""
    bands = len(zonal)
    l = band_of(bands)
    scale = np.sqrt(4.0 * math.pi / (2 * l + 1)) * np.asarray(zonal)[l]
    return sh_basis(normals, bands) * scale


def clamped_cosine_coeffs(normals: np.ndarray, bands: int) -> np.ndarray:
    """Exact SH coefficients of max(0, n.w)/pi (the unshadowed diffuse transfer), (..., B*B)."""
    return zonal_rotate(clamped_cosine_zonal(bands), normals)


def evaluate(coeffs: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Reconstruct sum_c coeffs[..., c] Y_c(dirs): coeffs (..., C), dirs (M, 3) -> (..., M)."""
    bands = int(round(math.sqrt(coeffs.shape[-1])))
    return coeffs @ sh_basis(dirs, bands).T


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit directions (for quadrature in tests and projection)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def project(fn, bands: int, n: int = 20000) -> np.ndarray:
    """SH projection of fn(dirs (M,3)) -> (M,) or (M, K) by equal-weight quadrature on n points."""
    d = fibonacci_sphere(n)
    y = sh_basis(d, bands)
    v = np.asarray(fn(d), np.float64)
    return (4.0 * math.pi / n) * (y.T @ v).T


# --------------------------------------------------------------------------------------------
# windowing against ringing

WINDOWS = ("lanczos", "hanning", "none")
DEFAULT_WINDOW = "lanczos"


def window_weights(bands: int, window: str = DEFAULT_WINDOW) -> np.ndarray:
    """(bands**2,) per-coefficient sigma factors of ``window`` for a ``bands``-band expansion:
    ``lanczos`` sinc(l / (B + 1)), ``hanning`` (1 + cos(pi l / (B + 1))) / 2, ``none`` 1. Band 0
    always keeps weight 1, so a constant function is reproduced exactly."""
    if window not in WINDOWS:
        raise SettingsError(f"SH window {window!r} is not one of {', '.join(WINDOWS)}")
    l = band_of(bands).astype(np.float64)
    if window == "none":
        return np.ones_like(l)
    if window == "lanczos":
        return np.sinc(l / (bands + 1))
    return 0.5 * (1.0 + np.cos(np.pi * l / (bands + 1)))


# --------------------------------------------------------------------------------------------
# rotation

_ROTATION_FIT_DIRS = 64  # directions the per-band rotation blocks are fitted on (>= 2B-1 needed)
_ROTATION_FIT_SEED = 12345
_rot_dirs: np.ndarray | None = None


def sh_rotation(rotations: np.ndarray, bands: int) -> np.ndarray:
    """(N, C, C) block-diagonal D with  sh(w -> f(R w)) = D @ sh(f)  for rotations R (N, 3, 3).

    If L holds the SH of a function f in the world frame, D @ L is the SH of the same function
    seen in the local frame of an instance whose local->world rotation is R (its axes are the
    columns of R). Fitted per band by least squares on fixed directions: exact up to rounding,
    because each band is closed under rotation.
    """
    global _rot_dirs
    r = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
    c = bands * bands
    if _rot_dirs is None:
        v = np.random.default_rng(_ROTATION_FIT_SEED).normal(size=(_ROTATION_FIT_DIRS, 3))
        _rot_dirs = v / np.linalg.norm(v, axis=1, keepdims=True)
    y0 = sh_basis(_rot_dirs, bands)  # (M, C)
    rd = np.einsum("nij,mj->nmi", np.transpose(r, (0, 2, 1)), _rot_dirs)  # R^T w
    y1 = sh_basis(rd.reshape(-1, 3), bands).reshape(len(r), len(_rot_dirs), c)
    out = np.zeros((len(r), c, c))
    for l in range(bands):
        s = slice(l * l, (l + 1) * (l + 1))
        pinv = np.linalg.pinv(y0[:, s])  # (2l+1, M)
        # y1[:, :, s] = y0[:, s] @ A^T  ->  A^T = pinv @ y1
        out[:, s, s] = np.transpose(np.einsum("km,nmj->nkj", pinv, y1[:, :, s]), (0, 2, 1))
    return out


def rotate_sh(coeffs: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """SH of f(R^T w) (f turned by the rotation R (3, 3)) from the SH of f; coeffs (..., C)."""
    bands = int(round(math.sqrt(coeffs.shape[-1])))
    # sh(f o R^T)_i = int f(R^T w) Y_i(w) dw = int f(w') Y_i(R w') dw' -> uses Y(R w)
    d = sh_rotation(np.asarray(rotation).T[None], bands)[0]
    return coeffs @ d.T
