// Alpha-cut coverage that survives distance (billboard, mesh and shadow fragment shaders).
// Texture convention (renderer/gpu.py coverage_alpha): level 0 holds the cut-out's alpha; every
// coarser level holds the FRACTION of its footprint that a hard cut of level 0 covers. At level 0
// and magnified the cut is hard (at the pixel centre); from level 1 on the fraction is the
// probability that a sample is covered (blended in between levels 0 and 1),
// tested against a per-sample hash (hashed alpha testing, Wyman & McGuire 2017), decorrelated per
// pixel, primitive and instance so that overlapping leaves do not share their holes.

uint pb_hash(uvec4 v) {  // PCG 4D (Jarzynski & Olano 2020), first component
    v = v * 1664525u + 1013904223u;
    v.x += v.y * v.w; v.y += v.z * v.x; v.z += v.x * v.y; v.w += v.y * v.z;
    v ^= v >> 16u;
    v.x += v.y * v.w; v.y += v.z * v.x; v.z += v.x * v.y; v.w += v.y * v.z;
    return v.x ^ v.y ^ v.z ^ v.w;
}

// The level of detail of the pixel footprint's MINOR axis (texels of level 0, log2): the width
// of the parallelogram that the pixel's derivatives span in the texture, |dx x dy| / max(|dx|,
// |dy|). The coverage fraction is read at this level (alpha_fraction): the isotropic level
// (textureQueryLod, the MAJOR axis) averages a square as wide as the pixel is long, over texels
// that belong to the neighbouring pixels across a thin, foreshortened card, and over-covers such
// cards (the generated grass's blades: 1.20x the path tracer's coverage, 1.00x at the minor
// axis; docs/renderer.md). Along the major axis the fraction is then a point sample of the
// footprint: unbiased summed over the pixels, noisier each.
float minor_lod(sampler2D t, vec2 uv) {
    vec2 sz = vec2(textureSize(t, 0));
    vec2 dx = dFdx(uv) * sz, dy = dFdy(uv) * sz;
    float major = max(length(dx), length(dy));
    float minor = abs(dx.x * dy.y - dx.y * dy.x) / max(major, 1e-12);
    return log2(max(minor, 1e-12));
}

// The covered fraction (trilinear alpha) at level ``lod`` (minor_lod) of an alpha-tested texture.
float alpha_fraction(sampler2D t, vec2 uv, float lod) {
    return textureLod(t, uv, max(lod, 0.0)).a;
}

// The hard cut of the LEVEL-0 alpha (x scale) at the pixel centre, as the path tracer cuts the
// bilinear texture (a trilinear fetch at lod > 0 already blends in level 1's fractions, which a
// cut would lose; a ramp over fwidth, "sharpened alpha to coverage", loses up to 13 % of
// one-texel strands). Read only where cover_fraction uses it (lod < 1): one fetch less far away.
float level0_cut(sampler2D t, vec2 uv, float scale, float cutoff, float lod) {
    if (lod >= 1.0) return 0.0;
    return textureLod(t, uv, 0.0).a * scale >= cutoff ? 1.0 : 0.0;
}

// The billboard atlas's level-0 MASK (0 / 1 texels, gpu.py coverage_alpha) as texel squares,
// box-filtered over the pixel's footprint: the fraction of the pixel the covered texels fill,
// one bilinear fetch at a uv moved toward the texel centre (per axis the footprint's share past
// the texel border). ``fw``: the footprint's extent in level-0 texels per axis (<= 1 where it is
// used: magnified). Read only where cover_fraction uses it (lod < 1). Why not the cut of the
// mask's bilinear value (level0_cut): that cut covers what the texels do only where their
// pattern is symmetric about it. At 0.42 (gpu.py ATLAS_MASK_CUT, for lone texels: 0.88 of one)
// the dithered needle clusters of the shared pine drew 1.062 of the mesh's coverage at 768²,
// 1.002 at 0.5, where the willow's lone strand texels fell to 0.908 (docs/accuracy/ground-truth.md,
// "Magnified billboards"). The squares' area is the texels' at any magnification.
float level0_box(sampler2D t, vec2 uv, vec2 fw, float lod) {
    if (lod >= 1.0) return 0.0;
    vec2 sz = vec2(textureSize(t, 0));
    vec2 x = uv * sz - 0.5;
    vec2 i = floor(x);
    vec2 g = clamp((x - i - 0.5) / max(fw, vec2(1e-4)) + 0.5, 0.0, 1.0);
    return textureLod(t, (i + g + 0.5) / sz, 0.0).a;
}

// Expected covered fraction of this pixel's samples. hard: level0_cut; frac: alpha_fraction (a
// covered fraction from level 1 on); lod: minor_lod (negative when magnified): the hard cut up
// to level 0, the fraction from level 1 on, blended in between.
float cover_fraction(float hard, float frac, float lod) {
    return mix(hard, frac, clamp(lod, 0.0, 1.0));
}

uint cover_hash(int inst) {
    return pb_hash(uvec4(uvec2(gl_FragCoord.xy), uint(gl_PrimitiveID), uint(inst)));
}

// One sample (the shadow map): keep the fragment with probability p, no gl_SampleMask.
bool cover_one(float p, int inst) {
    return float(cover_hash(inst) & 0xffffu) / 65536.0 < p;
}

// Samples kept of gl_NumSamples for a covered fraction p: false = discard the fragment. Writes
// gl_SampleMask (n = floor(p * N + u) of the samples, rotated by the hash). A shader that uses
// this must call it for EVERY fragment it keeps (p = 1 for opaque ones): the mask of an
// invocation that does not write gl_SampleMask is undefined.
bool cover_samples(float p, int inst) {
    uint h = cover_hash(inst);
    int ns = max(gl_NumSamples, 1);
    int n = int(floor(p * float(ns) + float(h & 0xffffu) / 65536.0));
    if (n <= 0) return false;
    uint full = (1u << uint(ns)) - 1u;  // ns <= 16 here (MSAA 4x by default)
    uint m = (1u << uint(min(n, ns))) - 1u;
    uint r = (h >> 16u) % uint(ns);
    gl_SampleMask[0] = int(n >= ns ? full : ((m << r) | (m >> (uint(ns) - r))) & full);
    return true;
}
