#version 430
// Alpha-tested depth: leaves cast leaf-shaped shadows, not card-shaped ones. Stores the depth and
// the caster's id (u_caster_base + instance), so that a receiver can leave out its own plant,
// whose self-shadowing its transfer already holds (common.glsl shadow_visibility).
#include "alpha.glsl"
in vec2 v_uv;
flat in int v_inst;
uniform sampler2D u_color;
uniform bool u_alpha_test;
uniform float u_cutoff;
uniform float u_alpha_scale;
uniform float u_caster_base;
out vec2 frag;
void main() {
    vec4 t = texture(u_color, v_uv);
    float lod = textureQueryLod(u_color, v_uv).y;
    float a0 = textureLod(u_color, v_uv, 0.0).a * u_alpha_scale;
    float p = u_alpha_test ? cover_fraction(a0, t.a, u_cutoff, lod) : 1.0;
    if (!cover_samples(p, v_inst)) discard;
    frag = vec2(gl_FragCoord.z, u_caster_base + float(v_inst));
}
