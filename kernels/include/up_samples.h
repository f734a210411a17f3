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
