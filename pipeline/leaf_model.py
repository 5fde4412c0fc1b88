"""The leaf and bark light model, stated once for the bake, the renderer and the reference.

Per linear RGB channel k, for a surface point with irradiance E_s on the side s it is seen from
and E_o on the other side (W/m^2 or klux, whatever the sky's unit times sr):

* **What the camera sees** on a leaf: c_k (E_s + r_k E_o) / pi, with c the visible colour
  (sRGB-decoded base-colour texture times the linear base_color factor) and
  r_k = transmittance_k / reflectance_k (``transmission_ratio``). On bark: c_k E_s / pi.
* **Light scattered onward** (every ray that is not a camera ray) uses the bounce albedo
  (``bounce_albedo``): a leaf reflects R'_k E_s / pi and transmits T'_k E_o / pi with
  R' = max(reflectance, RHO_FLOOR) and T' = r R' (= transmittance unless the ratio is clipped),
  bark reflects its albedo (``Material.reflectance``). So c / R' is exactly the factor between
  the two (``camera_tint``), for both lobes.
* **Sides** (``has_back_side``): a leaf face is lit and seen on both sides when it is
  double-sided or translucent; bark (even when flagged double-sided: its back is inside the
  branch) and one-sided opaque leaves have a front only (+n, counter-clockwise side); their
  back is black and opaque.
* **Alpha**: a hard cut, texture alpha x base_color alpha >= ``alpha_cutoff(material)``, on the
  full-resolution texture (no coverage blending).
"""
from __future__ import annotations

import numpy as np

from pipeline.model import Material
from pipeline.color import srgb_to_linear

RHO_FLOOR = 1e-4   # reflectance floor under the ratio transmittance / reflectance
RATIO_MAX = 100.0  # ratio ceiling


def alpha_cutoff(m: Material) -> float:
    """The alpha threshold of a material: its cutoff for MASK, at least 0.5 for BLEND, else 0.5."""
    if m.alpha_mode == "MASK":
        return float(m.alpha_cutoff)
    if m.alpha_mode == "BLEND":
        return max(float(m.alpha_cutoff), 0.5)
    return 0.5


def transmission_ratio(m: Material, translucency: bool = True) -> np.ndarray:
    """(3,) float64 r = transmittance / max(reflectance, RHO_FLOOR), clipped to [0, RATIO_MAX];
    zeros for bark, opaque leaves or with translucency off."""
    if m.role != "leaf" or not m.translucent or not translucency:
        return np.zeros(3)
    rho = np.maximum(np.asarray(m.reflectance, np.float64), RHO_FLOOR)
    return np.clip(np.asarray(m.transmittance, np.float64) / rho, 0.0, RATIO_MAX)


def bounce_albedo(m: Material) -> tuple[np.ndarray, np.ndarray]:
    """((3,), (3,)) float64 (R', T'): reflectance and transmittance of light scattered onward."""
    rho = np.maximum(np.asarray(m.reflectance, np.float64), RHO_FLOOR)
    return rho, transmission_ratio(m) * rho


def has_back_side(m: Material, double_sided: bool, two_sided: bool = True) -> bool:
    """True when a face of material m is lit and seen from both sides (see the module doc)."""
    if m.role != "leaf":
        return False
    return bool((double_sided and two_sided) or m.translucent)


def camera_colour(m: Material) -> np.ndarray:
    """(H, W, 4) float32 linear visible colour c (RGB) and alpha of a material's texture times
    its base_color factor, row 0 = top; (1, 1, 4) for an untextured material."""
    base = np.asarray(m.base_color, np.float32).reshape(4)
    if m.texture is None:
        return base.reshape(1, 1, 4).copy()
    t = np.asarray(m.texture)
    rgb = srgb_to_linear(t[..., :3].astype(np.float32) / 255.0)
    a = t[..., 3].astype(np.float32) / 255.0 if t.shape[2] >= 4 else np.ones(t.shape[:2], np.float32)
    return np.concatenate([rgb * base[:3], (a * base[3])[..., None]], -1).astype(np.float32)


def camera_tint(m: Material) -> np.ndarray:
    """(H, W, 3) float32 c / R': what the camera sees over what a bounce ray sees, per texel."""
    rho, _ = bounce_albedo(m)
    return (camera_colour(m)[..., :3] / rho[None, None].astype(np.float32)).astype(np.float32)
