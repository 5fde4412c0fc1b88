#version 430
// Alpha-tested depth: leaves cast leaf-shaped shadows, not card-shaped ones.
#include "lod.glsl"
flat in float v_fade;
in vec2 v_uv;
uniform sampler2D u_color;
uniform bool u_alpha_test;
uniform float u_cutoff;
uniform float u_alpha_scale;
void main() {
    if (lod_masked(v_fade)) discard;
    if (u_alpha_test && texture(u_color, v_uv).a * u_alpha_scale < u_cutoff) discard;
}
