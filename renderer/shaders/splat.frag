#version 430
// Copy of the one-sample plants' target into the multisampled one (passes/one_sample.py): the
// colour and depth of each pixel written to all of its samples; pixels nothing covered (depth
// 1, as cleared) are left alone.
uniform sampler2D u_hdr;
uniform sampler2D u_depth;   // depth texture, comparison off
out vec4 frag;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    float d = texelFetch(u_depth, p, 0).r;
    if (d >= 1.0) discard;
    frag = texelFetch(u_hdr, p, 0);
    gl_FragDepth = d;
}
