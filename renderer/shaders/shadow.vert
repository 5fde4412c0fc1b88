#version 430
in vec3 a_pos;
in vec2 a_uv;
in vec4 i_m0;
in vec4 i_m1;
in vec4 i_m2;
in vec4 i_m3;
in float i_fade;              // level-of-detail cross-fade (lod.glsl)
in uint i_index;              // the instance's index in its prototype (its caster id - base)
uniform mat4 u_lightvp;
out vec2 v_uv;
flat out float v_fade;
flat out int v_inst;
#ifdef RELIEF
in vec3 a_normal;
out vec3 v_world;             // the billboard's plane point (relief.glsl, as billboard.vert's)
out vec3 v_nworld;
flat out float v_hscale;
#endif
void main() {
    v_fade = i_fade;
    mat4 m = mat4(i_m0, i_m1, i_m2, i_m3);
    v_uv = a_uv;
    v_inst = int(i_index);
    vec4 w = m * vec4(a_pos, 1.0);
#ifdef RELIEF
    v_world = w.xyz;
    v_nworld = normalize(mat3(m) * a_normal);
    v_hscale = length(mat3(m) * a_normal);
#endif
    gl_Position = u_lightvp * w;
}
