#version 430
// Alpha-tested depth: leaves cast leaf-shaped shadows, not card-shaped ones.
in vec2 v_uv;
uniform sampler2D u_color;
uniform bool u_alpha_test;
uniform float u_cutoff;
uniform float u_alpha_scale;
void main() {
    if (u_alpha_test && texture(u_color, v_uv).a * u_alpha_scale < u_cutoff) discard;
}
