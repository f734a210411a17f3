/* upsample.cl: low-resolution factors (shadow planes, AO) to full resolution.
 *
 * Reads:  planes x (lh, lw) uchar factors; full-resolution depth and normal (also at the low-resolution
 *         samples' pixels: sample (i, j) stands for full-resolution pixel (i * div + div / 2, j * div + div / 2),
 *         clamped, as in shadow.cl and ao.cl)
 * Writes: planes x (height, width) uchar factors; 255 where the full-resolution ray missed
 * Grid:   2-D, one work-item per full-resolution pixel, padded to the work-group size; padding work-items
 *         return at once (no barrier in this kernel).
 * Needs:  ID_BITS (through features.h), nothing else: the method is a run-time argument.
 *
 * Methods (run-time, so switching never rebuilds): 0 nearest sample; 1 bilinear over the 2x2 around the
 * pixel; 2 Gaussian over the 4x4 around it (sigma in low-resolution pixels); 3 bilateral: over the 2x2, the
 * Gaussian times
 * a geometry weight w(|n . (p_i - p)| / depth_sigma) * max(n . n_i, 0)^normal_power (an integer), with
 * w(g) = 1 / (1 + g^2 + g^4 / 2) (the shape of exp(-g^2) without its call), where p, n are the
 * pixel's point and normal and p_i, n_i the sample's. |n . (p_i - p)| is the sample's distance from the
 * pixel's tangent plane, in scene units: it is 0 across a flat surface however slanted, and large across a
 * depth discontinuity. Samples that missed get no bilateral weight; if no sample has weight (a thin feature
 * between samples), the one nearest the tangent plane is used.
 */
#include "features.h"
#include "gbuffer.h"

inline float3 pixel_ray(int x, int y, int width, int height, float4 right, float4 up, float4 fwd, float4 jit) {
    float sx = ((float)x + 0.5f + jit.x) * (2.0f / (float)width) - 1.0f;
    float sy = 1.0f - ((float)y + 0.5f + jit.y) * (2.0f / (float)height);
    return normalize((float3)(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                              fwd.z + sx * right.z + sy * up.z));
}

/* up_p: x depth_sigma (scene units), y normal power (integer), z spatial sigma (low-resolution pixels). */
__kernel void upsample_factors(int width, int height, int lw, int lh, int div, int method, float4 up_p, float4 right,
                       float4 up, float4 fwd, float4 jit, __global const float *depth, __global const uint *normal,
                       __global const uchar *lo, int planes, __global uchar *out) {
    const int x = (int)get_global_id(0), y = (int)get_global_id(1);
    if (x >= width || y >= height) return;
    const int o = y * width + x;
    const size_t full = (size_t)width * height, low = (size_t)lw * lh;
    const float t = depth[o];
    if (!(t >= 0.0f)) {
        for (int c = 0; c < planes; ++c) out[c * full + o] = 255;
        return;
    }
    /* The pixel in low-resolution coordinates: sample i sits at full-resolution x = i * div + div / 2. */
    const float u = ((float)x - (float)(div / 2)) / (float)div;
    const float v = ((float)y - (float)(div / 2)) / (float)div;
    const int i0 = (int)floor(u), j0 = (int)floor(v);
    const float fu = u - (float)i0, fv = v - (float)j0;

    int idx[16];
    float wt[16];
    int n = 0;
    if (method == 0) {
        idx[0] = clamp(j0 + (fv >= 0.5f), 0, lh - 1) * lw + clamp(i0 + (fu >= 0.5f), 0, lw - 1);
        wt[0] = 1.0f;
        n = 1;
    } else if (method == 1) {
        for (int b = 0; b < 2; ++b)
            for (int a = 0; a < 2; ++a) {
                idx[n] = clamp(j0 + b, 0, lh - 1) * lw + clamp(i0 + a, 0, lw - 1);
                wt[n] = (a ? fu : 1.0f - fu) * (b ? fv : 1.0f - fv);
                ++n;
            }
    } else {
        /* Separable spatial weights: 8 exponentials per pixel rather than 16 (PoCL calls them out of line). */
        const float inv2s2 = 1.0f / (2.0f * up_p.z * up_p.z);
        float wx[4], wy[4];
        for (int a = 0; a < 4; ++a) {
            const float du = (float)(a - 1) - fu, dv = (float)(a - 1) - fv;
            wx[a] = exp(-du * du * inv2s2);
            wy[a] = exp(-dv * dv * inv2s2);
        }
        const float3 p = pixel_ray(x, y, width, height, right, up, fwd, jit) * t;
        const float3 nrm = oct_decode(normal[o]);
        const float inv_ds = 1.0f / up_p.x;
        const int npow = (int)up_p.y;
        float best = MAXFLOAT;
        int best_i = -1;
        float wsum = 0.0f;
        /* Gaussian: the 4x4 around the pixel; bilateral: the 2x2 (its geometry weight does the rest, and
         * each of its samples costs a ray and a normal decode). */
        const int r0 = method == 3 ? 1 : 0, r1 = method == 3 ? 2 : 3;
        for (int b = r0; b <= r1; ++b)
            for (int a = r0; a <= r1; ++a) {
                const int ii = i0 + a - 1, jj = j0 + b - 1;
                if (ii < 0 || jj < 0 || ii >= lw || jj >= lh) continue;
                float w = wx[a] * wy[b];
                if (method == 3) {
                    const int sx = min(ii * div + div / 2, width - 1), sy = min(jj * div + div / 2, height - 1);
                    const int so = sy * width + sx;
                    const float ts = depth[so];
                    if (!(ts >= 0.0f)) continue;
                    const float3 ps = pixel_ray(sx, sy, width, height, right, up, fwd, jit) * ts;
                    const float plane = fabs(dot(nrm, ps - p));
                    const float ndot = fmax(dot(nrm, oct_decode(normal[so])), 0.0f);
                    const float g = plane * inv_ds;
                    /* exp(-g^2) in shape, without the call: 1 / (1 + g^2 + g^4 / 2). */
                    float nw = 1.0f;
                    for (int e = 0; e < npow; ++e) nw *= ndot;
                    w *= nw / (1.0f + g * g * (1.0f + 0.5f * g * g));
                    if (plane < best) {
                        best = plane;
                        best_i = jj * lw + ii;
                    }
                }
                idx[n] = jj * lw + ii;
                wt[n] = w;
                wsum += w;
                ++n;
            }
        if (method == 3 && !(wsum > 1e-12f)) {
            n = 0;
            if (best_i >= 0) {
                idx[0] = best_i;
                wt[0] = 1.0f;
                n = 1;
            }
        }
    }
    float wsum = 0.0f;
    for (int k = 0; k < n; ++k) wsum += wt[k];
    const float inv = wsum > 0.0f ? 1.0f / wsum : 0.0f;
    for (int c = 0; c < planes; ++c) {
        __global const uchar *src = lo + c * low;
        float acc = 0.0f;
        for (int k = 0; k < n; ++k) acc += wt[k] * (float)src[idx[k]];
        out[c * full + o] = n > 0 ? (uchar)clamp(acc * inv + 0.5f, 0.0f, 255.0f) : (uchar)255;
    }
}
