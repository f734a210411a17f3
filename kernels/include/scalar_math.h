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
#define s_exp2(x) __builtin_exp2f(x)
#define s_log2(x) __builtin_log2f(x)
#define s_rint(x) __builtin_rintf(x) /* one rounding instruction, to nearest even as rint() */
#else
#define s_sqrt(x) sqrt(x)
#define s_exp2(x) exp2(x)
#define s_log2(x) log2(x)
#define s_rint(x) rint(x)
#endif

inline float s_abs(float x) { return as_float(as_uint(x) & 0x7fffffffu); }
inline float s_min(float a, float b) { return a < b ? a : b; }
inline float s_max(float a, float b) { return a > b ? a : b; }
inline float s_clamp(float x, float lo, float hi) { return s_min(s_max(x, lo), hi); }
inline float s_dot(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
/* Unit vector; a zero vector stays zero (as v3_norm in platform.h). */
inline float3 s_norm(float3 a) { return a * (1.0f / s_sqrt(s_max(s_dot(a, a), 1e-30f))); }
/* x^e for x >= 0 as exp2(e log2 x): the wheel's pow() was 80 % of the shade kernel (room, 640x360); this
 * is within a few float ulps of it for the exponents of materials (relative error about e |log2 x| 2^-23). */
inline float s_powr(float x, float e) { return x > 0.0f ? s_exp2(e * s_log2(x)) : (e == 0.0f ? 1.0f : 0.0f); }
inline float s_exp(float x) { return s_exp2(x * 1.44269504f); }
inline float3 s_mix3(float3 a, float3 b, float t) { return a + (b - a) * t; }
#endif
