#version 430
// Sky background from a lat-long radiance map (OpenEXR convention: image centre looks to +Z,
// u = 0.25 to +X, top row to +Y) and the sun disk (uniform radiance E / solid angle).
in vec2 v_ndc;
uniform mat4 u_inv_viewproj;
uniform sampler2D u_env;          // uploaded bottom row first: t = 1 - v
uniform bool u_sun;
uniform vec3 u_sun_dir;
uniform vec3 u_sun_radiance;
uniform float u_sun_cos;
uniform float u_scale;            // 0 hides the background (alpha stays 0 either way)
out vec4 frag;
const float PI = 3.14159265358979;
void main() {
    vec4 a = u_inv_viewproj * vec4(v_ndc, -1.0, 1.0);
    vec4 b = u_inv_viewproj * vec4(v_ndc, 1.0, 1.0);
    vec3 d = normalize(b.xyz / b.w - a.xyz / a.w);
    float u = (PI - atan(d.x, d.z)) / (2.0 * PI);
    float v = (0.5 * PI - asin(clamp(d.y, -1.0, 1.0))) / PI;
    vec3 c = textureLod(u_env, vec2(u, 1.0 - v), 0.0).rgb;
    if (u_sun && dot(d, u_sun_dir) >= u_sun_cos) c += u_sun_radiance;
    frag = vec4(c * u_scale, 0.0);
}
