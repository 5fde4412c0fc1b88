#version 430
#include "common.glsl"
#include "alpha.glsl"
centroid in vec2 v_uv;
in vec3 v_world;
in vec3 v_nworld;
flat in int v_inst;
uniform sampler2D u_color;        // SRGB8_ALPHA8: returns linear colour
uniform sampler2D u_color_back;
uniform bool u_has_back;
uniform sampler2DArray u_sh;      // RGBA16F layers: side * u_nl + j
uniform int u_sides;
uniform float u_cutoff;          // the atlas alpha-test cutoff (level 0 is already cut)
const float MASK_CUT = 0.42;
out vec4 frag;
void main() {
    bool back = !gl_FrontFacing;
    vec4 c = (u_has_back && back) ? texture(u_color_back, v_uv) : texture(u_color, v_uv);
    float a0 = (u_has_back && back) ? textureLod(u_color_back, v_uv, 0.0).a : textureLod(u_color, v_uv, 0.0).a;
    // level 0 is the atlas's alpha-test mask (render.py coverage_alpha): its bilinear value is the
    // covered fraction from 1:1 on; magnified 2x and more a hard cut of it at MASK_CUT (a lone
    // texel's bilinear cut at 0.42 covers 0.88 texel, at 0.5 only 0.61; an edge moves 0.08 texel)
    float lod = textureQueryLod(u_color, v_uv).y + 1.0;
    if (!cover_samples(cover_fraction(a0, c.a, MASK_CUT, lod), v_inst)) discard;
    int side = (u_sides == 2 && back) ? 1 : 0;
    vec3 sky = vec3(0.0), sun = vec3(0.0);
    int base = v_inst * 6 * u_nl;
    for (int j = 0; j < u_nl; ++j)
        accumulate(base, texture(u_sh, vec3(v_uv, float(side * u_nl + j))), j, sky, sun);
    vec3 n = back ? -v_nworld : v_nworld;
    float vis = shadow_visibility(v_world, n, v_inst);
    frag = vec4(c.rgb * combine(sky, sun, vis), 1.0);
}
