// 8-wide BVH traversal, SIMD over the 8 children of a node (float8 slab tests) and over the 4
// triangles of a leaf packet (float4 Moller-Trumbore). Layout from pipeline/transfer/bvh.py kernel_layout:
// node n is one 256-byte record of 64 floats  lo_x[8] hi_x[8] lo_y[8] hi_y[8] lo_z[8] hi_z[8]
// children[8] (int bits: >= 0 inner node, < 0 leaf -(first_packet << 1 | (packets - 1)) - 1) pad[8].
// A packet is 10 float4: v0 x/y/z, e1 x/y/z, e2 x/y/z (e = v - v0) of 4 triangles, then the lane
// ids as int bits (original triangle id << 1 | alpha tested; padding lanes never hit).
// Alpha test only for candidate hits on alpha-tested triangles: per-corner UVs tri_uv[3 f + k]
// (f = original id), face_mat[f], material table mat_info = (alpha byte offset, width, height,
// tested), mat_cutoff.

typedef struct {
    __global const float* nodes;
    __global const float4* packets;
    __global const float2* tri_uv;
    __global const int* face_mat;
    __global const int4* mat_info;
    __global const float* mat_cutoff;
    __global const uchar* alpha;
    __global const int* corners;  // (F, 3) welded vertex ids of the face corners (source exclusion)
    __global const float* tri_pos;  // (F, 3, 3) float32 corners (the alpha test's double path)
} Scene;

typedef struct {
    float t, u, v;
    int prim;  // original triangle id, -1 when nothing hit
} Hit;


// PoCL 3.0's CPU device calls most built-ins (vload8, fmin, fmax, fabs, clz, vstore8, floor) as
// out-of-line functions; in the traversal loop that costs more than the work itself. The hot
// path therefore uses only operators: aligned vector pointer loads, ?: selects, as_type bit
// tricks, and clang's __builtin_ctz where the compiler is clang (de Bruijn table otherwise).
#define PB_VMIN(a, b) ((a) < (b) ? (a) : (b))
#define PB_VMAX(a, b) ((a) > (b) ? (a) : (b))
#define PB_ABS4(x) as_float4(as_int4(x) & (int4)(0x7fffffff))

#if defined(__clang__)
inline int lowest_bit(int m) { return __builtin_ctz((uint)m); }
#else
__constant int PB_DEBRUIJN[32] = {0,  1,  28, 2,  29, 14, 24, 3,  30, 22, 20, 15, 25, 17, 4,  8,
                                  31, 27, 13, 23, 21, 19, 16, 7,  26, 12, 18, 6,  11, 5,  10, 9};
inline int lowest_bit(int m) { return PB_DEBRUIJN[((uint)(m & -m) * 0x077CB531u) >> 27]; }
#endif

// floor(x) for |x| < 2^31 without the built-in.
inline float pb_floor(float x) {
    float t = (float)(int)x;
    return t > x ? t - 1.0f : t;
}

#ifdef PB_ALPHA_TEST
// The alpha rule at texel (col, row) of material mat (table row mi), clamped into the texture:
// true when the texel is cut out (alpha below the cutoff) and the ray passes.
inline bool texel_cut(const Scene* s, int mat, int4 mi, int col, int row) {
    col = col < 0 ? 0 : (col > mi.y - 1 ? mi.y - 1 : col);
    row = row < 0 ? 0 : (row > mi.z - 1 ? mi.z - 1 : row);
    float a = (float)s->alpha[mi.x + row * mi.y + col] * (1.0f / 255.0f);
    return a < s->mat_cutoff[mat];
}

#ifdef PB_FP64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
// The texel of a hit is decided in double: Moller-Trumbore again on face f's float32 corners
// (exact in double; the packets' edges are float32 differences, ~6e-8 of an edge off, which on a
// 1024-texel leaf is 6e-5 texel: the bush had a lookup 2.2e-5 texel from an edge), then the UV
// and the texel index. In float32 the barycentrics of a small leaf hit from across the plant are
// off by ~1e-4 of the card, and rays within that of a texel edge where the alpha changes went the
// other way than in Embree and the oracle, which both work in float64 (the bush at 64 samples: 2 direct rays of 1.1 M and 4 bounce
// rays, 1.47e-3 relative RMS between the backends; docs/transfer.md). Only candidate hits on
// alpha-tested faces come here, so the cost is a few double operations per leaf hit.
inline bool alpha_passes(const Scene* s, int f, float3 o, float3 d, float u32, float v32) {
    int mat = s->face_mat[f];
    int4 mi = s->mat_info[mat];
    if (mi.w == 0) return false;
    __global const float* p = s->tri_pos + 9 * f;
    double ax = p[0], ay = p[1], az = p[2];
    double e1x = (double)p[3] - ax, e1y = (double)p[4] - ay, e1z = (double)p[5] - az;
    double e2x = (double)p[6] - ax, e2y = (double)p[7] - ay, e2z = (double)p[8] - az;
    double dx = d.x, dy = d.y, dz = d.z;
    double pvx = dy * e2z - dz * e2y, pvy = dz * e2x - dx * e2z, pvz = dx * e2y - dy * e2x;
    double det = e1x * pvx + e1y * pvy + e1z * pvz;
    double inv = 1.0 / det;
    double sx = o.x - ax, sy = o.y - ay, sz = o.z - az;
    double u = (sx * pvx + sy * pvy + sz * pvz) * inv;
    double qx = sy * e1z - sz * e1y, qy = sz * e1x - sx * e1z, qz = sx * e1y - sy * e1x;
    double v = (dx * qx + dy * qy + dz * qz) * inv;
    float2 c0 = s->tri_uv[3 * f], c1 = s->tri_uv[3 * f + 1], c2 = s->tri_uv[3 * f + 2];
    double w0 = 1.0 - u - v;
    double uvx = w0 * c0.x + u * c1.x + v * c2.x, uvy = w0 * c0.y + u * c1.y + v * c2.y;
    double fu = uvx - floor(uvx), fv = uvy - floor(uvy);
    double x = fu * (double)mi.y, y = (1.0 - fv) * (double)mi.z;
    return texel_cut(s, mat, mi, (int)x, (int)y);
}
#else
// True when the hit lies on a cut-out texel (alpha below the cutoff): the ray passes.
inline bool alpha_passes(const Scene* s, int f, float3 o, float3 d, float u, float v) {
    int mat = s->face_mat[f];
    int4 mi = s->mat_info[mat];
    if (mi.w == 0) return false;
    float2 uv = (1.0f - u - v) * s->tri_uv[3 * f] + u * s->tri_uv[3 * f + 1] + v * s->tri_uv[3 * f + 2];
    float fu = uv.x - pb_floor(uv.x), fv = uv.y - pb_floor(uv.y);
    return texel_cut(s, mat, mi, (int)(fu * (float)mi.y), (int)((1.0f - fv) * (float)mi.z));
}
#endif
#endif

// Source exclusion (pipeline/transfer/rays.py): skip.x a face id; skip.y a welded vertex id: faces with
// a corner there are ignored (a vertex's one-ring), and with skip.z >= 0 too only faces with a
// corner at skip.z as well (the faces of the edge an edge point lies on); -1 for none.
inline bool skipped(const Scene* s, int f, int4 skip) {
    if (f == skip.x) return true;
    if (skip.y < 0) return false;
    __global const int* c = s->corners + 3 * f;
    if (!(c[0] == skip.y || c[1] == skip.y || c[2] == skip.y)) return false;
    return skip.z < 0 || c[0] == skip.z || c[1] == skip.z || c[2] == skip.z;
}

inline int mask4(int4 h) {
    int4 b = h & (int4)(1, 2, 4, 8);
    return b.x | b.y | b.z | b.w;
}

// Moller-Trumbore on the 4 triangles of packet pk: bit k set when lane k is hit in (0, tmax).
inline int packet_hits(__global const float4* pk, float3 o, float3 d, float tmax, float4* tu,
                       float4* tv, float4* tt) {
    float4 e1x = pk[3], e1y = pk[4], e1z = pk[5];
    float4 e2x = pk[6], e2y = pk[7], e2z = pk[8];
    float4 pvx = d.y * e2z - d.z * e2y;
    float4 pvy = d.z * e2x - d.x * e2z;
    float4 pvz = d.x * e2y - d.y * e2x;
    float4 det = e1x * pvx + e1y * pvy + e1z * pvz;
    float4 inv = 1.0f / det;
    float4 sx = o.x - pk[0], sy = o.y - pk[1], sz = o.z - pk[2];
    float4 u = (sx * pvx + sy * pvy + sz * pvz) * inv;
    float4 qx = sy * e1z - sz * e1y;
    float4 qy = sz * e1x - sx * e1z;
    float4 qz = sx * e1y - sy * e1x;
    float4 v = (d.x * qx + d.y * qy + d.z * qz) * inv;
    float4 t = (e2x * qx + e2y * qy + e2z * qz) * inv;
    int4 ok = (PB_ABS4(det) >= (float4)(1e-30f)) & (u >= (float4)(0.0f)) & (u <= (float4)(1.0f)) &
              (v >= (float4)(0.0f)) & (u + v <= (float4)(1.0f)) & (t > (float4)(0.0f)) &
              (t < (float4)(tmax));
    *tu = u;
    *tv = v;
    *tt = t;
    return mask4(ok);
}

// Slab test of the 8 children of node record b; bit k set when child k is hit within (0, tmax).
inline int node_hits(__global const float* b, float3 o, float3 inv_d, int3 near_off, float tmax,
                     float8* tnear_out) {
    __global const float8* b8 = (__global const float8*)b;  // node records are 256-byte aligned
    float8 tx0 = (b8[near_off.x] - o.x) * inv_d.x;
    float8 tx1 = (b8[1 - near_off.x] - o.x) * inv_d.x;
    float8 ty0 = (b8[2 + near_off.y] - o.y) * inv_d.y;
    float8 ty1 = (b8[3 - near_off.y] - o.y) * inv_d.y;
    float8 tz0 = (b8[4 + near_off.z] - o.z) * inv_d.z;
    float8 tz1 = (b8[5 - near_off.z] - o.z) * inv_d.z;
    float8 tn = PB_VMAX(PB_VMAX(tx0, ty0), PB_VMAX(tz0, (float8)(0.0f)));
    float8 tf = PB_VMIN(PB_VMIN(tx1, ty1), PB_VMIN(tz1, (float8)(tmax)));
    int8 h = (tn <= tf) & (int8)(1, 2, 4, 8, 16, 32, 64, 128);
    *tnear_out = tn;
    int4 h4 = h.lo | h.hi;
    int2 h2 = h4.lo | h4.hi;
    return h2.x | h2.y;
}

// near_off: 1 where the direction is negative (the slab's near plane is then its hi row).
inline void ray_setup(float3 d, float3* inv_d, int3* near_off) {
    float3 dd = (float3)((d.x < 1e-20f && d.x > -1e-20f) ? (d.x < 0.0f ? -1e-20f : 1e-20f) : d.x,
                         (d.y < 1e-20f && d.y > -1e-20f) ? (d.y < 0.0f ? -1e-20f : 1e-20f) : d.y,
                         (d.z < 1e-20f && d.z > -1e-20f) ? (d.z < 0.0f ? -1e-20f : 1e-20f) : d.z);
    *inv_d = 1.0f / dd;
    *near_off = (int3)(dd.x < 0.0f ? 1 : 0, dd.y < 0.0f ? 1 : 0, dd.z < 0.0f ? 1 : 0);
}

// Any opaque hit among the packets of a leaf (child code c < 0), not counting skipped faces.
inline bool leaf_occludes(const Scene* s, int c, float3 o, float3 d, float tmax, int4 skip) {
    int code = -(c + 1);
    int first = code >> PB_LEAF_SHIFT, last = first + (code & PB_LEAF_MASK);
    for (int q = first; q <= last; ++q) {
        __global const float4* pk = s->packets + q * PB_PACKET_FLOAT4;
        float4 u, v, t;
        int m = packet_hits(pk, o, d, tmax, &u, &v, &t);
        if (!m) continue;
        int4 ids = as_int4(pk[PB_PACKET_FLOAT4 - 1]);
        const int* ia = (const int*)&ids;
#ifdef PB_ALPHA_TEST
        const float* ua = (const float*)&u;
        const float* va = (const float*)&v;
#endif
        while (m) {
            int k = lowest_bit(m);
            m &= m - 1;
            int f = ia[k] >> 1;
            if (skipped(s, f, skip)) continue;
#ifdef PB_ALPHA_TEST
            if ((ia[k] & 1) && alpha_passes(s, f, o, d, ua[k], va[k])) continue;
#endif
            return true;
        }
    }
    return false;
}

// Push the inner children of one node onto the stack sorted far -> near (nearest popped first).
// PB_STACK is the proven bound (pipeline/transfer/bvh.py traversal_stack_size); *overflow records a
// push that would not fit (the host raises), so no node is ever dropped silently.
#define PUSH_SORTED(c, tnk)                                                                   \
    if (sp >= PB_STACK) {                                                                     \
        *overflow = 1;                                                                        \
    } else {                                                                                  \
        int j_ = sp++;                                                                        \
        while (j_ > base && stack_t[j_ - 1] < (tnk)) {                                        \
            stack[j_] = stack[j_ - 1];                                                        \
            stack_t[j_] = stack_t[j_ - 1];                                                    \
            --j_;                                                                             \
        }                                                                                     \
        stack[j_] = (c);                                                                      \
        stack_t[j_] = (tnk);                                                                  \
    }

// Any hit: true when something opaque lies on the ray within (0, tmax). Leaves are tested as
// soon as their node is reached; inner children are visited nearest first, so an occluded ray
// (the common case next to a plant's surface) stops early.
inline bool occluded(const Scene* s, float3 o, float3 d, float tmax, int4 skip, int* overflow) {
    float3 inv_d;
    int3 near_off;
    ray_setup(d, &inv_d, &near_off);
    int stack[PB_STACK];
    float stack_t[PB_STACK];
    int sp = 0;
    int node = 0;
    for (;;) {
        __global const float* nb = s->nodes + node * PB_NODE_FLOATS;
        float8 tn8;
        int mask = node_hits(nb, o, inv_d, near_off, tmax, &tn8);
        int8 ch8 = *(__global const int8*)(nb + PB_CHILD_OFFSET);
        int leaf_bits = mask4(ch8.lo < (int4)(0)) | (mask4(ch8.hi < (int4)(0)) << 4);
        int leaves = mask & leaf_bits;
        int inner = mask & ~leaves;
        const int* cs = (const int*)&ch8;
        if (leaves) {
            while (leaves) {
                int k = lowest_bit(leaves);
                leaves &= leaves - 1;
                if (leaf_occludes(s, cs[k], o, d, tmax, skip)) return true;
            }
        }
        if (inner) {
            if ((inner & (inner - 1)) == 0) {  // one inner child: no stack traffic
                node = cs[lowest_bit(inner)];
                continue;
            }
            const float* tn = (const float*)&tn8;
            int base = sp;
            while (inner) {
                int k = lowest_bit(inner);
                inner &= inner - 1;
                PUSH_SORTED(cs[k], tn[k])
            }
        }
        if (sp == 0) return false;
        node = stack[--sp];
    }
}

// Closest opaque hit within (0, tmax).
inline Hit closest_hit(const Scene* s, float3 o, float3 d, float tmax, int4 skip, int* overflow) {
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
        __global const float* nb = s->nodes + node * PB_NODE_FLOATS;
        float8 tn8;
        int mask = node_hits(nb, o, inv_d, near_off, hit.t, &tn8);
        const float* tn = (const float*)&tn8;
        int8 ch8 = *(__global const int8*)(nb + PB_CHILD_OFFSET);
        const int* cs = (const int*)&ch8;
        int base = sp;
        while (mask) {
            int k = lowest_bit(mask);
            mask &= mask - 1;
            int c = cs[k];
            if (c >= 0) {
                PUSH_SORTED(c, tn[k])
            } else {
                int code = -(c + 1);
                int first = code >> PB_LEAF_SHIFT, last = first + (code & PB_LEAF_MASK);
                for (int q = first; q <= last; ++q) {
                    __global const float4* pk = s->packets + q * PB_PACKET_FLOAT4;
                    float4 u4, v4, t4;
                    int m = packet_hits(pk, o, d, hit.t, &u4, &v4, &t4);
                    if (!m) continue;
                    int4 ids4 = as_int4(pk[PB_PACKET_FLOAT4 - 1]);
                    const float* ua = (const float*)&u4;
                    const float* va = (const float*)&v4;
                    const float* ta = (const float*)&t4;
                    const int* ia = (const int*)&ids4;
                    while (m) {
                        int k2 = lowest_bit(m);
                        m &= m - 1;
                        int f = ia[k2] >> 1;
                        if (ta[k2] >= hit.t || skipped(s, f, skip)) continue;
#ifdef PB_ALPHA_TEST
                        if ((ia[k2] & 1) && alpha_passes(s, f, o, d, ua[k2], va[k2])) continue;
#endif
                        hit.t = ta[k2];
                        hit.u = ua[k2];
                        hit.v = va[k2];
                        hit.prim = f;
                    }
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
