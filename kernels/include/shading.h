/* shading.h: the material and light records (numpy twins MATERIAL_DTYPE and LIGHT_DTYPE in
 * hostsched/stages/shade.py), the sky and one light's contribution, shared by shade.cl and naive.cl.
 *
 * Needs: HAS_SSS; scalar_math.h (through gbuffer.h).
 */
#ifndef CLSDF_SHADING_H
#define CLSDF_SHADING_H

/* Material (clsdf/render.py MATERIAL_DTYPE): albedo.xyz + specular strength; .x specular exponent,
 * .y has_sss, .z sss density, .w sss distortion; sss colour.xyz + power; .x sss scale. */
typedef struct {
    float4 albedo_ks;
    float4 spec_sss;
    float4 sss_color_power;
    float4 sss_scale;
} Material;

/* Light: position (camera-relative) + radius; colour * intensity + shadow plane index (-1: no shadow). */
typedef struct {
    float4 pos_radius;
    float4 color_shadow;
} Light;

inline float3 sky_color(float3 d, float4 zen, float4 hor, float4 gnd) {
    float y = d.y;
    if (y >= 0.0f) return s_mix3(hor.xyz, zen.xyz, s_sqrt(y));
    return s_mix3(hor.xyz, gnd.xyz, s_sqrt(-y));
}
/* One point light's contribution at p (camera-relative) with unit normal n, unit view ray v: Blinn-Phong
 * (diffuse + specular_strength (n.h)^specular) times the light's colour / (1 + atten d^2) and its shadow
 * factor vis; plus, for SSS materials (HAS_SSS), the fast translucency with thickness th (scene units). */
inline float3 light_contribution(__global const Light *L, __global const Material *m, float3 albedo, float3 p,
                                 float3 n, float3 v, float atten, float vis, float th) {
    const float3 tl = L->pos_radius.xyz - p;
    const float dist2 = s_dot(tl, tl);
    const float3 l = tl * (1.0f / s_sqrt(s_max(dist2, 1e-30f)));
    const float3 radiance = L->color_shadow.xyz / (1.0f + atten * dist2);
    float3 c = (float3)(0.0f, 0.0f, 0.0f);
    const float ndl = s_dot(n, l);
    if (ndl > 0.0f) {
        const float3 h = s_norm(l - v);
        const float spec = m->albedo_ks.w * s_powr(s_max(s_dot(n, h), 0.0f), m->spec_sss.x);
        c += (albedo * ndl + spec) * radiance * vis;
    }
#if HAS_SSS
    if (m->spec_sss.y > 0.0f) {
        const float3 lt = l + n * m->spec_sss.w;
        const float vdl = s_clamp(s_dot(-v, -lt), 0.0f, 1.0f);
        const float tr = s_powr(vdl, m->sss_color_power.w) * m->sss_scale.x * s_exp(-m->spec_sss.z * th);
        c += albedo * m->sss_color_power.xyz * tr * radiance;
    }
#endif
    return c;
}
#endif
