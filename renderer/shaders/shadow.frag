#version 430
// Alpha-tested depth: leaves cast leaf-shaped shadows, not card-shaped ones, with the same
// covered fractions as the main pass (alpha.glsl; one sample per texel here: a hashed cut, no
// gl_SampleMask). Stores the depth and the caster's id (u_caster_base + instance index), so that
// a receiver can leave out its own plant, whose self-shadowing its transfer already holds
// (common.glsl shadow_visibility).
#include "lod.glsl"
#include "alpha.glsl"
flat in float v_fade;
in vec2 v_uv;
flat in int v_inst;
uniform sampler2D u_color;
uniform bool u_alpha_test;
uniform float u_cutoff;
uniform float u_alpha_scale;
uniform float u_lod_shift;        // 1 for billboard atlases (level 0 a mask, billboard.frag), else 0
uniform float u_caster_base;
out vec2 frag;
void main() {
    if (lod_masked(v_fade)) discard;
    if (u_alpha_test) {
        float lod0 = minor_lod(u_color, v_uv);
        float lod = lod0 + u_lod_shift;
        float hard = level0_cut(u_color, v_uv, u_alpha_scale, u_cutoff, lod);
        if (!cover_one(cover_fraction(hard, alpha_fraction(u_color, v_uv, lod0), lod), v_inst)) discard;
    }
    frag = vec2(gl_FragCoord.z, u_caster_base + float(v_inst));
}
