"""The reference path tracer: Mitsuba's scene, sampler, film, emitters and ray tracing, with
the one thing no built-in integrator does: the camera-ray / bounce-ray split of the leaf model.

Per camera sample (unidirectional path tracing, next-event estimation with multiple importance
sampling, power heuristic, as Mitsuba's ``path`` integrator):

* A surface whose alpha is cut (``eval_null_transmission`` = 1) is passed through unchanged;
  it costs no bounce. Up to ``max_transparent`` of them per path segment, shadow rays included
  (they walk the cut-outs the same way), so a ray through a whole crown is not cut short.
* At the first surface a camera ray stops on, the throughput is multiplied by the surface's
  camera tint c / R' (``bsdf.PlantSurface``): from there on every scattering uses the bounce
  albedo R', T'. The result is c (E_s + r E_o) / pi on the visible surface, with E the full
  path-traced irradiance (sky, sun, shadows, translucency, interreflection).
* Camera rays that escape return no radiance and are not ``valid``: the film's alpha is the
  coverage, its colour premultiplied by it.
* Russian roulette from ``rr_depth`` bounces; at most ``max_depth`` scattering events.
"""
from __future__ import annotations

from renderer.pathtrace.variant import dr, mi

MAX_DEPTH = 12
MAX_TRANSPARENT = 512
RR_DEPTH = 4


def _mis(a, b):
    a2 = a * a
    return dr.detach(dr.select(a2 > 0, a2 / (a2 + b * b), 0.0))


class ReferenceIntegrator(mi.SamplingIntegrator):
    def __init__(self, max_depth: int = MAX_DEPTH, max_transparent: int = MAX_TRANSPARENT,
                 rr_depth: int = RR_DEPTH):
        mi.SamplingIntegrator.__init__(self, mi.Properties())
        self.max_depth = int(max_depth)
        self.max_transparent = int(max_transparent)
        self.rr_depth = int(rr_depth)

    @dr.syntax
    def _visible(self, scene, si, d, active):
        """Bool: the ray from si along d escapes, walking through cut-out surfaces."""
        ray = si.spawn_ray(d)
        vis = mi.Bool(active)
        go = mi.Bool(active)
        n = mi.UInt32(0)
        while go:
            h = scene.ray_intersect(ray, go)
            hit = h.is_valid()
            b = h.bsdf(ray)
            blocked = hit & (b.eval_null_transmission(h, go & hit).x < 0.5)
            vis = vis & ~(go & blocked)
            n += 1
            go = go & hit & ~blocked & (n < self.max_transparent)
            ray = h.spawn_ray(d)
        return vis

    @dr.syntax
    def sample(self, scene, sampler, ray_, medium=None, active=True):
        ctx = mi.BSDFContext()
        env = scene.environment()
        ray = mi.Ray3f(ray_)
        L = mi.Spectrum(0.0)
        beta = mi.Spectrum(1.0)
        depth = mi.UInt32(0)
        passes = mi.UInt32(0)
        covered = mi.Bool(False)
        active = mi.Bool(active)
        prev_si = dr.zeros(mi.Interaction3f)
        prev_pdf = mi.Float(1.0)
        while active:
            si = scene.ray_intersect(ray, active)
            hit = si.is_valid()
            if env is not None:
                esc = active & ~hit & (depth > 0)
                ds_e = mi.DirectionSample3f(scene, si, prev_si)
                em_pdf = scene.pdf_emitter_direction(prev_si, ds_e, esc)
                L = dr.select(esc, L + beta * _mis(prev_pdf, em_pdf) * env.eval(si, esc), L)
            bsdf = si.bsdf(ray)
            live = active & hit
            opaque = live & (bsdf.eval_null_transmission(si, live).x < 0.5)
            cut = live & ~opaque
            first = opaque & (depth == 0)
            beta = dr.select(first, beta * bsdf.eval_diffuse_reflectance(si, first), beta)
            covered = covered | first
            # next-event estimation
            ds, em_w = scene.sample_emitter_direction(si, sampler.next_2d(opaque), False, opaque)
            nee = opaque & (ds.pdf != 0)
            vis = self._visible(scene, si, ds.d, nee)
            wo = si.to_local(ds.d)
            f, bpdf = bsdf.eval_pdf(ctx, si, wo, nee)
            w_l = dr.select(ds.delta, 1.0, _mis(ds.pdf, bpdf))
            L = dr.select(nee & vis, L + beta * f * em_w * w_l, L)
            # continue the path
            bs, bw = bsdf.sample(ctx, si, sampler.next_1d(opaque), sampler.next_2d(opaque), opaque)
            beta = dr.select(opaque, beta * bw, beta)
            prev_pdf = dr.select(opaque, bs.pdf, prev_pdf)
            prev_si = mi.Interaction3f(si)
            ray = dr.select(opaque, si.spawn_ray(si.to_world(bs.wo)), si.spawn_ray(ray.d))
            depth = dr.select(opaque, depth + 1, depth)
            passes = dr.select(cut, passes + 1, mi.UInt32(0))
            # Russian roulette
            rr = opaque & (depth >= self.rr_depth)
            q = dr.minimum(dr.max(beta), 0.95)
            survive = sampler.next_1d(rr) < q
            beta = dr.select(rr & survive, beta / q, beta)
            active = (cut & (passes < self.max_transparent)) | (
                opaque & (bs.pdf > 0) & (depth < self.max_depth) & (~rr | survive)
                & (dr.max(beta) > 0))
        return L, covered, []

    def aov_names(self):
        return []

    def to_string(self):
        return f"ReferenceIntegrator[max_depth={self.max_depth}, max_transparent={self.max_transparent}]"
