#version 430
// Alpha-tested depth: leaves cast leaf-shaped shadows, not card-shaped ones. Stores the depth and
// the caster's id (u_caster_base + instance index), so that a receiver can leave out its own
// plant, whose self-shadowing its transfer already holds (common.glsl shadow_visibility).
#include "lod.glsl"
flat in float v_fade;
in vec2 v_uv;
flat in int v_inst;
uniform sampler2D u_color;
uniform bool u_alpha_test;
uniform float u_cutoff;
uniform float u_alpha_scale;
uniform float u_caster_base;
out vec2 frag;
void main() {
    if (lod_masked(v_fade)) discard;
    if (u_alpha_test && texture(u_color, v_uv).a * u_alpha_scale < u_cutoff) discard;
    frag = vec2(gl_FragCoord.z, u_caster_base + float(v_inst));
}
