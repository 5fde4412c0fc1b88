#version 430
// Alpha-tested depth: leaves cast leaf-shaped shadows, not card-shaped ones, with the same
// covered fractions as the main pass (alpha.glsl; one sample per texel here: a hashed cut, no
// gl_SampleMask). Stores the depth and the caster's id (u_caster_base + instance index), so that
// a receiver can leave out its own plant, whose self-shadowing its transfer already holds
// (common.glsl shadow_visibility). The RELIEF variant (renderer/gpu.py SHADOW_VARIANTS) marches
// the sun's ray through a relief billboard's height field, as billboard.frag marches the view
// ray: its leaves cast from where they are drawn, not from the plane that flattens them.
#include "lod.glsl"
#include "alpha.glsl"
// a level-0 texel a step by default (u_shadow_refine 1): pixel steps in a 2048² map cost the
// aspen's frame 6.4 s on llvmpipe, texel steps 4.3 s; finer steps are found coarse to fine
// (relief.glsl relief_refined)
#define RELIEF_REFINE 1
#include "relief.glsl"
flat in float v_fade;
in vec2 v_uv;
flat in int v_inst;
uniform sampler2D u_color;
uniform bool u_alpha_test;
uniform float u_cutoff;
uniform float u_alpha_scale;
uniform float u_lod_shift;        // 1 for billboard atlases (level 0 a mask read as squares, billboard.frag), else 0
uniform float u_caster_base;
#ifdef RELIEF
in vec3 v_world;
in vec3 v_nworld;
flat in float v_hscale;
uniform vec3 u_sun_dir;           // world, to the sun
uniform mat4 u_lightvp;
#endif
out vec2 frag;
void main() {
    if (lod_masked(v_fade)) discard;
    float depth = gl_FragCoord.z;
    if (u_alpha_test) {
        float lod0 = minor_lod(u_color, v_uv);
        float lod = lod0 + u_lod_shift;
        vec2 fw = (abs(dFdx(v_uv)) + abs(dFdy(v_uv))) * vec2(textureSize(u_color, 0));
#ifdef RELIEF
        // both sides' colour textures hold the same cut, so the front's is the mask either way
        bool back = !gl_FrontFacing;
        Relief rl = relief_lookup(v_uv, v_uv, v_world, v_world + u_sun_dir, normalize(back ? -v_nworld : v_nworld),
                                  back, v_hscale, u_color, u_cutoff, lod0);
        // the covered fraction as the main pass takes it (relief.glsl relief_cover)
        if (!cover_one(relief_cover(rl, u_color, fw, lod0), v_inst)) discard;
        // the surface's depth, which the receivers compare with, one march step (rl.tol) away
        // from the sun: a hit lies up to a step off the surface, and the main pass's hits on the
        // same leaves as far, so that without it the relief billboards shadowed themselves (the
        // generated conifer 0.933 of the path tracer's luminance, with it 0.988)
        vec4 clip = u_lightvp * vec4(rl.world - u_sun_dir * rl.tol, 1.0);
        depth = 0.5 * clip.z / clip.w + 0.5;
#else
        // a billboard atlas's level-0 mask as texel squares, as the main pass reads it magnified
        // (billboard.frag); the bilinear cut over-covered the dithered needle texels (1.06x)
        float hard = u_lod_shift > 0.5 ? level0_box(u_color, v_uv, fw, lod)
                                       : level0_cut(u_color, v_uv, u_alpha_scale, u_cutoff, lod);
        if (!cover_one(cover_fraction(hard, alpha_fraction(u_color, v_uv, lod0), lod), v_inst)) discard;
#endif
    }
#ifdef RELIEF
    gl_FragDepth = depth;
#endif
    frag = vec2(depth, u_caster_base + float(v_inst));
}
