// Monte Carlo SH transfer kernels. One work-item = one sample point; it casts all the point's
// rays in turn (same origin, neighbouring directions: coherent, cache friendly) and keeps its SH
// sums in private memory, so no atomics and no per-ray output.
//
// Per point p: frame rows (t, b, n) in frames[3p..3p+2]; ray origins o_front[p] (rays about +n)
// and o_back[p] (about -n), formed on the host by pipeline/transfer/rays.py; flags[p] bit 0 = cast the +n
// hemisphere, bit 1 = cast the -n hemisphere; skip[p] = (face, welded vertex) the point's rays
// ignore (pipeline/transfer/rays.py source exclusion). status[0] is set to 1 when a traversal stack
// would overflow (the host raises).
// Ray budget: a point casting one hemisphere uses the full local sample set samples[0..n_full);
// a point casting both uses the half set samples[n_full..n_full+n_half) about +n and its
// negation about -n, so every point casts about n_full rays in all. The sets are cosine-weighted
// about +Z and map to d = s.x t + s.y b + s.z n.
// Outputs per point: A[p, c] = 1/N_p sum_j V(+d_j) Y_c(+d_j),  B[p, c] = 1/N_p sum_j V(-d_j) Y_c(-d_j)
// (N_p the point's count per hemisphere), vis[p] = (rays escaped +n, rays escaped -n).

#define SCENE_ARGS                                                                              \
    __global const float *nodes, __global const float4 *packets, __global const float2 *tri_uv, \
        __global const int *face_mat, __global const int4 *mat_info,                            \
        __global const float *mat_cutoff, __global const uchar *alpha, __global const int *corners, \
        __global const float *tri_pos

#define SCENE_INIT                                                                              \
    Scene scene;                                                                                \
    scene.nodes = nodes; scene.packets = packets; scene.tri_uv = tri_uv;                        \
    scene.face_mat = face_mat; scene.mat_info = mat_info; scene.mat_cutoff = mat_cutoff;        \
    scene.alpha = alpha; scene.corners = corners; scene.tri_pos = tri_pos;

// World direction of local sample s in frame (t, b, n), exactly as pipeline/transfer/backends/base.py
// sample_directions forms it on the host: no contraction into fma, each operation rounded once,
// division by the correctly rounded sqrt, so the host's rays (Embree, oracle) are these rays.
inline float3 sample_dir(float3 s, float3 t, float3 b, float3 n) {
#pragma OPENCL FP_CONTRACT OFF
    float3 d = s.x * t + s.y * b;
    d = d + s.z * n;
    float l2 = d.x * d.x + d.y * d.y;
    l2 = l2 + d.z * d.z;
    return d / sqrt(l2);
}

// The point's sample range: (first, count) in samples[].
inline int2 sample_range(int fl, int n_full, int n_half) {
    return ((fl & 3) == 3) ? (int2)(n_full, n_half) : (int2)(0, n_full);
}

#define POINT_ARGS                                                                              \
    __global const float4 *o_front, __global const float4 *o_back, __global const float4 *frames, \
        __global const int *flags, __global const int4 *skip

__kernel void transfer_direct(SCENE_ARGS, POINT_ARGS,
                              __global const float4 *samples, int n_full, int n_half, int n_points,
                              float tmax, __global float *out_a, __global float *out_b,
                              __global int2 *out_vis, __global int *status) {
    int p = get_global_id(0);
    if (p >= n_points) return;
    SCENE_INIT
    float3 t = frames[3 * p].xyz, b = frames[3 * p + 1].xyz, n = frames[3 * p + 2].xyz;
    int fl = flags[p];
    int4 sk = skip[p];
    int2 range = sample_range(fl, n_full, n_half);
    float3 of = o_front[p].xyz, ob = o_back[p].xyz;
    int ovf = 0;
    float acc_a[PB_C], acc_b[PB_C], y[PB_C], kn[PB_C];
    sh_norm(kn);
    for (int c = 0; c < PB_C; ++c) acc_a[c] = acc_b[c] = 0.0f;
    int vis_a = 0, vis_b = 0;
    for (int j = range.x; j < range.x + range.y; ++j) {
        float3 d = sample_dir(samples[j].xyz, t, b, n);
        bool va = false, vb = false;
        if (fl & 1) va = !occluded(&scene, of, d, tmax, sk, &ovf);
#ifdef PB_BACK
        if (fl & 2) vb = !occluded(&scene, ob, -d, tmax, sk, &ovf);
#endif
        if (!(va || vb)) continue;
        sh_eval_k(d, y, kn);
        if (va) {
            ++vis_a;
            for (int c = 0; c < PB_C; ++c) acc_a[c] += y[c];
        }
#ifdef PB_BACK
        if (vb) {
            ++vis_b;
            // Y_lm(-d) = (-1)^l Y_lm(d)
            for (int l = 0; l < PB_BANDS; ++l) {
                float sg = (l & 1) ? -1.0f : 1.0f;
                for (int m = -l; m <= l; ++m) acc_b[l * l + l + m] += sg * y[l * l + l + m];
            }
        }
#endif
    }
    float inv_n = 1.0f / (float)max(range.y, 1);
    for (int c = 0; c < PB_C; ++c) {
        out_a[p * PB_C + c] = acc_a[c] * inv_n;
        out_b[p * PB_C + c] = acc_b[c] * inv_n;
    }
    out_vis[p] = (int2)(vis_a, vis_b);
    if (ovf) status[0] = 1;
}

// One interreflection bounce. For every ray that hits an opaque surface, gather the previous
// bounce's transfer of the side it sees (barycentric over the hit face's vertices), times the
// hit material's albedo per channel. prev: (V, 2, K, C) float; faces: (F, 3) ints (original ids);
// face_ng[f] the geometric normal; two_sided_face[f] != 0 when the back of face f reflects light
// (double-sided leaf or translucent). Outputs per point: IA[p, k, c] (rays about +n), IB[p, k, c]
// (rays about -n), 1/N_p sums.
__kernel void transfer_bounce(SCENE_ARGS, POINT_ARGS,
                              __global const float4 *samples, int n_full, int n_half, int n_points,
                              float tmax, __global const int *faces, __global const float4 *face_ng,
                              __global const uchar *face_back, __global const float4 *albedo,
                              __global const float *prev, __global float *out_ia,
                              __global float *out_ib, __global int *status) {
    int p = get_global_id(0);
    if (p >= n_points) return;
    SCENE_INIT
    float3 t = frames[3 * p].xyz, b = frames[3 * p + 1].xyz, n = frames[3 * p + 2].xyz;
    int fl = flags[p];
    int4 sk = skip[p];
    int2 range = sample_range(fl, n_full, n_half);
    int ovf = 0;
    const int KC = PB_CHANNELS * PB_C;
    float acc[2 * PB_CHANNELS * PB_C];
    for (int i = 0; i < 2 * KC; ++i) acc[i] = 0.0f;
    for (int j = range.x; j < range.x + range.y; ++j) {
        float3 d0 = sample_dir(samples[j].xyz, t, b, n);
        for (int hemi = 0; hemi < 2; ++hemi) {
            if (!(fl & (1 << hemi))) continue;
            float3 d = hemi ? -d0 : d0;
            float3 o = hemi ? o_back[p].xyz : o_front[p].xyz;
            Hit h = closest_hit(&scene, o, d, tmax, sk, &ovf);
            if (h.prim < 0) continue;
            int f = h.prim;
            int side = dot(face_ng[f].xyz, d) < 0.0f ? 0 : 1;  // front when the ray opposes Ng
            if (side == 1 && !face_back[f]) continue;
            float4 alb = albedo[face_mat[f]];
            float w0 = 1.0f - h.u - h.v;
            int i0 = faces[3 * f], i1 = faces[3 * f + 1], i2 = faces[3 * f + 2];
            __global const float *p0 = prev + (i0 * 2 + side) * KC;
            __global const float *p1 = prev + (i1 * 2 + side) * KC;
            __global const float *p2 = prev + (i2 * 2 + side) * KC;
            float *dst = acc + hemi * KC;
            for (int k = 0; k < PB_CHANNELS; ++k) {
                float a = (k == 0) ? alb.x : ((k == 1) ? alb.y : alb.z);
                for (int c = 0; c < PB_C; ++c) {
                    int q = k * PB_C + c;
                    dst[q] += a * (w0 * p0[q] + h.u * p1[q] + h.v * p2[q]);
                }
            }
        }
    }
    float inv_n = 1.0f / (float)max(range.y, 1);
    for (int i = 0; i < KC; ++i) {
        out_ia[p * KC + i] = acc[i] * inv_n;
        out_ib[p * KC + i] = acc[KC + i] * inv_n;
    }
    if (ovf) status[0] = 1;
}

// Directions of sample j of every point (tests: the host forms the same bits).
__kernel void sample_dirs(__global const float4 *frames, __global const float4 *samples, int n_points,
                          int n_samples, __global float4 *out) {
    int i = get_global_id(0);
    if (i >= n_points * n_samples) return;
    int p = i / n_samples, j = i % n_samples;
    float3 d = sample_dir(samples[j].xyz, frames[3 * p].xyz, frames[3 * p + 1].xyz, frames[3 * p + 2].xyz);
    out[i] = (float4)(d, 0.0f);
}

// Plain visibility of explicit rays (benchmarks, oracle cross-checks): hit[i] = 1 if occluded;
// skip[i] as in transfer_direct.
__kernel void occlusion_rays(SCENE_ARGS, __global const float4 *orig, __global const float4 *dirs,
                             __global const int4 *skip, int n_rays, float tmax, __global uchar *hit,
                             __global int *status) {
    int i = get_global_id(0);
    if (i >= n_rays) return;
    SCENE_INIT
    int ovf = 0;
    hit[i] = occluded(&scene, orig[i].xyz, dirs[i].xyz, tmax, skip[i], &ovf) ? (uchar)1 : (uchar)0;
    if (ovf) status[0] = 1;
}

// Closest hit of explicit rays: original triangle id (-1 none), t, u, v.
__kernel void closest_rays(SCENE_ARGS, __global const float4 *orig, __global const float4 *dirs,
                           __global const int4 *skip, int n_rays, float tmax, __global int *prim,
                           __global float4 *tuv, __global int *status) {
    int i = get_global_id(0);
    if (i >= n_rays) return;
    SCENE_INIT
    int ovf = 0;
    Hit h = closest_hit(&scene, orig[i].xyz, dirs[i].xyz, tmax, skip[i], &ovf);
    if (ovf) status[0] = 1;
    prim[i] = h.prim;
    tuv[i] = (float4)(h.t, h.u, h.v, 0.0f);
}
