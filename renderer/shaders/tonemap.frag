#version 430
// Exposure, ACES filmic curve (Narkowicz 2015 fit), sRGB encoding; alpha = coverage.
// u_samples > 1: the multisampled target is read directly and its samples averaged (the resolve
// a blit would make), so the frame needs no separate resolve pass.
in vec2 v_ndc;
uniform sampler2D u_hdr;
uniform sampler2DMS u_hdr_ms;
uniform int u_samples;
uniform float u_exposure;
uniform int u_curve;              // 0 ACES, 1 clamp (linear)
out vec4 frag;
vec3 aces(vec3 x) {
    return clamp((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0);
}
vec3 srgb(vec3 c) {
    return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 h = vec4(0.0);
    if (u_samples > 1) {
        for (int s = 0; s < u_samples; ++s)
            h += texelFetch(u_hdr_ms, p, s);
        h /= float(u_samples);
    } else {
        h = texelFetch(u_hdr, p, 0);
    }
    vec3 x = max(h.rgb, vec3(0.0)) * u_exposure;
    vec3 m = u_curve == 0 ? aces(x) : clamp(x, 0.0, 1.0);
    frag = vec4(srgb(m), h.a);
}
