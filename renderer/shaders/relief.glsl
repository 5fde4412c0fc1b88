// Relief billboards (pipeline/bake/relief.py): the view ray is intersected with the height field
// of the surface above the billboard's plane, and every texture is read where it meets that
// surface instead of where it crosses the plane. Marched in the RELIEF variants of billboard.frag
// and shadow.frag only (renderer/gpu.py BILLBOARD_VARIANTS, SHADOW_VARIANTS); the flat ones use
// the struct alone. In the shadow pass the ray is the sun's, so that a leaf casts its shadow
// from where it is drawn.
//
// Where the pixel's footprint is under two level-0 texels (minor_lod < 1) the ray is marched
// through the slab the heights span, a level-0 texel a step: the first step on a covered texel
// (the level-0 cut) whose height the ray is within one step of is the hit, on the viewer's
// side's surface, else on the other side's (the bottom of the stack, which the top hides from a
// flat billboard). A ray that meets no covered texel keeps only the share of the footprint's
// covered fraction that a footprint wider than a texel holds (billboard.frag): a leaf is drawn
// where it is and not again where the plane would flatten it. Farther away the billboard is
// drawn flat: the flattening is under a pixel there. Measured on the shared pine's needles
// (billboards / original coverage, 2 views x 4 distances, tests/render/test_coverage.py; flat
// billboards 0.971-1.027): the top surface alone lost the hidden needles (0.951 at twice the
// distance), and so did far pixels shifted by their footprint's mean height (0.951); marching
// far pixels too read their covered fraction at the first covered texel, where it is highest
// (a plant 7 pixels across drew 1.047 of the mesh's coverage, tests/render/test_lod_density.py);
// this rule 0.971-1.034 (docs/accuracy/ground-truth.md, "The billboards' relief").
uniform sampler2D u_relief;      // RGBA16F: r = front surface's height, g = back's (m, asset frame)
uniform float u_relief_bound;    // largest |height| in the atlas (m, asset frame; gpu.py)
uniform int u_relief_steps;      // most march steps (renderer/gpu.py RELIEF_MAX_STEPS)
#ifdef RELIEF_REFINE
uniform int u_shadow_refine;     // the shadow pass's fine steps a level-0 texel at most (>= 1)
#endif

struct Relief {
    vec2 uv;      // where to read the textures
    vec3 world;   // the surface point seen (world), the plane point when flat
    float hard;   // the level-0 cut there (cover_fraction's hard), -1 when not marched
    bool far_layer;  // seen on the other side's surface (its colour)
    bool inside;     // met inside a texel's column, between its two surfaces (relief_march)
    float tol;       // world metres along the ray a hit may lie off the surface: one march step
};

// A surface's height (m, asset frame) along the normal facing the viewer: ``far_layer`` false
// the viewer's side's surface (front: channel r), true the other side's (what a viewer on the
// other side sees first: the bottom of the stack from here).
float relief_height(vec2 uv, bool back, bool far_layer) {
    vec2 h = textureLod(u_relief, uv, 0.0).rg;
    float f = far_layer ? h.g : h.r;  // front viewer
    float b = far_layer ? h.r : h.g;  // back viewer
    return back ? -b : f;
}

// The ray (plane point uv0, uv offset s per asset metre of height, top the slab's half height)
// marched down through one surface of the slab, ``n`` steps of ``dh``; true at a hit, with
// ``uv`` and height ``h`` of the point seen.
// ``inside``: the hit is inside a covered texel's column, between its two stored surfaces
// (only in the viewer's side's march): a layer that neither surface holds, as the needles between
// a needle plant's crossed cards. Without it the generated conifer's billboards drew 0.958 of the
// mesh's coverage at 1536², with it 0.975; on plants whose texels hold one layer it changes
// nothing (the aspen 1.009 either way; docs/accuracy/ground-truth.md, "Magnified billboards").
// Steps ``j0`` to ``j1`` of that march (relief_refined searches a window of it).
bool relief_march_range(vec2 uv0, vec2 s, float top, int j0, int j1, float dh, bool back, bool far_layer,
                        sampler2D mask, float cutoff, out vec2 uv_hit, out float h_hit, out bool inside) {
    inside = false;
    for (int i = j0; i <= j1; ++i) {
        float hi = top - dh * float(i);
        vec2 uv = uv0 + s * hi;
        if (textureLod(mask, uv, 0.0).a < cutoff) continue;
        float d = relief_height(uv, back, far_layer);
        if (hi > d + dh) continue;  // above this texel's surface
        if (hi < d - dh) {  // under it: in its column, or below the other side's surface too
            if (far_layer || hi < relief_height(uv, back, true) - dh) continue;
            uv_hit = uv;
            h_hit = hi;
            inside = true;
            return true;
        }
        // where the ray is at the surface's own height (one fixed-point step more for a surface
        // tilted to the plane) when that is covered too, else this step's texel: a hit within
        // one step of the crossing counts, which widens a leaf by up to a step along the ray.
        // Measured: taking only exact crossings lost coverage (the shared aspen's 0.979 of the
        // path tracer's, FLIP 0.243; this rule 1.017, 0.235; docs/accuracy/ground-truth.md,
        // "The billboards' relief")
        float d1 = relief_height(uv0 + s * d, back, far_layer);
        vec2 uvd = uv0 + s * d1;
        bool at_d = textureLod(mask, uvd, 0.0).a >= cutoff;
        h_hit = at_d ? d1 : hi;
        uv_hit = at_d ? uvd : uv;
        return true;
    }
    uv_hit = uv0;
    h_hit = 0.0;
    return false;
}

bool relief_march(vec2 uv0, vec2 s, float top, int n, float dh, bool back, bool far_layer,
                  sampler2D mask, float cutoff, out vec2 uv_hit, out float h_hit, out bool inside) {
    return relief_march_range(uv0, s, top, 0, n, dh, back, far_layer, mask, cutoff, uv_hit, h_hit, inside);
}

// The march of ``n`` fine steps found coarse to fine: ``nc`` steps (a level-0 texel each) find
// where the ray comes within two coarse steps of a covered texel's surface (or inside its
// column), and only there are the fine steps taken, in their own places (step j at
// top - j dh). A fine hit lies within 1.4 coarse steps of a coarse step in its texel (the ray
// crosses a texel in under 1.4 of them), so each is inside some window, except where the ray cuts
// a texel's corner between two coarse steps, as the coarse march alone misses it. The fine
// march's answer at the cost of the coarse one where the ray meets few surfaces
// (docs/renderer.md, "The billboards' relief").
bool relief_refined(vec2 uv0, vec2 s, float top, int nc, int n, bool back, bool far_layer,
                    sampler2D mask, float cutoff, out vec2 uv_hit, out float h_hit, out bool inside) {
    float dh = 2.0 * top / float(n);
    if (n <= 2 * nc) return relief_march(uv0, s, top, n, dh, back, far_layer, mask, cutoff, uv_hit, h_hit, inside);
    float dc = 2.0 * top / float(nc), w = 2.0 * dc;
    int done = -1;  // the last fine step searched
    for (int i = 0; i <= nc; ++i) {
        float hi = top - dc * float(i);
        vec2 uv = uv0 + s * hi;
        if (textureLod(mask, uv, 0.0).a < cutoff) continue;
        float d = relief_height(uv, back, far_layer);
        if (hi > d + w) continue;
        if (hi < d - w && (far_layer || hi < relief_height(uv, back, true) - w)) continue;
        int j0 = max(done + 1, int(floor((top - hi - w) / dh)));
        int j1 = min(n, int(ceil((top - hi + w) / dh)));
        if (j1 >= j0 && relief_march_range(uv0, s, top, j0, j1, dh, back, far_layer, mask, cutoff,
                                           uv_hit, h_hit, inside)) return true;
        done = max(done, j1);
    }
    uv_hit = uv0;
    h_hit = 0.0;
    inside = false;
    return false;
}

// The march of ``n`` steps: coarse to fine in the shadow pass (RELIEF_REFINE), plain in the main
// pass, whose frames stay those of the plain march.
bool relief_find(vec2 uv0, vec2 s, float top, int nc, int n, bool back, bool far_layer,
                 sampler2D mask, float cutoff, out vec2 uv_hit, out float h_hit, out bool inside) {
#ifdef RELIEF_REFINE
    return relief_refined(uv0, s, top, nc, n, back, far_layer, mask, cutoff, uv_hit, h_hit, inside);
#else
    return relief_march(uv0, s, top, n, 2.0 * top / float(n), back, far_layer, mask, cutoff, uv_hit, h_hit, inside);
#endif
}

// uv_c: the fragment's (centroid) uv, returned when drawn flat; uv0: the plane's (non-centroid)
// uv; world: the plane point; n_side: the unit world normal facing the viewer; hscale: world
// metres per asset metre along the normal; mask: the side's colour texture (its level 0 is the
// cut mask), cutoff its cut; lod: minor_lod.
Relief relief_lookup(vec2 uv_c, vec2 uv0, vec3 world, vec3 eye, vec3 n_side, bool back, float hscale,
                     sampler2D mask, float cutoff, float lod) {
    Relief r = Relief(uv_c, world, -1.0, false, false, 0.0);
    // derivatives first, in uniform control flow: the plane's world frame per uv (exact: uv is
    // affine on the quad)
    vec3 px = dFdx(world), py = dFdy(world);
    vec2 ux = dFdx(uv0), uy = dFdy(uv0);
    // a footprint of two level-0 texels or more is drawn flat: its covered fraction read at the
    // first covered texel the ray meets would be read where it is highest (a plant 7 pixels
    // across drew 1.047 of the mesh's coverage, tests/render/test_lod_density.py), and the
    // flattening is under a pixel there. Most of a forest's billboards return here.
    if (u_relief_bound <= 0.0 || lod >= 1.0) return r;
    vec3 ray = world - eye;
    float lr = length(ray);
    if (lr < 1e-9) return r;
    ray /= lr;
    float rn = dot(ray, n_side);
    if (rn > -0.05) return r;  // within 3 degrees of grazing (or from behind): drawn flat
    float det = ux.x * uy.y - uy.x * ux.y;
    if (abs(det) < 1e-24) return r;
    vec3 tu = (px * uy.y - py * ux.y) / det, tv = (py * ux.x - px * uy.x) / det;
    // the ray's lateral offset from the plane point per world metre of height toward the viewer,
    // as a uv offset (least squares in the plane's frame)
    vec3 lat = (ray - rn * n_side) / rn;
    float a = dot(tu, tu), b = dot(tu, tv), c = dot(tv, tv), g = a * c - b * b;
    if (g <= 0.0) return r;
    vec2 s = vec2(c * dot(tu, lat) - b * dot(tv, lat), a * dot(tv, lat) - b * dot(tu, lat)) / g * hscale;
    float top = u_relief_bound;
    float h;
    // steps of one level-0 texel (u_relief_steps at most): steps as wide as the pixel's
    // footprint widened the leaves by a step each (the shared pine's needles at 8x the distance,
    // marched then: 1.076 of the original's coverage, 1.025 with texel steps)
    vec2 span = 2.0 * top * s * vec2(textureSize(mask, 0));
    // magnified, a pixel a step: a step's tolerance widens a leaf by a step, which a texel-wide
    // rim makes visible there (the generated grass at 1536²: 1.171 of the path tracer's coverage
    // with texel steps; exact crossings only lost the conifer's hidden needles, 0.946)
    int nc = clamp(int(ceil(length(span))), 1, u_relief_steps);
#ifdef RELIEF_REFINE
    // the shadow pass: up to u_shadow_refine steps a level-0 texel, a map texel each at most,
    // found coarse to fine (relief_refined); 1 is a level-0 texel a step (RenderSettings.
    // relief_shadow_steps, docs/renderer.md)
    int n = clamp(int(ceil(length(span) * min(exp2(-min(lod, 0.0)), float(u_shadow_refine)))), 1,
                  u_shadow_refine * u_relief_steps);
#else
    int n = clamp(int(ceil(length(span) * exp2(-min(lod, 0.0)))), 1, u_relief_steps);
#endif
    float dh = 2.0 * top / float(n);
    vec2 uv;
    // the viewer's side's surface first; where the ray passes it by, the other side's: the
    // bottom of the stack, which the top hides when drawn flat (a needle plant's crossed cards
    // kept 0.951 of the original's coverage with the top alone; docs/accuracy/ground-truth.md)
    bool inside;
    bool hit = relief_find(uv0, s, top, nc, n, back, false, mask, cutoff, uv, h, inside);
    if (!hit) {
        hit = relief_find(uv0, s, top, nc, n, back, true, mask, cutoff, uv, h, inside);
        r.far_layer = hit;
    }
    if (!hit) {
        // no covered texel on the ray: a footprint wider than a texel keeps a share of its
        // covered fraction (billboard.frag), where the height under the plane point puts it
        h = relief_height(uv0, back, false);
        uv = uv0 + s * h;
    }
    r.uv = uv;
    r.world = world + ray * (h * hscale / rn);
    r.hard = hit ? 1.0 : 0.0;
    r.inside = inside;
    r.tol = dh * hscale / -rn;
    return r;
}

// The covered fraction of a billboard fragment at ``rl`` (relief_lookup's, or the flat Relief):
// magnified, the mask's texels as squares over the footprint (alpha.glsl level0_box; ``fw`` the
// footprint in level-0 texels per axis), a ray met inside a covered column covered there, a
// marched ray that met no covered texel only the far footprint's share; cover_fraction blends
// toward the coarse levels' fraction. ``mask``: the side's colour texture; lod0: minor_lod.
// The main pass (billboard.frag) and the shadow pass (shadow.frag) both use it.
float relief_cover(Relief rl, sampler2D mask, vec2 fw, float lod0) {
    float lod = lod0 + 1.0;  // level 0 is the mask: its bilinear value is the fraction from 1:1 on
    float hard = rl.inside ? 1.0 : level0_box(mask, rl.uv, fw, lod);
    float frac = alpha_fraction(mask, rl.uv, lod0);
    return rl.hard == 0.0 ? frac * clamp(lod0, 0.0, 1.0) : cover_fraction(hard, frac, lod);
}
