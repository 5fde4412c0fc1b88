// Shared lighting code. Conventions (renderer/render.py packs the buffers):
//  * SH transfer of a surface side: u_nl vec4 (K*C coefficients, index k*C + c, zero padded).
//  * Per-instance light: 6*u_nl vec4 at light[instance*6*u_nl]: sky for R, G, B, then sun
//    (E_sun[k] * Y_c(local sun direction)) for R, G, B, each laid out like the transfer, so the
//    relit value of channel k is dot(transfer, light vector of k) summed over the u_nl vec4.
layout(std430, binding = 0) readonly buffer InstanceLight { vec4 light[]; };

uniform int u_nl;
uniform int u_sun_mode;          // 0: no sun, 1: transfer x shadow map, 2: paper (shadow x SH)
uniform sampler2DShadow u_shadow;
uniform mat4 u_lightvp;
uniform vec3 u_sun_dir;          // world, to the sun
uniform float u_normal_offset;   // metres
uniform float u_depth_bias;      // light NDC depth units [0,1]
uniform float u_shadow_texel;    // 1 / shadow map size

void accumulate(int base, vec4 t, int j, inout vec3 sky, inout vec3 sun) {
    sky += vec3(dot(t, light[base + j]), dot(t, light[base + u_nl + j]),
                dot(t, light[base + 2 * u_nl + j]));
    sun += vec3(dot(t, light[base + 3 * u_nl + j]), dot(t, light[base + 4 * u_nl + j]),
                dot(t, light[base + 5 * u_nl + j]));
}

float shadow_visibility(vec3 world, vec3 n) {
    if (u_sun_mode == 0) return 1.0;
    // offset toward the side facing the sun (two-sided leaves), proportional to the slope
    float ndl = dot(n, u_sun_dir);
    vec3 nn = ndl >= 0.0 ? n : -n;
    float slope = sqrt(max(1.0 - ndl * ndl, 0.0));
    vec3 p = world + nn * u_normal_offset * (0.5 + slope);
    vec4 lp = u_lightvp * vec4(p, 1.0);
    vec3 q = lp.xyz / lp.w * 0.5 + 0.5;
    if (q.x <= 0.0 || q.x >= 1.0 || q.y <= 0.0 || q.y >= 1.0 || q.z >= 1.0) return 1.0;
    float s = 0.0;
    for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx)   // 3x3 bilinear compare taps = 4x4 PCF footprint
            s += texture(u_shadow, vec3(q.xy + vec2(dx, dy) * u_shadow_texel, q.z - u_depth_bias));
    return s / 9.0;
}

vec3 combine(vec3 sky, vec3 sun, float vis) {
    if (u_sun_mode == 2) return max(sky + sun, vec3(0.0)) * vis;
    return max(sky, vec3(0.0)) + vis * max(sun, vec3(0.0));
}
