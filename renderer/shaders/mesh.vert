#version 430
// Per-vertex transfer (original LoD, bark, ground): the SH products are linear in the
// coefficients, so they are formed per vertex and interpolated; the clamp is per fragment.
#include "common.glsl"
layout(std430, binding = 1) readonly buffer Transfer { vec4 tr[]; };
layout(std430, binding = 2) readonly buffer Bounce { vec4 bn[]; };  // (v*S + s)*K + k (mode 3)
in vec3 a_pos;
in vec3 a_normal;
in vec2 a_uv;
in uint a_vid;
in vec4 i_m0;
in vec4 i_m1;
in vec4 i_m2;
in vec4 i_m3;
in float i_fade;              // level-of-detail cross-fade (lod.glsl)
in uint i_index;
uniform mat4 u_viewproj;
uniform int u_sides;
centroid out vec2 v_uv;
out vec3 v_world;
out vec3 v_nworld;
out vec3 v_sky0;
out vec3 v_sun0;
out vec3 v_sky1;
out vec3 v_sun1;
flat out float v_fade;
flat out int v_inst;
void main() {
    v_fade = i_fade;
    mat4 m = mat4(i_m0, i_m1, i_m2, i_m3);
    vec4 w = m * vec4(a_pos, 1.0);
    v_world = w.xyz;
    v_nworld = normalize(mat3(m) * a_normal);
    v_uv = a_uv;
    v_inst = int(i_index);
    int base = int(i_index) * 6 * u_nl;
    int v0 = int(a_vid) * u_sides * u_nl;
    vec3 sky0 = vec3(0.0), sun0 = vec3(0.0), sky1 = vec3(0.0), sun1 = vec3(0.0);
    for (int j = 0; j < u_nl; ++j) {
        accumulate(base, tr[v0 + j], j, sky0, sun0);
        if (u_sides == 2) accumulate(base, tr[v0 + u_nl + j], j, sky1, sun1);
    }
    if (u_sun_mode == 3) {  // the sun terms are the bounce part alone: the direct sun is per fragment
        vec4 y = sh_bands01(normalize(transpose(mat3(m)) * u_sun_dir));
        int b0 = int(a_vid) * u_sides * u_kb;
        int k1 = min(1, u_kb - 1), k2 = min(2, u_kb - 1);
        sun0 = sun_bounce(bn[b0], bn[b0 + k1], bn[b0 + k2], y);
        if (u_sides == 2) sun1 = sun_bounce(bn[b0 + u_kb], bn[b0 + u_kb + k1], bn[b0 + u_kb + k2], y);
    }
    if (u_sides == 1) { sky1 = sky0; sun1 = sun0; }
    v_sky0 = sky0; v_sun0 = sun0; v_sky1 = sky1; v_sun1 = sun1;
    gl_Position = u_viewproj * w;
}
