/* scalar_math.h: scalar float helpers without OpenCL built-in calls, for the one-pixel-per-work-item stages
 * (shade, upsample) and the G-buffer decode. On the PoCL 3.0 wheel dot, normalize, fabs, fmax, clamp, mix
 * are out-of-line library calls (platform.h says the same for packets); these are plain arithmetic, and sqrt
 * is the compiler's builtin where CLSDF_BUILTINS says the host compiler has it.
 *
 * Needs: CLSDF_BUILTINS.
 */
#ifndef CLSDF_SCALAR_MATH_H
#define CLSDF_SCALAR_MATH_H

#ifndef CLSDF_BUILTINS
#error "build key CLSDF_BUILTINS missing"
#endif

#if CLSDF_BUILTINS
#define s_sqrt(x) __builtin_sqrtf(x)
#define s_rint(x) __builtin_rintf(x) /* one rounding instruction, to nearest even as rint() */
#else
#define s_sqrt(x) sqrt(x)
#define s_rint(x) rint(x)
#endif

inline float s_abs(float x) { return as_float(as_uint(x) & 0x7fffffffu); }
inline float s_min(float a, float b) { return a < b ? a : b; }
inline float s_max(float a, float b) { return a > b ? a : b; }
inline float s_clamp(float x, float lo, float hi) { return s_min(s_max(x, lo), hi); }
inline float s_dot(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
/* Unit vector; a zero vector stays zero (as v3_norm in platform.h). */
inline float3 s_norm(float3 a) { return a * (1.0f / s_sqrt(s_max(s_dot(a, a), 1e-30f))); }
/* exp2 and log2 as plain arithmetic, for shading (shade.cl, shade_packet.cl, naive.cl), written as macros
 * over float or a packet so that every form rounds alike: the built-ins are out-of-line calls on PoCL and in
 * a packet. Cephes' polynomials: exp2(x) = 2^n (1 + f P(f)) with n = x rounded (by the 1.5 * 2^23 addition,
 * exact for |x| <= 126) and |f| <= 1/2; ln(1 + m) = m - m^2 / 2 + m^3 Q(m) on m + 1 in [sqrt(1/2), sqrt(2)).
 * Against float64 (tests/stages/test_shade.py, bounds 1.2e-7): exp2 within 7.2e-8 relative on [-126, 126],
 * log2 within 5.7e-8 absolute where |log2 x| < 1 and 5.9e-8 relative elsewhere, on normal floats; so x^e is
 * within about (e |log2 x| + 1) 1.2e-7 of the exact power, relative. Below -126 exp2 is 0 (no subnormals);
 * log2 takes normal floats (0 is s_powr's case). */
#define EXP2_MAGIC 12582912.0f /* 1.5 * 2^23: adding it rounds to an integer, in its low mantissa bits */
#define EXP2_P(f)                                                                                        \
    ((((((1.535336188319500e-4f * (f) + 1.339887440266574e-3f) * (f) + 9.618437357674640e-3f) * (f) +    \
        5.550332471162809e-2f) * (f) + 2.402264791363012e-1f) * (f) + 6.931472028550421e-1f) * (f))
#define LN1P_Q(m)                                                                                          \
    (((((((((7.0376836292e-2f * (m) - 1.1514610310e-1f) * (m) + 1.1676998740e-1f) * (m) - 1.2420140846e-1f) * \
           (m) + 1.4249322787e-1f) * (m) - 1.6668057665e-1f) * (m) + 2.0000714765e-1f) * (m) -          \
        2.4999993993e-1f) * (m) + 3.3333331174e-1f))

inline float s_exp2p(float x) {
    const float xc = s_clamp(x, -126.0f, 126.0f);
    const float r = xc + EXP2_MAGIC;
    const float f = xc - (r - EXP2_MAGIC);
    const float y = (1.0f + EXP2_P(f)) * as_float((as_int(r) - as_int(EXP2_MAGIC) + 127) << 23);
    return x < -126.0f ? 0.0f : y;
}
inline float s_log2p(float x) {
    const int b = as_int(x);
    const float m0 = as_float((b & 0x007fffff) | 0x3f000000); /* [1/2, 1) */
    const int lo = m0 < 0.70710678f;
    const int e = ((b >> 23) & 0xff) - 126 - lo;
    const float m = (lo ? m0 + m0 : m0) - 1.0f;
    const float z = m * m;
    return (m + (LN1P_Q(m) * m * z - 0.5f * z)) * 1.44269504088896f + (float)e;
}
/* x^e for x >= 0 as exp2(e log2 x) (the wheel's pow() was 80 % of the shade kernel, room 640x360). */
inline float s_powr(float x, float e) { return x > 0.0f ? s_exp2p(e * s_log2p(x)) : (e == 0.0f ? 1.0f : 0.0f); }
inline float s_exp(float x) { return s_exp2p(x * 1.44269504f); }
inline float3 s_mix3(float3 a, float3 b, float t) { return a + (b - a) * t; }
#endif
