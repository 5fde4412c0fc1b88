#version 430
#include "common.glsl"
#include "lod.glsl"
#include "alpha.glsl"
flat in float v_fade;
centroid in vec2 v_uv;
in vec3 v_world;
in vec3 v_nworld;
in vec3 v_sky0;
in vec3 v_sun0;
in vec3 v_sky1;
in vec3 v_sun1;
flat in int v_inst;
uniform sampler2D u_color;        // material texture (SRGB8_ALPHA8) or 1x1 white
uniform vec4 u_base_color;        // linear factor
uniform bool u_alpha_test;
uniform bool u_premultiplied;   // levels >= 1 hold colour x covered fraction (gpu.py PREMULTIPLIED_FROM)
uniform float u_cutoff;          // on texture alpha x base alpha
uniform vec3 u_ratio;
uniform int u_sides;            // the material's translucency tau/rho (mode 3)
uniform bool u_front_only;      // no back side in the leaf model (bark, one-sided opaque leaves)
out vec4 frag;
void main() {
    if (lod_masked(v_fade)) discard;
    // coarse levels hold covered fractions of the cut (gpu.py coverage_alpha); every fragment
    // kept writes gl_SampleMask (cover_samples), opaque ones all of it
    vec4 t;
    float p = 1.0;
    if (u_alpha_test) {  // a uniform: the derivatives stay in uniform control flow
        // colour and covered fraction in one fetch at the footprint's minor axis: on a thin,
        // foreshortened card (a grass blade) the isotropic level averages the card's colour along
        // its length into pixels that see one part of it, and the generated grass came out 0.923
        // of the path tracer's luminance (0.986 so; docs/renderer.md)
        float lod = minor_lod(u_color, v_uv);
        t = textureLod(u_color, v_uv, max(lod, 0.0));  // = alpha_fraction's fetch
        p = cover_fraction(level0_cut(u_color, v_uv, u_base_color.a, u_cutoff, lod), t.a, lod);
        if (u_premultiplied && lod > 0.0) {
            // levels >= 1 premultiplied: the filtered colour x fraction over the filtered
            // fraction; between levels 0 (straight) and 1 each level's colour, then blended
            vec4 t1 = lod >= 1.0 ? t : textureLod(u_color, v_uv, 1.0);
            vec3 c1 = t1.rgb / max(t1.a, 1.0 / 255.0);
            t.rgb = lod >= 1.0 ? c1 : mix(textureLod(u_color, v_uv, 0.0).rgb, c1, lod);
        }
    } else {
        t = texture(u_color, v_uv);
    }
    vec4 c = t * u_base_color;
    if (!cover_samples(p, v_inst)) discard;
    bool back = !gl_FrontFacing;
    if (back && u_front_only) {  // black and opaque from behind (pipeline/leaf_model.py)
        frag = vec4(0.0, 0.0, 0.0, 1.0);
        return;
    }
    vec3 sky = back ? v_sky1 : v_sky0;
    vec3 sun = back ? v_sun1 : v_sun0;
    vec3 n = back ? -v_nworld : v_nworld;
    float vis = shadow_visibility(v_world, n, v_inst);
    if (u_sun_mode == 3) {
        vec3 direct = sun_direct(u_sides == 2 ? n : v_nworld, u_sun_dir, u_ratio);
        frag = vec4(c.rgb * combine_direct(sky, direct, sun, vis), 1.0);
    } else {
        frag = vec4(c.rgb * combine(sky, sun, vis), 1.0);
    }
}
