"""The main pass: plants (every level of detail, one instanced draw per part) and the ground,
relit per fragment from the per-instance light buffer and the shadow map (render.py's
docstring has the shading formula)."""
from __future__ import annotations

import moderngl

from renderer.gpu import ATLAS_MASK_CUT, RELIEF_MAX_STEPS
from pipeline.model import SUN_GAIN_BINS, SUN_TABLE_AZIMUTHS, SUN_TABLE_LOWEST, SUN_TABLE_RINGS
from renderer.packing import mat_bytes

# u_self_base of draws whose own plant's shadow counts: below every caster id (ids are >= 0,
# exact in float32 below 2**24 instances), so no texel's caster is "itself"
NOT_SELF = -1.0e9


# u_sun_mode values (shaders/common.glsl)
SUN_MODE_IDS = {"none": 0, "transfer": 1, "paper": 2, "direct": 3}


def draw_sun_mode(frame_mode: int, proto) -> int:
    """The mode a prototype is drawn with: ``direct`` needs the asset's sun data
    (Prototype.sun_split); assets baked before it fall back to ``transfer``."""
    if frame_mode == SUN_MODE_IDS["direct"] and not proto.sun_split:
        return SUN_MODE_IDS["transfer"]
    return frame_mode


def frame_uniforms(r, camera, lighting, shadow, sun_mode: int) -> None:
    """Camera, sun and shadow-map uniforms of both surface programs."""
    vp = mat_bytes(camera.viewproj)
    shadow.texture.use(3)
    for prog in (*r.p_billboards.values(), r.p_mesh):
        r.set_uniform(prog, "u_viewproj", vp)
        r.set_uniform(prog, "u_eye", tuple(float(v) for v in camera.eye))
        r.set_uniform(prog, "u_lightvp", mat_bytes(shadow.lightvp))
        r.set_uniform(prog, "u_shadow", 3)
        r.set_uniform(prog, "u_sun_mode", sun_mode)
        r.set_uniform(prog, "u_sun_dir", tuple(float(v) for v in lighting.sun_direction))
        r.set_uniform(prog, "u_sun_e", tuple(float(v) for v in lighting.sun_irradiance))
        r.set_uniform(prog, "u_normal_offset", float(1.5 * shadow.texel))
        r.set_uniform(prog, "u_depth_bias", float(min(0.5 * shadow.texel / max(shadow.depth_range, 1e-9), 0.01)))
        r.set_uniform(prog, "u_color", 0)
        r.set_uniform(prog, "u_color_back", 1)
        r.set_uniform(prog, "u_sh", 2)
        r.set_uniform(prog, "u_sun", 4)
        r.set_uniform(prog, "u_bounce", 5)
        r.set_uniform(prog, "u_sunvis", 6)
        r.set_uniform(prog, "u_relief", 7)
        r.set_uniform(prog, "u_relief_steps", RELIEF_MAX_STEPS)
        r.set_uniform(prog, "u_vis_rings", SUN_TABLE_RINGS)
        r.set_uniform(prog, "u_vis_lowest", float(SUN_TABLE_LOWEST))
        r.set_uniform(prog, "u_vis_azimuths", SUN_TABLE_AZIMUTHS)
        r.set_uniform(prog, "u_vis_bins", SUN_GAIN_BINS)


def draw_level(r, g, lv, n: int, stats: dict, sun_mode: int = 1, caster_base: float | None = None,
               self_base: float | None = None) -> None:
    """Draw ``n`` uploaded instances of one level ``lv`` of prototype ``g``; ``sun_mode`` its
    u_sun_mode (draw_sun_mode). ``caster_base``: the instances' shadow-map caster-id base, which
    billboards with their own sun table (Atlas.sun_visibility) leave out of their shadow lookup
    in the direct mode: the table holds the plant's own sun shadow. ``self_base``: the batch's
    u_self_base (geometry_pass) for every other part."""
    for p in lv.parts:
        if p.kind == "bb":
            relief = p.textures.get("relief") if r.relief else None
            prog = r.p_billboards["relief" if relief is not None else "flat"]
            p.textures["sh"].use(2)
            sun = p.textures.get("sun")
            if sun is not None:
                sun.use(4)
                p.textures["bounce"].use(5)
            table = p.textures.get("sunvis")
            own = table is not None and sun_mode == SUN_MODE_IDS["direct"] and caster_base is not None
            if own:
                table.use(6)
                r.set_uniform(prog, "u_vis_gain", p.sun_gain)  # padded once (gpu.py SUN_GAIN_UNIFORM)
            base = caster_base if own else self_base
            r.set_uniform(prog, "u_self_base", NOT_SELF if base is None else float(base))
            r.set_uniform(prog, "u_own_sun", own)
            back = p.textures.get("color_back")
            if back is not None:
                back.use(1)
            r.set_uniform(prog, "u_has_back", back is not None)
            r.set_uniform(prog, "u_cutoff", ATLAS_MASK_CUT)  # level 0 uploaded as its cut mask
            r.set_uniform(prog, "u_relief_shadow", bool(r.relief_shadows))
            if relief is not None:
                relief.use(7)
                r.set_uniform(prog, "u_relief_bound", float(p.relief_bound))
        else:
            prog = r.p_mesh
            g.ssbo_transfer[p.part.transfer].bind_to_storage_buffer(1)
            g.ssbo_bounce[p.part.transfer].bind_to_storage_buffer(2)
            r.set_uniform(prog, "u_ratio", tuple(float(v) for v in p.part.ratio))
            r.set_uniform(prog, "u_base_color", tuple(float(v) for v in p.part.base_color))
            r.set_uniform(prog, "u_alpha_test", bool(p.part.alpha_test))
            r.set_uniform(prog, "u_premultiplied", bool(p.premultiplied))
            r.set_uniform(prog, "u_cutoff", float(p.part.cutoff))
            r.set_uniform(prog, "u_front_only", bool(p.part.front_only))
        r.set_uniform(prog, "u_nl", g.nl)
        r.set_uniform(prog, "u_kb", g.proto.channels)
        r.set_uniform(prog, "u_sun_mode", sun_mode)
        r.set_uniform(prog, "u_sides", g.proto.sides)
        p.textures["color"].use(0)
        p.vao(r.ctx, p.kind, prog, lv.inst).render(moderngl.TRIANGLES, instances=n)
        stats["triangles"] += p.n_tri * n
        stats["draw_calls"] += 1


def geometry_pass(r, batches, stats: dict, sun_mode: int = 1) -> None:
    """Depth-tested draw of (ProtoGPU, light buffer, level, instance count, own caster-id base,
    caster-id base) batches; the own base is None where the plant's own shadow counts (its
    transfer lacks it, the ground, or the direct sun mode, whose transfer part holds no sun
    visibility; there billboards with a sun table leave the caster-id base out, draw_level).
    ``sun_mode``: the frame's u_sun_mode (SUN_MODE_IDS)."""
    r.ctx.enable(moderngl.DEPTH_TEST)
    r.ctx.depth_func = "<"  # (the sky pass leaves "<=")
    r.ctx.disable(moderngl.CULL_FACE)
    for g, ssbo, lv, n, self_base, caster_base in batches:
        ssbo.bind_to_storage_buffer(0)
        for prog in (*r.p_billboards.values(), r.p_mesh):
            r.set_uniform(prog, "u_self_base", NOT_SELF if self_base is None else float(self_base))
        draw_level(r, g, lv, n, stats, draw_sun_mode(sun_mode, g.proto), caster_base, self_base)
