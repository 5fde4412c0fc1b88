"""Per-instance level of detail from projected size (``--lod auto --lod-pixels PX``).

Levels of a prototype: 0 the original mesh, 1 the billboard cloud at the preset's error bound,
2.. coarser clouds (scene.Prototype.coarse), each with its geometric error e_k in metres
(the largest distance of a leaf sample from its card).

The screen-space rule (one knob, PX):
  * size s of an instance = its bounding sphere's projected diameter in pixels,
        s = 2 r H / (2 d tan(fov / 2)) = r H / (d tan(fov / 2)),
    r the world radius, d the distance of the sphere centre from the eye, H the image height
    (rotation-invariant: turning the camera never changes a level).
  * the original is drawn while s >= PX; level 1 takes over below PX; level k >= 2 takes over at
        T_k = PX * e_1 / e_k,
    i.e. where its own error projects to as many pixels as level 1's did at its switch (each
    T_k at most T_{k-1} / 2, and T_{k-1} / 4 when errors are unknown).
  * each instance's size is scaled by exp(j), j uniform in [-JITTER, JITTER] from a hash of its
    position, so instances at one distance do not switch together (no ring);
  * hysteresis: the log-size used follows the true one with a lag of up to HYSTERESIS (a
    backlash: a camera wobbling by less than that changes nothing); state kept per instance set.
  * transition band (``--lod-band``, 0 = a hard switch): within a factor (1 + BAND) either side of a switch size both levels are
    drawn with complementary screen-space dither masks (an 8x8 Bayer matrix, shaders/lod.glsl):
    a fraction f of the pixels from the coarser level, 1 - f from the finer one, f rising
    linearly in log-size across the band, so the covered pixels stay the same and nothing pops.

The fade sent to the shaders per drawn instance: 0 = whole; f in (0, 1) = keep pixels whose
dither value is >= f (the finer level, going out); -f = keep those < f (the coarser, coming in).
"""
from __future__ import annotations

import numpy as np

from pipeline.bake.lod_chain import switch_ratios

DEFAULT_PIXELS = 150.0
BAND = 0.25
JITTER = 0.10
HYSTERESIS = 0.02
_MIN_FADE = 1.0 / 128  # below half a dither step a level is not drawn at all


def projected_pixels(centres: np.ndarray, radii: np.ndarray, eye: np.ndarray, fov_deg: float,
                     height: int) -> np.ndarray:
    """(N,) projected diameter in pixels of spheres (N, 3) centres, (N,) radii."""
    d = np.linalg.norm(np.asarray(centres, np.float64) - np.asarray(eye, np.float64), axis=1)
    d = np.maximum(d, 1e-9)
    return np.asarray(radii, np.float64) * height / (d * np.tan(np.radians(fov_deg) / 2))


def switch_sizes(errors: list[float], pixels: float) -> np.ndarray:
    """(L-1,) decreasing sizes in pixels at which level k (k = 1..L-1) takes over from k-1;
    errors[k-1] = e_k in metres (0 / unknown allowed). The ratios are the bake's
    (pipeline.bake.lod_chain.switch_ratios: it bakes each level's texel density by them)."""
    return float(pixels) * switch_ratios(errors)


def position_hash(positions: np.ndarray) -> np.ndarray:
    """(N,) in [0, 1): a hash of positions (N, 3) quantised to millimetres (splitmix64)."""
    q = np.round(np.asarray(positions, np.float64) * 1000.0).astype(np.int64).view(np.uint64)
    with np.errstate(over="ignore"):
        h = q[:, 0] * np.uint64(0x9E3779B97F4A7C15) ^ q[:, 1] * np.uint64(0xBF58476D1CE4E5B9) \
            ^ q[:, 2] * np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(30)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(27)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def hold(previous: np.ndarray | None, log_size: np.ndarray, hysteresis: float = HYSTERESIS) -> np.ndarray:
    """Backlash hysteresis: the held log-size moves only as far as needed to stay within
    ``hysteresis`` of the true one."""
    if previous is None or previous.shape != log_size.shape:
        return log_size.copy()
    return np.clip(previous, log_size - hysteresis, log_size + hysteresis)


def level_coordinate(log_size: np.ndarray, switches: np.ndarray, band: float = BAND) -> np.ndarray:
    """(N,) continuous level: integer k = level k alone, k + f = level k with a fraction f of
    level k + 1 mixed in (inside a transition band)."""
    lam = np.zeros_like(log_size)
    w = np.log1p(band)
    for t in np.log(np.asarray(switches, np.float64)):
        lam += (log_size < t) if w <= 0 else np.clip((t + w - log_size) / (2 * w), 0.0, 1.0)
    return lam


def level_batches(lam: np.ndarray, n_levels: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per level (instance indices, fades) from level coordinates (N,); see the module
    docstring for the fade encoding."""
    lam = np.clip(lam, 0, n_levels - 1)
    lo = np.floor(lam).astype(np.int64)
    f = lam - lo
    top = lo >= n_levels - 1
    f[top] = 0.0
    lo[top] = n_levels - 1
    out = []
    for k in range(n_levels):
        whole = (lo == k) & (f < _MIN_FADE)
        going = (lo == k) & (f >= _MIN_FADE) & (f <= 1 - _MIN_FADE)
        coming = (lo == k - 1) & (f >= _MIN_FADE)
        promoted = (lo == k - 1) & (f > 1 - _MIN_FADE)
        idx = np.concatenate([np.nonzero(whole | promoted)[0], np.nonzero(going)[0], np.nonzero(coming & ~promoted)[0]])
        fade = np.concatenate([np.zeros(int((whole | promoted).sum())), f[going], -f[coming & ~promoted]])
        out.append((idx, fade.astype(np.float32)))
    return out


def instance_levels(centres, radii, eye, fov_deg, height, errors, pixels=DEFAULT_PIXELS,
                    held=None, band=BAND, jitter=JITTER, hysteresis=HYSTERESIS):
    """(level coordinates (N,), held log-sizes (N,)) of instances (sphere centres (N, 3) and radii
    (N,)) for a prototype whose levels 1.. have errors ``errors`` (metres)."""
    s = projected_pixels(centres, radii, eye, fov_deg, height)
    log_s = np.log(np.maximum(s, 1e-9)) + jitter * (2 * position_hash(centres) - 1)
    log_s = hold(held, log_s, hysteresis)
    return level_coordinate(log_s, switch_sizes(errors, pixels), band), log_s
