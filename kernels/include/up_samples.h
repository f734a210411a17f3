/* up_samples.h: the bilateral upsampling's low-resolution samples (upsample.cl upsample_samples writes them,
 * upsample_bilateral_px and upsample_bilateral.cl read them): each sample's camera-relative point and depth (< 0:
 * missed) in spos, its decoded normal in snrm, lw x lh samples, low = lw * lh.
 *
 * Two layouts, by SAMPLES_SOA (hostsched/stages/upsample.py): 0, a float4 per sample (xyz, t; normal xyz,
 * 0), read by one vector load per tap; 1, one plane per component (spos: x, y, z, t; snrm: x, y, z), which
 * upsample_bilateral.cl reads a packet's 4x4 window of (and picks its taps from with AVX2 permutes).
 *
 * Needs: SAMPLES_SOA.
 */
#ifndef CLSDF_UP_SAMPLES_H
#define CLSDF_UP_SAMPLES_H

#ifndef SAMPLES_SOA
#error "build key SAMPLES_SOA missing"
#endif

inline void sample_store(__global float *spos, __global float *snrm, size_t k, size_t low, float3 p, float t,
                         float3 n) {
#if SAMPLES_SOA
    spos[k] = p.x;
    spos[low + k] = p.y;
    spos[2 * low + k] = p.z;
    spos[3 * low + k] = t;
    snrm[k] = n.x;
    snrm[low + k] = n.y;
    snrm[2 * low + k] = n.z;
#else
    ((__global float4 *)spos)[k] = (float4)(p, t);
    ((__global float4 *)snrm)[k] = (float4)(n, 0.0f);
#endif
}
/* The low-resolution columns (or rows) a..b whose samples the bilateral 2x2 taps of the full-resolution pixels
 * x0..x1 read (sample i sits at x = i * div + div / 2: pixel x taps floor((x - div / 2) / div) and the next),
 * clipped to 0..n - 1. x - div / 2 > -div, so the floors are divisions of positive numbers. */
inline void up_lit_span(int x0, int x1, int div, int n, int *a, int *b) {
    *a = max((x0 - div / 2 + div) / div - 1, 0);
    *b = min((x1 - div / 2 + div) / div, n - 1);
}

/* Whether every factor that the taps of the pixels x0..x1 x y0..y1 can read, in every plane of (lo, planes)
 * and (lo2, planes2), is 255 (lit). Then every byte the bilateral method writes there is 255 whatever the
 * weights: a weighted mean of 255s is 255 within a few float ulps (acc * inv + 0.5 lies in (255, 256)), the
 * lone nearest tap of a pixel whose taps have no weight is a 255, and a pixel without a tap is 255 anyway.
 * Samples that missed are checked too, which only leaves more pixels to the weights. */
inline int up_all_lit(int x0, int x1, int y0, int y1, int lw, int lh, int div, __global const uchar *lo,
                      int planes, __global const uchar *lo2, int planes2) {
    int i_a, i_b, j_a, j_b;
    up_lit_span(x0, x1, div, lw, &i_a, &i_b);
    up_lit_span(y0, y1, div, lh, &j_a, &j_b);
    const size_t low = (size_t)lw * lh;
    for (int c = 0; c < planes + planes2; ++c) {
        __global const uchar *src = c < planes ? lo + (size_t)c * low : lo2 + (size_t)(c - planes) * low;
        uint m = 255;
        for (int j = j_a; j <= j_b; ++j)
            for (int i = i_a; i <= i_b; ++i) m &= src[(size_t)j * lw + i];
        if (m != 255) return 0;
    }
    return 1;
}

/* Sample k's point (xyz) and depth (w). */
inline float4 sample_point(__global const float *spos, size_t k, size_t low) {
#if SAMPLES_SOA
    return (float4)(spos[k], spos[low + k], spos[2 * low + k], spos[3 * low + k]);
#else
    return ((__global const float4 *)spos)[k];
#endif
}
/* Sample k's normal. */
inline float3 sample_normal(__global const float *snrm, size_t k, size_t low) {
#if SAMPLES_SOA
    return (float3)(snrm[k], snrm[low + k], snrm[2 * low + k]);
#else
    return ((__global const float4 *)snrm)[k].xyz;
#endif
}
#endif
