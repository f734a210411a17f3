/* upsample.cl: low-resolution factors (shadow planes, AO) to full resolution.
 *
 * Reads:  planes x (lh, lw) uchar factors (lo), and planes2 more (lo2: a second set, the same weights);
 *         full-resolution depth and normal (also at the low-resolution samples' pixels: sample (i, j) stands
 *         for full-resolution pixel (i * div + div / 2, j * div + div / 2), clamped, as in shadow.cl and ao.cl)
 * Writes: planes x (height, width) uchar factors (out; the second set to out2); 255 where the full-resolution
 *         ray missed; and, from upsample_samples (bilateral only), each low-resolution sample's point and
 *         depth (spos) and decoded normal (snrm), as up_samples.h lays them out
 * Grid:   2-D, one work-item per full-resolution pixel (upsample_samples: per low-resolution sample), padded
 *         to the work-group size; padding work-items return at once (no barrier in this kernel).
 * Needs:  ID_BITS (through features.h), SAMPLES_SOA (up_samples.h); the method picks the kernel (below).
 *
 * Methods, each a kernel of the same program and parameters (so switching never rebuilds): upsample_factors
 * for 0 nearest sample and 2 Gaussian over the 4x4 around the pixel (sigma in low-resolution pixels);
 * upsample_bilinear for 1, bilinear over the 2x2 around it; upsample_bilateral_px for 3, bilateral: over the
 * 2x2, the Gaussian times
 * a geometry weight w(|n . (p_i - p)| / depth_sigma) * max(n . n_i, 0)^normal_power (an integer), with
 * w(g) = 1 / (1 + g^2 + g^4 / 2) (the shape of exp(-g^2) without its call), where p, n are the
 * pixel's point and normal and p_i, n_i the sample's. |n . (p_i - p)| is the sample's distance from the
 * pixel's tangent plane, in scene units: it is 0 across a flat surface however slanted, and large across a
 * depth discontinuity. Samples that missed get no bilateral weight; if no sample has weight (a thin feature
 * between samples), the one nearest the tangent plane is used.
 *
 * Bilateral cost: each sample's ray and normal decode are shared by the div^2 pixels around it, so
 * upsample_samples computes them once per sample (room, 640x360, divisor 2 and 4: perf/README.md), and the
 * 2x2 is straight-line code over scalars (private arrays indexed at run time live in memory on PoCL), without
 * built-in calls, its spatial weights from a table by pixel residue (the host's float64 exp). A pixel (or, in
 * upsample_bilateral.cl, a packet) whose taps are all 255 writes 255 without the weights (up_samples.h
 * up_all_lit: the same bytes): most of the room's shadow and AO, which took its upsampling to 0.45x on Intel
 * and 0.53x on PoCL (640x360).
 */
#include "features.h"
#include "gbuffer.h"
#include "up_samples.h"

inline float3 up_ray(int x, int y, int width, int height, float4 right, float4 up, float4 fwd, float4 jit) {
    const float sx = ((float)x + 0.5f + jit.x) * (2.0f / (float)width) - 1.0f;
    const float sy = 1.0f - ((float)y + 0.5f + jit.y) * (2.0f / (float)height);
    return s_norm((float3)(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                            fwd.z + sx * right.z + sy * up.z));
}

/* Low-resolution sample (i, j): its pixel's camera-relative point and depth (< 0 missed), and its decoded
 * normal, for the bilateral weights (up_samples.h). */
__kernel void upsample_samples(int width, int height, int lw, int lh, int div, float4 right, float4 up,
                               float4 fwd, float4 jit, __global const float *depth, __global const uint *normal,
                               __global float *spos, __global float *snrm) {
    const int i = (int)get_global_id(0), j = (int)get_global_id(1);
    if (i >= lw || j >= lh) return;
    const int sx = min(i * div + div / 2, width - 1), sy = min(j * div + div / 2, height - 1);
    const int so = sy * width + sx;
    const float ts = depth[so];
    const float3 ps = up_ray(sx, sy, width, height, right, up, fwd, jit) * ts;
    sample_store(spos, snrm, (size_t)j * lw + i, (size_t)lw * lh, ps, ts, oct_decode(normal[so]));
}

/* One tap of the bilateral 2x2: sample (ii, jj) with spatial weight ws. A tap outside the low-resolution
 * image or on a missed sample is left out (weight 0, index 0, not counted). */
inline void bilateral_tap(int ii, int jj, float ws, int lw, int lh, float3 p, float3 nrm, float inv_ds, int npow,
                          __global const float *spos, __global const float *snrm, float *w, int *idx,
                          float *wsum, float *best, int *best_i, int *cnt) {
    /* Straight-line code (an outside tap reads sample 0 and is masked off): without branches or early
     * returns PoCL vectorizes the work-group loop across pixels. Adding a masked tap's 0 changes no sum. */
    const int in = ii >= 0 && jj >= 0 && ii < lw && jj < lh;
    const int kk = in ? jj * lw + ii : 0;
    const size_t low = (size_t)lw * lh;
    const float4 s = sample_point(spos, kk, low);
    const int ok = in && s.w >= 0.0f;
    const float plane = s_abs(s_dot(nrm, s.xyz - p));
    const float nd = s_dot(nrm, sample_normal(snrm, kk, low));
    const float ndot = nd > 0.0f ? nd : 0.0f;
    const float g = plane * inv_ds;
    /* exp(-g^2) in shape, without the call: 1 / (1 + g^2 + g^4 / 2). */
    float nw = 1.0f;
    for (int e = 0; e < npow; ++e) nw *= ndot;
    const float wk = ws * (nw / (1.0f + g * g * (1.0f + 0.5f * g * g)));
    const int closer = ok && plane < *best;
    *best = closer ? plane : *best;
    *best_i = closer ? kk : *best_i;
    *w = ok ? wk : 0.0f;
    *idx = ok ? kk : 0;
    *wsum += *w;
    *cnt += ok;
}

/* Plane c of the two sets a launch upsamples with the same weights: (lo, planes, out), then (lo2, planes2,
 * out2) (planes2 = 0: none; the shadow planes and AO when their divisors agree, hostsched/stages/effects.py). */
#define PLANE_IN(c) ((c) < planes ? lo + (size_t)(c) * low : lo2 + (size_t)((c) - planes) * low)
#define PLANE_OUT(c) ((c) < planes ? out + (size_t)(c) * full : out2 + (size_t)((c) - planes) * full)

/* Every plane of both sets at pixel o from four taps (k, w) and the weights' inverse sum: rounded to a byte,
 * 255 where the pixel has no valid tap. */
inline void four_taps(__global const uchar *lo, int planes, __global uchar *out, __global const uchar *lo2,
                      int planes2, __global uchar *out2, size_t low, size_t full, int o, int k0, int k1, int k2,
                      int k3, float w0, float w1, float w2, float w3, float inv, int valid) {
    for (int c = 0; c < planes + planes2; ++c) {
        __global const uchar *src = PLANE_IN(c);
        float acc = 0.0f;
        acc += w0 * (float)src[k0];
        acc += w1 * (float)src[k1];
        acc += w2 * (float)src[k2];
        acc += w3 * (float)src[k3];
        const float q = acc * inv + 0.5f; /* ternaries: clamp() is an out-of-line call on PoCL */
        PLANE_OUT(c)[o] = valid ? (uchar)(q < 0.0f ? 0.0f : (q > 255.0f ? 255.0f : q)) : (uchar)255;
    }
}

/* The per-pixel kernels' parameters, the same for all three (the host picks one by method; a kernel ignores
 * what its method does not read). up_p: x depth_sigma (scene units), y normal power (integer), z spatial sigma
 * (low-resolution pixels), w (bilateral) 1 to skip the weights of a pixel whose taps are all lit, 0 not to. */
#define UP_PARAMS                                                                                             \
    int width, int height, int lw, int lh, int div, int method, float4 up_p, float4 right, float4 up,          \
        float4 fwd, float4 jit, __global const float *depth, __global const uint *normal,                      \
        __global const uchar *lo, int planes, __global const float *spos, __global const float *snrm,         \
        __global const float *wtab, __global uchar *out, __global const uchar *lo2, int planes2,              \
        __global uchar *out2

/* The launch's pixel (x, y): its index o and depth t, and where it lies among the low-resolution samples
 * (sample i sits at full-resolution x = i * div + div / 2): the sample (i0, j0) at or before it in x and in
 * y, and the fractions (fu, fv) toward the next. 0 for a padding work-item, and for a missed pixel, whose
 * planes it writes 255. */
inline int up_pixel(int x, int y, int width, int height, int div, __global const float *depth, int planes,
                    __global uchar *out, int planes2, __global uchar *out2, int *o, float *t, int *i0, int *j0,
                    float *fu, float *fv) {
    if (x >= width || y >= height) return 0;
    const size_t full = (size_t)width * height;
    *o = y * width + x;
    *t = depth[*o];
    if (!(*t >= 0.0f)) {
        for (int c = 0; c < planes + planes2; ++c) PLANE_OUT(c)[*o] = 255;
        return 0;
    }
    const float u = ((float)x - (float)(div / 2)) / (float)div;
    const float v = ((float)y - (float)(div / 2)) / (float)div;
    /* floor without the call (an out-of-line built-in on PoCL): u, v >= -1/2, so the truncation is off by
     * one only for negative non-integers. */
    const int tu = (int)u, tv = (int)v;
    *i0 = tu - ((float)tu > u);
    *j0 = tv - ((float)tv > v);
    *fu = u - (float)*i0;
    *fv = v - (float)*j0;
    return 1;
}

#define UP_PIXEL()                                                                                            \
    const int x = (int)get_global_id(0), y = (int)get_global_id(1);                                           \
    const size_t full = (size_t)width * height, low = (size_t)lw * lh;                                        \
    int o, i0, j0;                                                                                            \
    float t, fu, fv;                                                                                          \
    if (!up_pixel(x, y, width, height, div, depth, planes, out, planes2, out2, &o, &t, &i0, &j0, &fu, &fv))  \
        return;

/* Method 3, bilateral, one pixel per work-item (PW 1 devices; packet devices run upsample_bilateral.cl). The
 * 2x2 taps (i0, j0), (i0 + 1, j0), (i0, j0 + 1), (i0 + 1, j0 + 1), in the order of the generic gather that
 * this replaced, so sums round the same way. The spatial Gaussian depends only on x, y mod div (divisors are
 * powers of two, so the fractions are exact): wtab[m] = exp(-f^2 / 2 sigma^2), wtab[div + m] =
 * exp(-(1 - f)^2 / 2 sigma^2) for residue m. */
__kernel void upsample_bilateral_px(UP_PARAMS) {
    UP_PIXEL()
    /* Taps all lit (up_samples.h): 255 without the weights, unless up_p.w is 0. */
    if (up_p.w != 0.0f && up_all_lit(x, x, y, y, lw, lh, div, lo, planes, lo2, planes2)) {
        for (int c = 0; c < planes + planes2; ++c) PLANE_OUT(c)[o] = 255;
        return;
    }
    const int mx = x % div, my = y % div;
    const float wx0 = wtab[mx], wx1 = wtab[div + mx];
    const float wy0 = wtab[my], wy1 = wtab[div + my];
    const float3 p = up_ray(x, y, width, height, right, up, fwd, jit) * t;
    const float3 nrm = oct_decode(normal[o]);
    const float inv_ds = 1.0f / up_p.x;
    const int npow = (int)up_p.y;
    float best = MAXFLOAT, wsum = 0.0f, w0, w1, w2, w3;
    int best_i = -1, cnt = 0, k0, k1, k2, k3;
    bilateral_tap(i0, j0, wx0 * wy0, lw, lh, p, nrm, inv_ds, npow, spos, snrm, &w0, &k0, &wsum, &best, &best_i,
                  &cnt);
    bilateral_tap(i0 + 1, j0, wx1 * wy0, lw, lh, p, nrm, inv_ds, npow, spos, snrm, &w1, &k1, &wsum, &best,
                  &best_i, &cnt);
    bilateral_tap(i0, j0 + 1, wx0 * wy1, lw, lh, p, nrm, inv_ds, npow, spos, snrm, &w2, &k2, &wsum, &best,
                  &best_i, &cnt);
    bilateral_tap(i0 + 1, j0 + 1, wx1 * wy1, lw, lh, p, nrm, inv_ds, npow, spos, snrm, &w3, &k3, &wsum, &best,
                  &best_i, &cnt);
    if (!(wsum > 1e-12f)) { /* no tap has weight: the one nearest the tangent plane alone, if any */
        cnt = best_i >= 0;
        w0 = 1.0f;
        k0 = best_i >= 0 ? best_i : 0;
        w1 = w2 = w3 = 0.0f;
        k1 = k2 = k3 = 0;
        wsum = 1.0f;
    }
    const float inv = 1.0f / wsum;
    four_taps(lo, planes, out, lo2, planes2, out2, low, full, o, k0, k1, k2, k3, w0, w1, w2, w3, inv, cnt > 0);
}

/* Method 1, bilinear over the 2x2 around the pixel, its four taps named (clamped to the image): the generic
 * gather below in the same order (so every sum rounds the same way), without its run-time-indexed private
 * arrays. A kernel of its own: in one kernel with the other methods, Intel's CPU compiler took 13.2 ms for
 * the room's shadow and AO at 640x360, here 2.0 (perf/README.md). */
__kernel void upsample_bilinear(UP_PARAMS) {
    UP_PIXEL()
    const int xa = clamp(i0, 0, lw - 1), xb = clamp(i0 + 1, 0, lw - 1);
    const int ya = clamp(j0, 0, lh - 1) * lw, yb = clamp(j0 + 1, 0, lh - 1) * lw;
    const int k0 = ya + xa, k1 = ya + xb, k2 = yb + xa, k3 = yb + xb;
    const float w0 = (1.0f - fu) * (1.0f - fv), w1 = fu * (1.0f - fv), w2 = (1.0f - fu) * fv, w3 = fu * fv;
    float wsum = 0.0f;
    wsum += w0;
    wsum += w1;
    wsum += w2;
    wsum += w3;
    const float inv = wsum > 0.0f ? 1.0f / wsum : 0.0f;
    four_taps(lo, planes, out, lo2, planes2, out2, low, full, o, k0, k1, k2, k3, w0, w1, w2, w3, inv, 1);
}

/* Methods 0 (nearest sample) and 2 (Gaussian over the 4x4 around the pixel): a generic gather. */
__kernel void upsample_factors(UP_PARAMS) {
    UP_PIXEL()
    int idx[16];
    float wt[16];
    int n = 0;
    if (method == 0) {
        idx[0] = clamp(j0 + (fv >= 0.5f), 0, lh - 1) * lw + clamp(i0 + (fu >= 0.5f), 0, lw - 1);
        wt[0] = 1.0f;
        n = 1;
    } else {
        /* Separable spatial weights: 8 exponentials per pixel rather than 16 (PoCL calls them out of line). */
        const float inv2s2 = 1.0f / (2.0f * up_p.z * up_p.z);
        float wx[4], wy[4];
        for (int a = 0; a < 4; ++a) {
            const float du = (float)(a - 1) - fu, dv = (float)(a - 1) - fv;
            wx[a] = exp(-du * du * inv2s2);
            wy[a] = exp(-dv * dv * inv2s2);
        }
        for (int b = 0; b <= 3; ++b)
            for (int a = 0; a <= 3; ++a) {
                const int ii = i0 + a - 1, jj = j0 + b - 1;
                if (ii < 0 || jj < 0 || ii >= lw || jj >= lh) continue;
                idx[n] = jj * lw + ii;
                wt[n] = wx[a] * wy[b];
                ++n;
            }
    }
    float wsum = 0.0f;
    for (int k = 0; k < n; ++k) wsum += wt[k];
    const float inv = wsum > 0.0f ? 1.0f / wsum : 0.0f;
    for (int c = 0; c < planes + planes2; ++c) {
        __global const uchar *src = PLANE_IN(c);
        float acc = 0.0f;
        for (int k = 0; k < n; ++k) acc += wt[k] * (float)src[idx[k]];
        PLANE_OUT(c)[o] = n > 0 ? (uchar)clamp(acc * inv + 0.5f, 0.0f, 255.0f) : (uchar)255;
    }
}
