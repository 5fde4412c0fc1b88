#version 430
#include "common.glsl"
#include "lod.glsl"
#include "alpha.glsl"
#include "relief.glsl"
flat in float v_fade;
centroid in vec2 v_uv;
in vec2 v_uv_plane;
flat in float v_hscale;
in vec3 v_world;
in vec3 v_nworld;
flat in int v_inst;
flat in vec3 v_sun_local;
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
uniform int u_vis_bins;           // pipeline/model.py SUN_GAIN_BINS
uniform float u_vis_gain[16];     // Atlas.sun_gain (u_vis_bins values; ones: the table alone;
                                  // renderer/gpu.py SUN_GAIN_UNIFORM is this length)
uniform vec3 u_eye;               // world camera position
uniform bool u_relief_shadow;     // the shadow map holds relief billboards' surfaces (shadow.frag)
uniform mat4 u_viewproj;          // (billboard.vert's): the relief's depth
out vec4 frag;

// where the textures are read (relief.glsl; v_uv when flat) and the footprint's derivatives
vec2 g_uv, g_dx, g_dy;

vec4 tex_at(sampler2DArray t, float layer) {
    return textureGrad(t, vec3(g_uv, layer), g_dx, g_dy);
}

float vis_at(int side, int i) {
    int per = (u_vis_rings * u_vis_azimuths + 4) / 4;  // layers per side for rings * azimuths + 1
    return tex_at(u_sunvis, float(side * per + i / 4))[i % 4];
}

// The plant's own sun visibility toward d (asset frame, unit): the table of
// pipeline/bake/sun_table.py read bilinearly in (elevation, azimuth), the zenith its top ring;
// table_weights there is the same rule.
float own_sun(int side, vec3 d) {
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
    return mix(mix(vis_at(side, i0 * u_vis_azimuths + j0), vis_at(side, i0 * u_vis_azimuths + j1), fj),
               mix(vis_at(side, u0), vis_at(side, u1), fj), fi);
}

// The table's gain at the angle between the camera and the sun (pipeline/bake/sun_gain.py
// gain_at: linear between bin centres, the end values beyond them)
float gain_at(vec3 view, vec3 sun) {
    float lv = length(view);
    if (lv < 1e-9) return 1.0;
    float ang = degrees(acos(clamp(dot(view / lv, sun), -1.0, 1.0)));
    float x = clamp(ang * float(u_vis_bins) / 180.0 - 0.5, 0.0, float(u_vis_bins - 1));
    int k = min(int(floor(x)), u_vis_bins - 1);
    int k1 = min(k + 1, u_vis_bins - 1);
    return mix(u_vis_gain[k], u_vis_gain[k1], x - float(k));
}

void main() {
    if (lod_masked(v_fade)) discard;
    bool back = !gl_FrontFacing;
    bool use_back = u_has_back && back;
    // level 0 is the atlas's alpha-test mask (gpu.py coverage_alpha): its bilinear value is the
    // covered fraction from 1:1 on, magnified 2x and more its texels are squares (relief_cover)
    float lod0 = minor_lod(u_color, v_uv);
    vec3 n_side = normalize(back ? -v_nworld : v_nworld);
#ifdef RELIEF
    Relief rl = use_back ? relief_lookup(v_uv, v_uv_plane, v_world, u_eye, n_side, back, v_hscale, u_color_back, u_cutoff, lod0)
                         : relief_lookup(v_uv, v_uv_plane, v_world, u_eye, n_side, back, v_hscale, u_color, u_cutoff, lod0);
#else
    Relief rl = Relief(v_uv, v_world, -1.0, false, false, 0.0);
#endif
    g_uv = rl.uv;
    g_dx = dFdx(v_uv);
    g_dy = dFdy(v_uv);
    // the colour of the surface seen (the other side's where the ray met that one; the light
    // stays this side's), the alpha either texture's: both hold the same cut
    bool back_colour = u_has_back && (back != rl.far_layer);
    vec4 c = back_colour ? textureGrad(u_color_back, g_uv, g_dx, g_dy) : textureGrad(u_color, g_uv, g_dx, g_dy);
    // the covered fraction (relief.glsl relief_cover: the mask's texels as squares when magnified)
    vec2 fw = (abs(g_dx) + abs(g_dy)) * vec2(textureSize(u_color, 0));
    float p = use_back ? relief_cover(rl, u_color_back, fw, lod0) : relief_cover(rl, u_color, fw, lod0);
    if (!cover_samples(p, v_inst)) discard;
#ifdef RELIEF
    // the depth of the surface seen (the window's default depth range), so that billboards
    // crossing each other hide their leaves as the leaves do each other
    vec4 clip = u_viewproj * vec4(rl.world, 1.0);
    gl_FragDepth = 0.5 * clip.z / clip.w + 0.5;
#endif
    int side = (u_sides == 2 && back) ? 1 : 0;
    vec3 sky = vec3(0.0), sun = vec3(0.0);
    int base = v_inst * 6 * u_nl;
    for (int j = 0; j < u_nl; ++j)
        accumulate(base, tex_at(u_sh, float(side * u_nl + j)), j, sky, sun);
    vec3 n = back ? -v_nworld : v_nworld;
    // the shadow map holds the surfaces the relief draws (shadow.frag marches the sun's ray as
    // relief.glsl the view's), so the surface point seen looks itself up, as a mesh leaf does.
    // Where it holds the planes (RenderSettings.relief_shadows off) the surface point would fall
    // in its own billboard's shadow (the aspen 8 % too dark), and the plane point under it would
    // take its sun shadow from beside it (what shadows a leaf lies on its sun ray): the plane
    // point on the sun's ray through the surface point, on the plane where the sun grazes it.
    vec3 sp = rl.world;
    float sn = dot(u_sun_dir, n);
    if (!u_relief_shadow) sp = abs(sn) > 0.1 ? rl.world + u_sun_dir * (dot(v_world - rl.world, n) / sn) : v_world;
    float vis = shadow_visibility(sp, n, v_inst);
    if (u_sun_mode == 3) {
        float l0 = float(side * 3), b0 = float(side * u_kb);
        // the mean of the unit normals seen, not renormalised, and their second moment
        // (pipeline/bake/stage.py resolve_sun_surface): the spread of n.s about ns.s
        vec4 t0 = tex_at(u_sun, l0), t1 = tex_at(u_sun, l0 + 1.0), t2 = tex_at(u_sun, l0 + 2.0);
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
        vec3 bounce = sun_bounce(tex_at(u_bounce, b0), tex_at(u_bounce, b0 + float(min(1, u_kb - 1))),
                                 tex_at(u_bounce, b0 + float(min(2, u_kb - 1))), y);
        // with a sun table the shadow map's own-plant texels count as lit (draw_level), the
        // plant's own shadow is the table's
        // the plant's own shadow: the table, times its gain for what this camera sees of it
        if (u_own_sun) vis *= min(1.0, own_sun(side, v_sun_local) * gain_at(u_eye - v_world, u_sun_dir));
        frag = vec4(c.rgb * combine_direct(sky, sun_direct_spread(ns, var, v_sun_local, r), bounce, vis), 1.0);
    } else {
        frag = vec4(c.rgb * combine(sky, sun, vis), 1.0);
    }
}
