#version 430
in vec3 a_pos;
in vec3 a_normal;
in vec2 a_uv;
in vec4 i_m0;
in vec4 i_m1;
in vec4 i_m2;
in vec4 i_m3;
in float i_fade;              // level-of-detail cross-fade (lod.glsl)
in uint i_index;
uniform mat4 u_viewproj;
uniform vec3 u_sun_dir;          // world, to the sun
flat out vec3 v_sun_local;       // the same in the asset's frame (the sun atlas's normals)
centroid out vec2 v_uv;
out vec2 v_uv_plane;             // the same, not centroid: its derivatives give the plane's frame (relief.glsl)
flat out float v_hscale;         // world metres per asset metre along the normal (relief heights)
out vec3 v_world;
out vec3 v_nworld;
flat out int v_inst;
flat out float v_fade;
void main() {
    v_fade = i_fade;
    mat4 m = mat4(i_m0, i_m1, i_m2, i_m3);
    vec4 w = m * vec4(a_pos, 1.0);
    v_world = w.xyz;
    v_nworld = normalize(mat3(m) * a_normal);
    v_hscale = length(mat3(m) * a_normal);
    v_sun_local = normalize(transpose(mat3(m)) * u_sun_dir);
    v_uv = a_uv;
    v_uv_plane = a_uv;
    v_inst = int(i_index);
    gl_Position = u_viewproj * w;
}
