// Shared helpers: ray-origin offset, real SH basis (float32 recurrence). OpenCL C 1.2, no
// extensions, so the same source runs on PoCL's CPU device and on GPUs.
//
// Build options (set by pipeline/opencl.py from the transfer settings):
//   PB_BANDS=B         SH bands (C = B*B coefficients), compile-time so loops unroll
//   PB_ALPHA_TEST      alpha-tested leaf materials present: test texture alpha at hits
//   PB_SHADOWING       trace visibility rays (else the direct transfer is analytic, on the host)
//   PB_BACK            some points need the -n hemisphere (translucency or two-sided output)
//   PB_CHANNELS=K      colour channels of the bounce pass
//   PB_STACK=S         traversal stack entries

#ifndef PB_BANDS
#define PB_BANDS 3
#endif
#define PB_C (PB_BANDS * PB_BANDS)
#ifndef PB_STACK
#define PB_STACK 64
#endif
#ifndef PB_CHANNELS
#define PB_CHANNELS 3
#endif

// Wächter & Binder, Ray Tracing Gems ch. 6: move p off the surface along n by a few ULPs
// (scales with the coordinate), or by a fixed float_scale near the origin.
inline float3 offset_ray(float3 p, float3 n) {
    const float origin = 1.0f / 32.0f;
    const float float_scale = 1.0f / 65536.0f;
    const float int_scale = 256.0f;
    int3 of_i = convert_int3(int_scale * n);
    float3 p_i = (float3)(
        as_float(as_int(p.x) + ((p.x < 0.0f) ? -of_i.x : of_i.x)),
        as_float(as_int(p.y) + ((p.y < 0.0f) ? -of_i.y : of_i.y)),
        as_float(as_int(p.z) + ((p.z < 0.0f) ? -of_i.z : of_i.z)));
    return (float3)(
        fabs(p.x) < origin ? p.x + float_scale * n.x : p_i.x,
        fabs(p.y) < origin ? p.y + float_scale * n.y : p_i.y,
        fabs(p.z) < origin ? p.z + float_scale * n.z : p_i.z);
}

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
