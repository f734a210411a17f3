/* shade.cl: deferred shading of the G-buffer.
 *
 * Reads:  depth, normal, id (G-buffer); per-object material index; materials; point lights; sky;
 *         shadow factors (one uchar plane per shadowing light, HAS_SHADOW), AO (uchar, HAS_AO),
 *         SSS thickness (uchar, HAS_SSS) at full resolution (already upsampled)
 * Writes: colour (float4, linear, exposure applied; alpha 1 on hits, 0 on sky)
 * Grid:   2-D, one work-item per pixel, padded to the work-group size.
 * Needs:  HAS_SHADOW, HAS_AO, HAS_SSS, ID_BITS, CLSDF_BUILTINS (scalar_math.h: no out-of-line built-ins)
 *
 * Light model: Blinn-Phong, diffuse albedo * max(n.l, 0) plus specular_strength * (n.h)^specular, each light
 * scaled by colour * intensity / (1 + attenuation * distance^2) and by its shadow factor; ambient is the sky
 * colour seen by the normal (zenith/horizon/ground blend) times albedo, the ambient strength and AO.
 * Translucency (HAS_SSS): the "fast translucency" of Barre-Brisebois and Bouchard (GDC 2011), with the
 * thickness from the G-buffer: I = (dot(v, -(l + n * distortion)) saturate)^power * scale * exp(-density * thickness).
 */
#include "features.h"
#include "gbuffer.h"

#include "shading.h"

/* The lit colour of a hit at distance t along v (before exposure). */
inline float3 shade_hit(float t, float3 v, int o, int width, int height, float ambient, float atten,
                        float4 zen, float4 hor, float4 gnd, __global const uint *normal,
                        __global const obj_id_t *ids, __global const ushort *obj_material,
                        __global const Material *materials, __global const Light *lights, int n_lights,
                        __global const uchar *shadow, __global const uchar *ao, __global const uchar *thickness) {
    const float3 p = v * t;
    const float3 n = oct_decode(normal[o]);
    const int oid = (int)ids[o];
    __global const Material *m = materials + obj_material[oid];
    const float3 albedo = m->albedo_ks.xyz;
    float occl = 1.0f;
#if HAS_AO
    occl = (float)ao[o] * (1.0f / 255.0f);
#endif
    float3 c = albedo * sky_color(n, zen, hor, gnd) * ambient * occl;
    const size_t plane = (size_t)width * (size_t)height;
    float th = 0.0f;
#if HAS_SSS
    th = (float)thickness[o] * (1.0f / 255.0f) * m->sss_scale.y;
#endif
    for (int i = 0; i < n_lights; ++i) {
        __global const Light *L = lights + i;
        float vis = 1.0f;
#if HAS_SHADOW
        const int sidx = (int)L->color_shadow.w;
        if (sidx >= 0) vis = (float)shadow[(size_t)sidx * plane + o] * (1.0f / 255.0f);
#endif
        c += light_contribution(L, m, albedo, p, n, v, atten, vis, th);
    }
    return c;
}

__kernel void shade(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 sp,
                    float4 zen, float4 hor, float4 gnd, __global const float *depth,
                    __global const uint *normal, __global const obj_id_t *ids,
                    __global const ushort *obj_material, __global const Material *materials,
                    __global const Light *lights, int n_lights, __global const uchar *shadow,
                    __global const uchar *ao, __global const uchar *thickness, __global float4 *color) {
    const int x = (int)get_global_id(0);
    const int y = (int)get_global_id(1);
    if (x >= width || y >= height) return; /* no barrier in this kernel */
    const int o = y * width + x;
    const float ambient = sp.x, atten = sp.y, exposure = sp.z;
    const float3 v = camera_ray((float)x + 0.5f + jit.x, (float)y + 0.5f + jit.y, width, height, right, up, fwd);
    const float t = depth[o];
    const int hit = t >= 0.0f;
    const float3 c = hit ? shade_hit(t, v, o, width, height, ambient, atten, zen, hor, gnd, normal, ids,
                                     obj_material, materials, lights, n_lights, shadow, ao, thickness)
                         : sky_color(v, zen, hor, gnd);
    /* One store for hits and sky alike, alpha converted from the hit flag. With a store in each branch
     * (sky with alpha 0 then return; lit with alpha 1), and again with one store of "hit ? 1.0f : 0.0f",
     * Intel's OpenCL CPU compiler 2026.2, vectorizing across work-items, gave 18 of the 318 sky pixels of
     * a 29x19 frame alpha 1, their RGB right (tests/test_cross_impl.py, the random scene). */
    color[o] = (float4)(c * exposure, (float)hit);
}
