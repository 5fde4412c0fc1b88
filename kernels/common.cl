// Shared helpers: real SH basis (float32 recurrence). OpenCL C 1.2, no extensions, so the same
// source runs on PoCL's CPU device and on GPUs.
//
// Build options: the kernel variant table VARIANTS in pipeline/transfer/backends/variants.py is the one list
// of every PB_* define (what it means, where its value comes from); the same options are the key
// of the program cache. The layout constants (PB_NODE_FLOATS, ...) come from pipeline/transfer/bvh.py.

#ifndef PB_BANDS
#define PB_BANDS 3
#endif
#define PB_C (PB_BANDS * PB_BANDS)
#ifndef PB_CHANNELS
#define PB_CHANNELS 3
#endif

// Normalisation of the real SH basis: kn[l*l+l+m] (m >= 0) = K_lm, times sqrt(2) (-1)^m for
// m > 0 (pipeline/sh.py conventions). Computed once per work-item: sqrt is an out-of-line call
// on PoCL's CPU device.
inline void sh_norm(float* kn) {
    float ratio_mm = 1.0f;  // (l-m)!/(l+m)! at l = m, updated incrementally
    for (int m = 0; m < PB_BANDS; ++m) {
        if (m > 0) ratio_mm /= (float)((2 * m - 1) * (2 * m));
        float ratio = ratio_mm;
        for (int l = m; l < PB_BANDS; ++l) {
            if (l > m) ratio *= (float)(l - m) / (float)(l + m);
            float k = sqrt((float)(2 * l + 1) * 0.0795774715459476678f * ratio);  // 1/(4 pi)
            kn[l * l + l + m] = (m == 0) ? k : 1.41421356237f * k * ((m & 1) ? -1.0f : 1.0f);
        }
    }
}

// Real SH basis at unit direction d into y[PB_C], with kn from sh_norm (float32 associated
// Legendre recurrence, same as pipeline/sh.py).
inline void sh_eval_k(float3 d, float* y, const float* kn) {
    const float x = d.x, yy = d.y, z = d.z;
    float cm = 1.0f, sm = 0.0f;
    float pmm = 1.0f;
    #pragma unroll
    for (int m = 0; m < PB_BANDS; ++m) {
        if (m > 0) {
            float c2 = cm * x - sm * yy;
            sm = cm * yy + sm * x;
            cm = c2;
            pmm *= -(float)(2 * m - 1);
        }
        float q2 = 0.0f, q1 = pmm;
        #pragma unroll
        for (int l = m; l < PB_BANDS; ++l) {
            float q;
            if (l == m) {
                q = pmm;
            } else {
                if (l == m + 1) {
                    q = z * (float)(2 * m + 1) * q1;
                } else {
                    q = (z * (float)(2 * l - 1) * q1 - (float)(l + m - 1) * q2) / (float)(l - m);
                }
                q2 = q1;
                q1 = q;
            }
            float f = kn[l * l + l + m] * q;
            if (m == 0) {
                y[l * l + l] = f;
            } else {
                y[l * l + l + m] = f * cm;
                y[l * l + l - m] = f * sm;
            }
        }
    }
}

inline void sh_eval(float3 d, float* y) {
    float kn[PB_C];
    sh_norm(kn);
    sh_eval_k(d, y, kn);
}

__kernel void sh_basis_kernel(__global const float4* dirs, __global float* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    float y[PB_C];
    sh_eval(dirs[i].xyz, y);
    for (int c = 0; c < PB_C; ++c) out[i * PB_C + c] = y[c];
}
