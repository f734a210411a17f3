/* gbuffer.h: G-buffer packing ("use every bit").
 *   depth   float32 radial distance t from the camera; -1 where the ray missed
 *   normal  octahedral, two 16-bit snorm in one uint (x in the low half, y in the high half)
 *   id      obj_id_t (features.h): the object index, ID_NONE where the ray missed
 *   steps   ushort sphere-tracing steps (saturating)
 * Octahedral mapping: Cigolle et al., "A Survey of Efficient Representations for Independent Unit Vectors"
 * (JCGT 2014); 16-bit snorm per component keeps the angular error below about 0.005 degrees. */
#ifndef CLSDF_GBUFFER_H
#define CLSDF_GBUFFER_H

#include "scalar_math.h"

inline float oct_sign_(float v) { return v >= 0.0f ? 1.0f : -1.0f; }

/* Without built-in calls (fabs, clamp and rint are out-of-line on PoCL: 2 % of a tight frame's samples). */
inline uint oct_encode(float3 n) {
    float s = s_abs(n.x) + s_abs(n.y) + s_abs(n.z);
    s = s > 0.0f ? s : 1.0f;
    float2 e = (float2)(n.x, n.y) / s;
    if (n.z < 0.0f) {
        float2 f = (float2)((1.0f - s_abs(e.y)) * oct_sign_(e.x), (1.0f - s_abs(e.x)) * oct_sign_(e.y));
        e = f;
    }
    e = (float2)(s_clamp(e.x, -1.0f, 1.0f), s_clamp(e.y, -1.0f, 1.0f));
    int ex = (int)s_rint(e.x * 32767.0f);
    int ey = (int)s_rint(e.y * 32767.0f);
    return ((uint)ex & 0xffffu) | (((uint)ey & 0xffffu) << 16);
}

inline float3 oct_decode(uint v) {
    float ex = (float)(short)(v & 0xffffu) / 32767.0f;
    float ey = (float)(short)(v >> 16) / 32767.0f;
    float3 n = (float3)(ex, ey, 1.0f - s_abs(ex) - s_abs(ey));
    if (n.z < 0.0f) {
        float ox = (1.0f - s_abs(ey)) * oct_sign_(ex);
        float oy = (1.0f - s_abs(ex)) * oct_sign_(ey);
        n.x = ox;
        n.y = oy;
    }
    return s_norm(n);
}

/* A primary ray through pixel (px, py) + jitter: camera-relative, so the origin is 0.
 * right and up are pre-scaled by tan(fov/2) (times the aspect for right). */
inline float3 camera_ray(float px, float py, int width, int height, float4 right, float4 up, float4 fwd) {
    float sx = (px / (float)width) * 2.0f - 1.0f;
    float sy = 1.0f - (py / (float)height) * 2.0f;
    return s_norm(fwd.xyz + sx * right.xyz + sy * up.xyz);
}
#endif
