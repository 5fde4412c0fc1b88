// Level-of-detail cross-fade (renderer/lod.py): complementary screen-space dither masks.
// fade 0: draw everything; f in (0,1): keep pixels whose Bayer value is >= f (finer level, going
// out); -f: keep those < f (coarser level, coming in). The two masks partition the pixels.
float lod_bayer8(ivec2 p) {
    int x = p.x & 7, y = p.y & 7, xy = x ^ y;
    int v = ((xy & 1) << 5) | ((x & 1) << 4) | ((xy & 2) << 2) | ((x & 2) << 1)
          | ((xy & 4) >> 1) | ((x & 4) >> 2);
    return (float(v) + 0.5) / 64.0;
}

bool lod_masked(float fade) {
    if (fade == 0.0) return false;
    float d = lod_bayer8(ivec2(gl_FragCoord.xy));
    return fade > 0.0 ? d < fade : d >= -fade;
}
