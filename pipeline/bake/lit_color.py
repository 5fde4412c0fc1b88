"""Colour weighted by the light it receives: what a texel mixing several surfaces must store.

The renderer shades a billboard texel as ``colour x (SH . light)``: one colour, one transfer, each
the mean over the texel's covered samples (and, at coarser levels, over the texel's footprint).
The plant it stands for gives the mean of the *products*, ``mean_j(c_j x (T_j . light))``. Where a
texel mixes surfaces whose colour and light go together (a willow's bright leaf strands beside its
dark, shadowed twigs; a sunlit leaf beside a shaded one), the product of the means is darker than
the mean of the products. Measured on the willow under a constant sky (own renderer, per covered
pixel, billboards / original): 0.98 with one transfer everywhere, 0.85 with the real one.

The fix is exact for the sky's constant part (SH band 0, the bulk of the light) and needs no new
texture: the colour is averaged with the weights ``w_j = T_j,DC + delta`` (per RGB channel of the
transfer), ``c = sum(c_j w_j) / sum(w_j)``, so ``c x mean(T_DC) = mean(c_j T_j,DC)`` up to delta.
The bake stores ``X = mean(c_j w_j)`` in the colour's place, lets the mip chain average X and the
SH with the same coverage weights, and divides per level by the SH's DC + delta
(``divide_levels``); the atlas-wide tail of the chain continues from X again (``multiply``) and
divides likewise: every level is then the DC-weighted colour of its footprint. delta (``DELTA_FRACTION`` of the plant's mean DC) keeps a texel whose transfer is 0
(dark to the sky, lit by the sun alone) its plain mean colour. The result is still a convex
combination of the surface colours (the PNG other viewers read stays a colour of the plant).
"""
from __future__ import annotations

import numpy as np

# delta = this fraction of the plant's mean transfer DC (per channel): small enough that the
# weights follow the light, large enough that an unlit texel keeps its plain mean colour
DELTA_FRACTION = 0.01


def dc_weights(coeffs: np.ndarray, n_coeffs: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex weights of ``coeffs`` (V, S, K*C, C = ``n_coeffs``): (V, S, K) DC and (K,) delta."""
    v, s, kc = coeffs.shape
    dc = np.ascontiguousarray(coeffs.reshape(v, s, kc // n_coeffs, n_coeffs)[..., 0], np.float32)
    mean = float(np.abs(dc).mean()) if dc.size else 0.0
    delta = np.full(dc.shape[2], DELTA_FRACTION * max(mean, 1e-6), np.float32)
    return dc, delta


def sample_weights(plant, dc: np.ndarray, delta: np.ndarray, faces: np.ndarray, bary: np.ndarray,
                   side: np.ndarray) -> np.ndarray:
    """(N, 3) weights of N samples on ``faces`` (N,) at barycentrics ``bary`` (N, 2) (corners 1
    and 2), each of transfer side ``side`` (N,): the interpolated DC (clipped at 0) + delta."""
    vid = plant.faces[faces]
    b1, b2 = bary[:, :1], bary[:, 1:]
    d = dc[vid, side[:, None]]  # (N, 3, K)
    w = (1.0 - b1 - b2) * d[:, 0] + b1 * d[:, 1] + b2 * d[:, 2]
    w = np.maximum(w, 0.0) + delta
    return np.broadcast_to(w, (len(w), 3)) if w.shape[1] == 1 else w


def _w(dc: np.ndarray, delta: np.ndarray) -> np.ndarray:
    w = dc + delta
    return np.repeat(w, 3, -1) if w.shape[-1] == 1 else w


def divide(x: np.ndarray, dc: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(..., 3) colour from X (..., 3) and the DC (..., K) of the same texels: X / (DC + delta),
    clipped to [0, 1]."""
    return np.clip(x / np.maximum(_w(dc, delta), 1e-12), 0.0, 1.0)


def multiply(c: np.ndarray, dc: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(..., 3) X from a colour (..., 3): the inverse of ``divide`` (where it did not clip)."""
    return c * _w(dc, delta)


def divide_levels(levels: list[np.ndarray], rgb: slice, dc: list[int], delta: np.ndarray) -> None:
    """In place, per level (H, W, C): the channels ``rgb`` (3, holding X) divided by the channels
    ``dc`` (the SH's DC per transfer channel, 1 or 3 indices) + delta, clipped to [0, 1]."""
    for lev in levels:
        lev[..., rgb] = divide(lev[..., rgb], lev[..., dc], delta)
