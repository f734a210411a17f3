/* platform.h: the one place where devices differ.
 *
 * Every stage is written once over the packet types below. A work-item traces PW rays at once; the device
 * profile (hostsched/device.py decide) picks PW from what the device reports:
 *   PW == 1   GPUs and Oclgrind: VF is float, one ray per work-item, the classic form;
 *   PW == 8   CPU devices whose native_vector_width_float is 8 (AVX2): float8, a 4x2 pixel tile;
 *   PW == 16  CPU devices with 16 (AVX-512): float16, a 4x4 tile. Lanes are updated with select(); PoCL's
 *             vectorizer never vectorizes a data-dependent step loop on its own, so the packet is explicit,
 *             and one packet is one vector register (wider, clang splits it at every call it does not
 *             inline and notes it with -Wpsabi: the build log explains that note).
 *   PW == 4   CPUs with 4-float vectors (SSE, NEON); any width may be forced with trace.packet.
 *
 * Masks are VI values from comparisons: all bits set (vector) or 1 (scalar) where true. Combine them only
 * with &, | and ! (never ~, which differs between the two forms) and test them with VANY / VALL.
 *
 * CLSDF_BUILTINS=1 replaces OpenCL built-ins that the PoCL 3.0 wheel calls out of line by clang builtins; 0
 * keeps the portable built-ins. The profile sets it on PoCL for x86 only where the register holds the
 * packet: the sqrt builtins need AVX-512 for PW 16 and AVX for PW 8 (PoCL compiles for the host CPU).
 * select() is inline in every form.
 *
 * Needs: PW, CLSDF_BUILTINS.
 */
#ifndef CLSDF_PLATFORM_H
#define CLSDF_PLATFORM_H

#ifndef PW
#error "PW (rays per work-item) is missing from the build options"
#endif
#ifndef CLSDF_BUILTINS
#error "CLSDF_BUILTINS is missing from the build options"
#endif

#if PW == 1
typedef float VF;
typedef int VI;
typedef uint VU;
#define AS_VF(x) as_float(x)
#define AS_VI(x) as_int(x)
#define VF_TO_VI(x) ((int)(x))
#define VI_TO_VF(x) ((float)(x))
#define VANY(m) ((m) != 0)
#define VALL(m) ((m) != 0)
#define LANE_IDS 0
#define TILE_W 1
#define TILE_H 1
#elif PW == 4
typedef float4 VF;
typedef int4 VI;
typedef uint4 VU;
#define AS_VF(x) as_float4(x)
#define AS_VI(x) as_int4(x)
#define VF_TO_VI(x) convert_int4(x)
#define VI_TO_VF(x) convert_float4(x)
#define LANE_IDS ((int4)(0, 1, 2, 3))
#define TILE_W 2
#define TILE_H 2
#elif PW == 8
typedef float8 VF;
typedef int8 VI;
typedef uint8 VU;
#define AS_VF(x) as_float8(x)
#define AS_VI(x) as_int8(x)
#define VF_TO_VI(x) convert_int8(x)
#define VI_TO_VF(x) convert_float8(x)
#define LANE_IDS ((int8)(0, 1, 2, 3, 4, 5, 6, 7))
#define TILE_W 4
#define TILE_H 2
#elif PW == 16
typedef float16 VF;
typedef int16 VI;
typedef uint16 VU;
#define AS_VF(x) as_float16(x)
#define AS_VI(x) as_int16(x)
#if CLSDF_BUILTINS
#define VF_TO_VI(x) __builtin_convertvector((x), int16)
#define VI_TO_VF(x) __builtin_convertvector((x), float16)
#else
#define VF_TO_VI(x) convert_int16(x)
#define VI_TO_VF(x) convert_float16(x)
#endif
#define LANE_IDS ((int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
#define TILE_W 4
#define TILE_H 4
#else
#error "PW must be 1, 4, 8 or 16"
#endif

/* select() through the conditional operator, in every form: OpenCL C 1.2 (6.3.i) defines a ? b : c with a
 * vector condition as select(c, b, a) (per component, on the mask's MSB; a scalar condition tests != 0, as
 * select does), and clang emits it as an inline blend. The PoCL 3.0 wheel calls select() out of line: a
 * 16-lane tracer of 40 shapes made 220 calls per step, each spilling its operands (perf/README.md).
 * PoCL's own headers define select as a macro (to its _cl_select), hence the #undef. */
#undef select
#define select(a, b, m) ((m) ? (b) : (a))

#if PW > 1
/* OR-reduction of the sign bits: PoCL calls any()/all() out of line. */
inline int vany_(VI m) {
    int r = 0;
    for (int l = 0; l < PW; ++l) r |= ((const int *)&m)[l];
    return r < 0;
}
inline int vall_(VI m) {
    int r = -1;
    for (int l = 0; l < PW; ++l) r &= ((const int *)&m)[l];
    return r < 0;
}
#define VANY(m) vany_(m)
#define VALL(m) vall_(m)
#endif

/* Lane l of a packet value, readable and writable (l < PW). */
#define LANE(v, l) (((float *)&(v))[l])
#define LANEI(v, l) (((int *)&(v))[l])

#define VF_(x) ((VF)(x))
#define VI_(x) ((VI)(x))
/* Every lane true, as comparisons give it: -1 in a vector lane, 1 for a scalar (PW 1). */
#define MASK_ALL (PW == 1 ? 1 : -1)

inline VF vmin(VF a, VF b) { return select(b, a, a < b); }
inline VF vmax(VF a, VF b) { return select(b, a, a > b); }
inline VF vclamp(VF x, float lo, float hi) { return vmin(vmax(x, VF_(lo)), VF_(hi)); }
inline VF vabs(VF x) { return AS_VF(AS_VI(x) & 0x7fffffff); }
inline VF vsign(VF x) { return select(VF_(1.0f), VF_(-1.0f), x < 0.0f); }
inline VF vmix(VF a, VF b, VF t) { return a + (b - a) * t; }

#if CLSDF_BUILTINS && PW == 16
inline VF vsqrt(VF x) { return __builtin_ia32_sqrtps512(x, 4); }
inline VF vfloor(VF x) { return __builtin_elementwise_floor(x); }
#elif CLSDF_BUILTINS && PW == 8
/* The wheel's sqrt for 8 lanes is a call too: inline, scene A's trace at PW 8 took 0.68x the time. */
inline VF vsqrt(VF x) { return __builtin_ia32_sqrtps256(x); }
inline VF vfloor(VF x) { return __builtin_elementwise_floor(x); }
#elif CLSDF_BUILTINS
inline VF vsqrt(VF x) { return sqrt(x); }
inline VF vfloor(VF x) { return __builtin_elementwise_floor(x); }
#else
inline VF vsqrt(VF x) { return sqrt(x); }
inline VF vfloor(VF x) { return floor(x); }
#endif
/* Rare, off the hot path: the portable built-ins are fine. */
inline VF vatan2(VF y, VF x) { return atan2(y, x); }
inline VF vpow(VF x, VF y) { return pow(x, y); }
inline VF vexp(VF x) { return exp(x); }
inline VF vcos(VF x) { return cos(x); }
inline VF vsin(VF x) { return sin(x); }

/* Half bits to float, inline (vload_half is an out-of-line call on the PoCL 3.0 wheel). Exact for every half:
 * the bits shifted into a float's place read as the value times 2^-112 (subnormals included), so the product
 * by 2^112 is exact; infinities and NaNs keep their class. */
inline float half_to_float(ushort h) {
    const uint bits = (uint)h;
    const float m = as_float((bits & 0x7fffu) << 13) * 0x1p112f;
    const uint sign = (bits & 0x8000u) << 16;
    const uint special = 0x7f800000u | ((bits & 0x03ffu) << 13);
    return as_float(((bits & 0x7c00u) == 0x7c00u ? special : as_uint(m)) | sign);
}

/* A 3-vector of packets. float3 would occupy 16 bytes and has no packet form; this struct has both. */
typedef struct {
    VF x, y, z;
} V3;

inline V3 v3(VF x, VF y, VF z) { V3 r; r.x = x; r.y = y; r.z = z; return r; }
inline V3 v3s(float x, float y, float z) { return v3(VF_(x), VF_(y), VF_(z)); }
inline V3 v3_add(V3 a, V3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
inline V3 v3_sub(V3 a, V3 b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
inline V3 v3_mul(V3 a, V3 b) { return v3(a.x * b.x, a.y * b.y, a.z * b.z); }
inline V3 v3_scale(V3 a, VF s) { return v3(a.x * s, a.y * s, a.z * s); }
inline V3 v3_scalef(V3 a, float s) { return v3(a.x * s, a.y * s, a.z * s); }
inline V3 v3_addf(V3 a, float x, float y, float z) { return v3(a.x + x, a.y + y, a.z + z); }
inline V3 v3_abs(V3 a) { return v3(vabs(a.x), vabs(a.y), vabs(a.z)); }
inline V3 v3_maxf(V3 a, float m) { return v3(vmax(a.x, VF_(m)), vmax(a.y, VF_(m)), vmax(a.z, VF_(m))); }
inline V3 v3_minv(V3 a, V3 b) { return v3(vmin(a.x, b.x), vmin(a.y, b.y), vmin(a.z, b.z)); }
inline V3 v3_maxv(V3 a, V3 b) { return v3(vmax(a.x, b.x), vmax(a.y, b.y), vmax(a.z, b.z)); }
inline VF v3_dot(V3 a, V3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline VF v3_dotf(V3 a, float x, float y, float z) { return a.x * x + a.y * y + a.z * z; }
inline VF v3_len(V3 a) { return vsqrt(v3_dot(a, a)); }
inline VF v3_maxc(V3 a) { return vmax(a.x, vmax(a.y, a.z)); }
inline VF v3_minc(V3 a) { return vmin(a.x, vmin(a.y, a.z)); }
inline V3 v3_cross(V3 a, V3 b) {
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
inline V3 v3_norm(V3 a) {
    VF l = v3_len(a);
    return v3_scale(a, 1.0f / vmax(l, VF_(1e-30f)));
}
inline V3 v3_select(V3 a, V3 b, VI m) { return v3(select(a.x, b.x, m), select(a.y, b.y, m), select(a.z, b.z, m)); }
/* Rows of a 3x3 matrix, given as 9 literal floats (row-major): the code generator's transform form. */
inline V3 v3_mat(V3 p, float m00, float m01, float m02, float m10, float m11, float m12, float m20, float m21,
                 float m22) {
    return v3(p.x * m00 + p.y * m01 + p.z * m02, p.x * m10 + p.y * m11 + p.z * m12,
              p.x * m20 + p.y * m21 + p.z * m22);
}

#endif
