/* shading.h: the material and light records (numpy twins MATERIAL_DTYPE and LIGHT_DTYPE in
 * hostsched/stages/shade.py) and the sky, shared by shade.cl and naive.cl.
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
    if (y >= 0.0f) return mix(hor.xyz, zen.xyz, sqrt(y));
    return mix(hor.xyz, gnd.xyz, sqrt(-y));
}
#endif
