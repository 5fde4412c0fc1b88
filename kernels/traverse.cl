// 8-wide BVH traversal, SIMD over the 8 children of a node (float8 slab tests), layout from
// pipeline/bvh.py: node n has 48 floats  lo_x[8] hi_x[8] lo_y[8] hi_y[8] lo_z[8] hi_z[8]  and
// 8 ints of children (>= 0 inner node, < 0 leaf -(start<<3 | count-1) - 1).
// Triangles in leaf order: 3 float4 (v0, e1 = v1 - v0, e2 = v2 - v0); tri_info[i] = (original
// triangle id, material id). Alpha test: per-corner UVs tri_uv[3 i + k], material table
// mat_info = (alpha byte offset, width, height, alpha tested?), mat_cutoff.

typedef struct {
    __global const float* nodes;
    __global const int* children;
    __global const float4* tris;
    __global const int2* tri_info;
    __global const float2* tri_uv;
    __global const int4* mat_info;
    __global const float* mat_cutoff;
    __global const uchar* alpha;
} Scene;

typedef struct {
    float t, u, v;
    int prim;  // leaf-order triangle index, -1 when nothing hit
} Hit;

// Möller-Trumbore; returns t in (0, tmax) or -1.
inline float intersect_tri(__global const float4* tris, int i, float3 o, float3 d, float tmax,
                           float* uo, float* vo) {
    float3 v0 = tris[3 * i].xyz, e1 = tris[3 * i + 1].xyz, e2 = tris[3 * i + 2].xyz;
    float3 pv = cross(d, e2);
    float det = dot(e1, pv);
    if (fabs(det) < 1e-30f) return -1.0f;
    float inv = 1.0f / det;
    float3 tv = o - v0;
    float u = dot(tv, pv) * inv;
    if (u < 0.0f || u > 1.0f) return -1.0f;
    float3 qv = cross(tv, e1);
    float v = dot(d, qv) * inv;
    if (v < 0.0f || u + v > 1.0f) return -1.0f;
    float t = dot(e2, qv) * inv;
    if (t <= 0.0f || t >= tmax) return -1.0f;
    *uo = u;
    *vo = v;
    return t;
}

#ifdef PB_ALPHA_TEST
// True when the hit lies on a cut-out texel (alpha below the cutoff): the ray passes.
inline bool alpha_passes(const Scene* s, int i, float u, float v) {
    int mat = s->tri_info[i].y;
    int4 mi = s->mat_info[mat];
    if (mi.w == 0) return false;
    float2 uv = (1.0f - u - v) * s->tri_uv[3 * i] + u * s->tri_uv[3 * i + 1] + v * s->tri_uv[3 * i + 2];
    float fu = uv.x - floor(uv.x), fv = uv.y - floor(uv.y);
    int col = clamp((int)(fu * (float)mi.y), 0, mi.y - 1);
    int row = clamp((int)((1.0f - fv) * (float)mi.z), 0, mi.z - 1);
    float a = (float)s->alpha[mi.x + row * mi.y + col] * (1.0f / 255.0f);
    return a < s->mat_cutoff[mat];
}
#endif

inline int lowest_bit(int m) { return 31 - clz(m & -m); }

// Slab test of the 8 children of node n; bit k set when child k is hit within (0, tmax).
inline int node_hits(const Scene* s, int n, float3 o, float3 inv_d, int3 near_off, float tmax,
                     float8* tnear_out) {
    __global const float* b = s->nodes + n * 48;
    float8 tx0 = (vload8(0, b + near_off.x) - o.x) * inv_d.x;
    float8 tx1 = (vload8(0, b + (8 - near_off.x)) - o.x) * inv_d.x;
    float8 ty0 = (vload8(0, b + 16 + near_off.y) - o.y) * inv_d.y;
    float8 ty1 = (vload8(0, b + 16 + (8 - near_off.y)) - o.y) * inv_d.y;
    float8 tz0 = (vload8(0, b + 32 + near_off.z) - o.z) * inv_d.z;
    float8 tz1 = (vload8(0, b + 32 + (8 - near_off.z)) - o.z) * inv_d.z;
    float8 tn = fmax(fmax(tx0, ty0), fmax(tz0, (float8)(0.0f)));
    float8 tf = fmin(fmin(tx1, ty1), fmin(tz1, (float8)(tmax)));
    int8 h = (tn <= tf) & (int8)(1, 2, 4, 8, 16, 32, 64, 128);
    *tnear_out = tn;
    int4 h4 = h.lo | h.hi;
    int2 h2 = h4.lo | h4.hi;
    return h2.x | h2.y;
}

inline void ray_setup(float3 d, float3* inv_d, int3* near_off) {
    float3 dd = (float3)(fabs(d.x) < 1e-20f ? copysign(1e-20f, d.x) : d.x,
                         fabs(d.y) < 1e-20f ? copysign(1e-20f, d.y) : d.y,
                         fabs(d.z) < 1e-20f ? copysign(1e-20f, d.z) : d.z);
    *inv_d = 1.0f / dd;
    *near_off = (int3)(dd.x < 0.0f ? 8 : 0, dd.y < 0.0f ? 8 : 0, dd.z < 0.0f ? 8 : 0);
}

// Any hit: true when something opaque lies on the ray within (0, tmax). `skip` = original
// triangle id to ignore (the source triangle), or -1.
inline bool occluded(const Scene* s, float3 o, float3 d, float tmax, int skip) {
    float3 inv_d;
    int3 near_off;
    ray_setup(d, &inv_d, &near_off);
    int stack[PB_STACK];
    int sp = 0;
    int node = 0;
    for (;;) {
        float8 tn;
        int mask = node_hits(s, node, o, inv_d, near_off, tmax, &tn);
        __global const int* ch = s->children + node * 8;
        while (mask) {
            int k = lowest_bit(mask);
            mask &= mask - 1;
            int c = ch[k];
            if (c >= 0) {
                if (sp < PB_STACK) stack[sp++] = c;
            } else {
                int code = -(c + 1);
                int start = code >> 3, cnt = (code & 7) + 1;
                for (int i = start; i < start + cnt; ++i) {
                    float u, v;
                    float t = intersect_tri(s->tris, i, o, d, tmax, &u, &v);
                    if (t < 0.0f) continue;
                    if (s->tri_info[i].x == skip) continue;
#ifdef PB_ALPHA_TEST
                    if (alpha_passes(s, i, u, v)) continue;
#endif
                    return true;
                }
            }
        }
        if (sp == 0) return false;
        node = stack[--sp];
    }
}

// Closest opaque hit within (0, tmax).
inline Hit closest_hit(const Scene* s, float3 o, float3 d, float tmax, int skip) {
    float3 inv_d;
    int3 near_off;
    ray_setup(d, &inv_d, &near_off);
    int stack[PB_STACK];
    float stack_t[PB_STACK];
    int sp = 0;
    int node = 0;
    Hit hit;
    hit.t = tmax;
    hit.u = hit.v = 0.0f;
    hit.prim = -1;
    for (;;) {
        float8 tn8;
        int mask = node_hits(s, node, o, inv_d, near_off, hit.t, &tn8);
        float tn[8];
        vstore8(tn8, 0, tn);
        __global const int* ch = s->children + node * 8;
        int base = sp;
        while (mask) {
            int k = lowest_bit(mask);
            mask &= mask - 1;
            int c = ch[k];
            if (c >= 0) {
                // insert keeping the pushed run sorted far -> near (nearest popped first)
                if (sp < PB_STACK) {
                    int j = sp++;
                    while (j > base && stack_t[j - 1] < tn[k]) {
                        stack[j] = stack[j - 1];
                        stack_t[j] = stack_t[j - 1];
                        --j;
                    }
                    stack[j] = c;
                    stack_t[j] = tn[k];
                }
            } else {
                int code = -(c + 1);
                int start = code >> 3, cnt = (code & 7) + 1;
                for (int i = start; i < start + cnt; ++i) {
                    float u, v;
                    float t = intersect_tri(s->tris, i, o, d, hit.t, &u, &v);
                    if (t < 0.0f) continue;
                    if (s->tri_info[i].x == skip) continue;
#ifdef PB_ALPHA_TEST
                    if (alpha_passes(s, i, u, v)) continue;
#endif
                    hit.t = t;
                    hit.u = u;
                    hit.v = v;
                    hit.prim = i;
                }
            }
        }
        for (;;) {
            if (sp == 0) return hit;
            --sp;
            if (stack_t[sp] < hit.t) break;
        }
        node = stack[sp];
    }
}
