"""The plant surface as a Mitsuba BSDF: diffuse reflection and transmission with the bounce
albedo, a hard alpha cut, and the camera tint (pipeline/leaf_model.py).

Mitsuba has no diffuse transmitter in every version and no notion of "camera ray" in a BSDF,
so this small Python BSDF (it runs vectorised in the llvm variant) carries everything the
reference integrator (``integrator.py``) asks of a surface:

* ``sample`` / ``eval`` / ``pdf``: Lambertian reflection R'/pi on the side the light comes
  from and, on faces with a back side, Lambertian transmission T'/pi to the other side;
  one-sided faces scatter only on their front (+n) side and are black from behind.
* ``eval_null_transmission``: 1 where the texture alpha is below the cutoff (a cut-out: the
  ray goes on unchanged), else 0. Alpha is looked up bilinearly in the full-resolution texture
  and cut there, as the rasteriser's alpha test does at level 0.
* ``eval_diffuse_reflectance``: stands for the **camera tint** c / R' (visible colour over
  bounce reflectance). The integrator multiplies a camera ray's throughput by it at the first
  surface it stops on, which turns the bounce BSDF into what the camera sees,
  c (E_s + r E_o) / pi, exactly (both lobes scale by c / R' because T' = r R').

Local frame: Mitsuba's shading frame of a mesh without normals is the geometric normal
cross(p1 - p0, p2 - p0), the same front side as the pipeline's.
"""
from __future__ import annotations

import numpy as np

from pipeline.color import LUMA
from renderer.pathtrace.variant import dr, mi



def bitmap_texture(data: np.ndarray, filter_type: str = "bilinear"):
    """A Mitsuba bitmap texture of (H, W, C) float32 linear values, row 0 = top (v = 0)."""
    arr = np.ascontiguousarray(np.asarray(data, np.float32))
    return mi.load_dict({"type": "bitmap", "bitmap": mi.Bitmap(arr), "raw": True,
                         "filter_type": filter_type, "wrap_mode": "repeat"})


class PlantSurface(mi.BSDF):
    """reflectance / transmittance: (3,) bounce albedo R', T'; tint: (H, W, 3) camera tint;
    alpha: (H, W) alpha or None (opaque); cutoff: alpha threshold; two_sided: back side."""

    def __init__(self, reflectance, transmittance, tint: np.ndarray, alpha: np.ndarray | None,
                 cutoff: float, two_sided: bool):
        mi.BSDF.__init__(self, mi.Properties())
        self.R = mi.Color3f(*[float(v) for v in reflectance])
        self.T = mi.Color3f(*[float(v) for v in transmittance])
        lr, lt = float(LUMA @ np.asarray(reflectance)), float(LUMA @ np.asarray(transmittance))
        self.two_sided = bool(two_sided)
        self.p_trans = lt / (lr + lt) if (self.two_sided and lr + lt > 0) else 0.0
        self.tint = bitmap_texture(tint)
        self.alpha = None if alpha is None else bitmap_texture(np.asarray(alpha, np.float32)[..., None])
        self.cutoff = float(cutoff)
        flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        if self.two_sided:
            flags = flags | mi.BSDFFlags.DiffuseTransmission | mi.BSDFFlags.BackSide
        self.m_flags = flags
        self.m_components = [flags]

    # -- the lobes ----------------------------------------------------------------------
    def _f(self, si, wo):
        ci, co = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
        if self.two_sided:
            alb = dr.select(ci * co > 0, self.R, self.T)
            return alb * dr.inv_pi * dr.abs(co)
        return dr.select((ci > 0) & (co > 0), self.R * dr.inv_pi * co, mi.Color3f(0.0))

    def _pdf(self, si, wo):
        ci, co = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
        if self.two_sided:
            p = dr.select(ci * co > 0, 1.0 - self.p_trans, self.p_trans)
            return p * dr.abs(co) * dr.inv_pi
        return dr.select((ci > 0) & (co > 0), co * dr.inv_pi, 0.0)

    def sample(self, ctx, si, sample1, sample2, active=True):
        ci = mi.Frame3f.cos_theta(si.wi)
        wo = mi.warp.square_to_cosine_hemisphere(sample2)
        bs = dr.zeros(mi.BSDFSample3f)
        if self.two_sided:
            trans = sample1 < self.p_trans
            flip = (ci < 0) ^ trans
            wo = mi.Vector3f(wo.x, wo.y, dr.select(flip, -wo.z, wo.z))
            pick = dr.select(trans, self.p_trans, 1.0 - self.p_trans)
            weight = dr.select(trans, self.T, self.R) / dr.maximum(pick, 1e-12)
            bs.pdf = pick * dr.abs(wo.z) * dr.inv_pi
            bs.sampled_type = dr.select(trans, mi.UInt32(+mi.BSDFFlags.DiffuseTransmission),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
            valid = active & (ci != 0) & (bs.pdf > 0)
        else:
            weight = mi.Color3f(self.R)
            bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            valid = active & (ci > 0) & (bs.pdf > 0)
        bs.wo = wo
        bs.eta = 1.0
        bs.sampled_component = mi.UInt32(0)
        bs.pdf = dr.select(valid, bs.pdf, 0.0)
        return bs, dr.select(valid, weight, mi.Color3f(0.0))

    def eval(self, ctx, si, wo, active=True):
        return dr.select(active, self._f(si, wo), mi.Color3f(0.0))

    def pdf(self, ctx, si, wo, active=True):
        return dr.select(active, self._pdf(si, wo), 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    # -- what the integrator asks besides the lobes -------------------------------------
    def eval_null_transmission(self, si, active=True):
        if self.alpha is None:
            return mi.Color3f(0.0)
        cut = self.alpha.eval_1(si, active) < self.cutoff
        return dr.select(cut, mi.Color3f(1.0), mi.Color3f(0.0))

    def eval_diffuse_reflectance(self, si, active=True):
        return self.tint.eval(si, active)

    def traverse(self, callback):
        pass

    def to_string(self):
        return f"PlantSurface[two_sided={self.two_sided}, cutoff={self.cutoff}]"
