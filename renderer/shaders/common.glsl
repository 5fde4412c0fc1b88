// Shared lighting code. Conventions (renderer/render.py packs the buffers):
//  * SH transfer of a surface side: u_nl vec4 (K*C coefficients, index k*C + c, zero padded).
//  * Per-instance light: 6*u_nl vec4 at light[instance*6*u_nl]: sky for R, G, B, then sun
//    (E_sun[k] * Y_c(local sun direction)) for R, G, B, each laid out like the transfer, so the
//    relit value of channel k is dot(transfer, light vector of k) summed over the u_nl vec4.
layout(std430, binding = 0) readonly buffer InstanceLight { vec4 light[]; };

uniform int u_nl;
uniform int u_sun_mode;          // 0: no sun, 1: transfer x shadow map, 2: paper (shadow x SH),
                                 // 3: direct sun here x shadow map + the transfer's bounce part
uniform vec3 u_sun_e;            // sun irradiance per channel (mode 3; the light buffer has it
                                 // inside its sun vectors for modes 1 and 2)
uniform int u_kb;                // channels K of the bounce part (1 or 3)
uniform sampler2D u_shadow;       // RG32F: depth of the nearest caster, its id (shadow.frag)
uniform float u_self_base;        // this draw's caster-id base; its own plant's id is skipped
uniform mat4 u_lightvp;
uniform vec3 u_sun_dir;          // world, to the sun
uniform float u_normal_offset;   // metres
uniform float u_depth_bias;      // light NDC depth units [0,1]

void accumulate(int base, vec4 t, int j, inout vec3 sky, inout vec3 sun) {
    sky += vec3(dot(t, light[base + j]), dot(t, light[base + u_nl + j]),
                dot(t, light[base + 2 * u_nl + j]));
    if (u_sun_mode == 3) return;  // the direct mode reads no T(w_sun): its sun is shaded apart
    sun += vec3(dot(t, light[base + 3 * u_nl + j]), dot(t, light[base + 4 * u_nl + j]),
                dot(t, light[base + 5 * u_nl + j]));
}

// Fraction of the sun reaching ``world``: 4x4 PCF over the shadow map (bilinear weights, the
// footprint of 3x3 bilinear compare taps), counting texels whose nearest caster is this plant
// itself (id u_self_base + inst) as lit: its self-shadowing is in its transfer already.
float shadow_visibility(vec3 world, vec3 n, int inst) {
    if (u_sun_mode == 0) return 1.0;
    // offset toward the side facing the sun (two-sided leaves), proportional to the slope
    float ndl = dot(n, u_sun_dir);
    vec3 nn = ndl >= 0.0 ? n : -n;
    float slope = sqrt(max(1.0 - ndl * ndl, 0.0));
    vec3 p = world + nn * u_normal_offset * (0.5 + slope);
    vec4 lp = u_lightvp * vec4(p, 1.0);
    vec3 q = lp.xyz / lp.w * 0.5 + 0.5;
    if (q.x <= 0.0 || q.x >= 1.0 || q.y <= 0.0 || q.y >= 1.0 || q.z >= 1.0) return 1.0;
    ivec2 size = textureSize(u_shadow, 0);
    vec2 t = q.xy * vec2(size) - 0.5;
    vec2 i0 = floor(t);
    vec2 f = t - i0;
    vec4 wx = vec4(1.0 - f.x, 1.0, 1.0, f.x);
    vec4 wy = vec4(1.0 - f.y, 1.0, 1.0, f.y);
    float own = u_self_base + float(inst);
    float ref = q.z - u_depth_bias;
    float s = 0.0;
    for (int dy = 0; dy < 4; ++dy)
        for (int dx = 0; dx < 4; ++dx) {
            ivec2 c = clamp(ivec2(i0) + ivec2(dx - 1, dy - 1), ivec2(0), size - 1);
            vec2 d = texelFetch(u_shadow, c, 0).xy;
            s += wx[dx] * wy[dy] * ((ref <= d.x || d.y == own) ? 1.0 : 0.0);
        }
    return s / 9.0;
}

vec3 combine(vec3 sky, vec3 sun, float vis) {
    if (u_sun_mode == 2) return max(sky + sun, vec3(0.0)) * vis;
    return max(sky, vec3(0.0)) + vis * max(sun, vec3(0.0));
}

// Mode 3 (docs/renderer.md, "The sun"). The direct sun on a diffuse leaf side of normal n (unit,
// on the viewer's side) and translucency ratio r = tau/rho: the transfer's direct term without
// SH, E (max(0, n.s) + r max(0, -n.s)) / pi; its visibility is the shadow map's, which holds
// every plant including this one (sun_direct). For a texel of many leaves (sun_direct_spread), n.s over its surface has the mean mu = m.s (m the mean
// normal) and the variance var = s^T E[n n^T] s - mu^2 (Atlas.sun's moment). Its mean of
// max(0, c) and max(0, -c) is (mu + E|c|) / 2 and (E|c| - mu) / 2, E|c| that of a normal
// distribution of that mean and variance (the folded normal): |mu| for one leaf, more where the
// leaves straddle the sun's terminator (docs/renderer.md, "The sun").
float erf_approx(float x) {  // Abramowitz & Stegun 7.1.26, |error| < 1.5e-7
    float t = 1.0 / (1.0 + 0.3275911 * abs(x));
    float y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t
                     + 0.254829592) * t * exp(-x * x);
    return sign(x) * y;
}

float mean_abs_cos(float mu, float var) {
    float sd = sqrt(max(var, 0.0));
    if (sd < 1e-4) return abs(mu);
    float z = mu / (sd * 1.41421356237);
    return sd * 0.79788456080 * exp(-z * z) + mu * erf_approx(z);
}

vec3 sun_direct_spread(vec3 m, float var, vec3 s, vec3 r) {
    float mu = dot(m, s);
    float a = mean_abs_cos(mu, var);
    return u_sun_e * (0.5 * (a + mu) + r * (0.5 * (a - mu))) * 0.31830988618;
}

vec3 sun_direct(vec3 n, vec3 s, vec3 r) {  // one leaf: no spread
    return sun_direct_spread(n, 0.0, s, r);
}

// Bands 0-1 of the real SH basis of pipeline/sh.py (Y00, Y1-1 ~ y, Y10 ~ z, Y11 ~ x) at the
// unit direction d: what the bounce part (Transfer.bounce, 4 coefficients) is evaluated with.
vec4 sh_bands01(vec3 d) {
    return vec4(0.28209479177, 0.48860251190 * d.y, 0.48860251190 * d.z, 0.48860251190 * d.x);
}

// E * bounce(w_sun) from one channel layer each (K = u_kb: 1 grey or 3)
vec3 sun_bounce(vec4 b0, vec4 b1, vec4 b2, vec4 y) {
    if (u_kb == 1) return u_sun_e * dot(b0, y);
    return u_sun_e * vec3(dot(b0, y), dot(b1, y), dot(b2, y));
}

vec3 combine_direct(vec3 sky, vec3 direct, vec3 bounce, float vis) {
    return max(sky, vec3(0.0)) + vis * direct + max(bounce, vec3(0.0));
}
