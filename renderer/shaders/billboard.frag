#version 430
#include "common.glsl"
#include "lod.glsl"
#include "alpha.glsl"
flat in float v_fade;
centroid in vec2 v_uv;
in vec3 v_world;
in vec3 v_nworld;
flat in int v_inst;
flat in vec3 v_sun_local;
in vec3 v_view_local;
uniform sampler2D u_color;        // SRGB8_ALPHA8: returns linear colour
uniform sampler2D u_color_back;
uniform bool u_has_back;
uniform sampler2DArray u_sh;      // RGBA16F layers: side * u_nl + j
uniform int u_sides;
uniform sampler2DArray u_sun;     // RGBA16F layers side * 3 + j: (normal, Mxx), (ratio, Myy),
                                  // (Mzz, Mxy, Mxz, Myz) (mode 3; renderer/packing.py)
uniform sampler2DArray u_bounce;  // RGBA16F layers side * K + k: bounce part of channel k
uniform float u_cutoff;          // cut of the level-0 mask when magnified (gpu.py ATLAS_MASK_CUT)
uniform sampler2DArray u_sunvis;  // RGBA16F layers side * ceil(n / 4) + i / 4: own sun visibility
uniform bool u_own_sun;           // read the plant's own sun shadow from u_sunvis (mode 3)
uniform int u_vis_rings;          // pipeline/model.py SUN_TABLE_RINGS
uniform int u_vis_azimuths;       // pipeline/model.py SUN_TABLE_AZIMUTHS
uniform float u_vis_lowest;       // pipeline/model.py SUN_TABLE_LOWEST (degrees)
uniform int u_vis_bins;           // pipeline/model.py SUN_CORRELATION_BINS
uniform float u_vis_rho[16];      // Atlas.sun_correlation (u_vis_bins values; zeros: the table alone)
uniform float u_vis_floor;        // pipeline/bake/sun_table.py MIN_VIEW_VISIBILITY
uniform float u_vis_view_bias;    // pipeline/bake/sun_table.py VIEW_LOD_BIAS (mip levels)
out vec4 frag;

float vis_at(int side, int i, float bias) {
    int per = (u_vis_rings * u_vis_azimuths + 4) / 4;  // layers per side for rings * azimuths + 1
    return texture(u_sunvis, vec3(v_uv, float(side * per + i / 4)), bias)[i % 4];
}

// The plant's own sun visibility toward d (asset frame, unit): the table of
// pipeline/bake/sun_table.py read bilinearly in (elevation, azimuth), the zenith its top ring;
// table_weights there is the same rule.
float own_sun(int side, vec3 d, float bias) {
    float rings = float(u_vis_rings), az = float(u_vis_azimuths);
    float e = degrees(asin(clamp(d.y, -1.0, 1.0)));
    float gi = clamp((e - u_vis_lowest) * rings / (90.0 - u_vis_lowest), 0.0, rings);
    int i0 = min(int(floor(gi)), u_vis_rings - 1);
    float fi = gi - float(i0);
    float gj = mod(degrees(atan(d.z, d.x)), 360.0) * az / 360.0;
    int j0 = int(floor(gj)) % u_vis_azimuths;
    float fj = gj - floor(gj);
    int j1 = (j0 + 1) % u_vis_azimuths;
    int zen = u_vis_rings * u_vis_azimuths;
    bool top = i0 + 1 >= u_vis_rings;
    int u0 = top ? zen : (i0 + 1) * u_vis_azimuths + j0;
    int u1 = top ? zen : (i0 + 1) * u_vis_azimuths + j1;
    return mix(mix(vis_at(side, i0 * u_vis_azimuths + j0, bias), vis_at(side, i0 * u_vis_azimuths + j1, bias), fj),
               mix(vis_at(side, u0, bias), vis_at(side, u1, bias), fj), fi);
}

// What the camera sees of the texel, lit: T_s + rho (min(1, T_s / T_v) - T_s) (rho < 0: toward
// T_s - max(0, T_v + T_s - 1) / T_v instead), T_v read
// u_vis_view_bias levels coarser (the correlation was fitted so), rho the table's correlation at
// the angle between the camera's and the sun's directions (linear from 1 at 0 degrees through
// the bin centres); pipeline/bake/sun_table.py seen_visibility is the same rule.
float seen_sun(int side, vec3 s, vec3 v) {
    float ts = own_sun(side, s, 0.0);
    float lv = length(v);
    if (lv < 1e-9) return ts;
    v /= lv;
    float tv = own_sun(side, v, u_vis_view_bias);
    float ang = degrees(acos(clamp(dot(s, v), -1.0, 1.0)));
    float step_ = 180.0 / float(u_vis_bins);
    float x = ang / step_ - 0.5;  // in bin-centre units: centre k at x = k
    float rho;
    if (x < 0.0) rho = mix(1.0, u_vis_rho[0], ang / (0.5 * step_));
    else {
        int k = min(int(floor(x)), u_vis_bins - 1);
        int k1 = min(k + 1, u_vis_bins - 1);
        rho = mix(u_vis_rho[k], u_vis_rho[k1], clamp(x - float(k), 0.0, 1.0));
    }
    tv = max(tv, u_vis_floor);
    float room = rho >= 0.0 ? min(1.0, ts / tv) - ts : ts - max(0.0, tv + ts - 1.0) / tv;
    return clamp(ts + rho * room, 0.0, 1.0);
}

void main() {
    if (lod_masked(v_fade)) discard;
    bool back = !gl_FrontFacing;
    bool use_back = u_has_back && back;
    vec4 c = use_back ? texture(u_color_back, v_uv) : texture(u_color, v_uv);
    // level 0 is the atlas's alpha-test mask (gpu.py coverage_alpha): its bilinear value is the
    // covered fraction from 1:1 on (lod + 1 >= 1), magnified 2x and more it is cut hard
    float lod0 = minor_lod(u_color, v_uv);
    float lod = lod0 + 1.0;
    float hard = use_back ? level0_cut(u_color_back, v_uv, 1.0, u_cutoff, lod)
                          : level0_cut(u_color, v_uv, 1.0, u_cutoff, lod);
    float frac = use_back ? alpha_fraction(u_color_back, v_uv, lod0) : alpha_fraction(u_color, v_uv, lod0);
    if (!cover_samples(cover_fraction(hard, frac, lod), v_inst)) discard;
    int side = (u_sides == 2 && back) ? 1 : 0;
    vec3 sky = vec3(0.0), sun = vec3(0.0);
    int base = v_inst * 6 * u_nl;
    for (int j = 0; j < u_nl; ++j)
        accumulate(base, texture(u_sh, vec3(v_uv, float(side * u_nl + j))), j, sky, sun);
    vec3 n = back ? -v_nworld : v_nworld;
    float vis = shadow_visibility(v_world, n, v_inst);
    if (u_sun_mode == 3) {
        float l0 = float(side * 3), b0 = float(side * u_kb);
        // the mean of the unit normals seen, not renormalised, and their second moment
        // (pipeline/bake/stage.py resolve_sun_surface): the spread of n.s about ns.s
        vec4 t0 = texture(u_sun, vec3(v_uv, l0)), t1 = texture(u_sun, vec3(v_uv, l0 + 1.0)),
             t2 = texture(u_sun, vec3(v_uv, l0 + 2.0));
        vec3 ns = t0.xyz;
        float ln = length(ns);
        ns = ln > 1e-6 ? ns : (back ? -1.0 : 1.0) * vec3(0.0, 0.0, 1.0);
        vec3 r = t1.xyz;
        vec3 sd = v_sun_local;
        float ms = t0.w * sd.x * sd.x + t1.w * sd.y * sd.y + t2.x * sd.z * sd.z
                 + 2.0 * (t2.y * sd.x * sd.y + t2.z * sd.x * sd.z + t2.w * sd.y * sd.z);
        float mu = dot(ns, sd);
        float var = ms - mu * mu;
        vec4 y = sh_bands01(v_sun_local);
        vec3 bounce = sun_bounce(texture(u_bounce, vec3(v_uv, b0)),
                                 texture(u_bounce, vec3(v_uv, b0 + float(min(1, u_kb - 1)))),
                                 texture(u_bounce, vec3(v_uv, b0 + float(min(2, u_kb - 1)))), y);
        // with a sun table the shadow map's own-plant texels count as lit (draw_level), the
        // plant's own shadow is the table's
        if (u_own_sun) vis *= seen_sun(side, v_sun_local, v_view_local);
        frag = vec4(c.rgb * combine_direct(sky, sun_direct_spread(ns, var, v_sun_local, r), bounce, vis), 1.0);
    } else {
        frag = vec4(c.rgb * combine(sky, sun, vis), 1.0);
    }
}
