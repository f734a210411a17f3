/* shade_packet.cl: shade.cl in ray-packet form (PW > 1 devices).
 *
 * Reads, writes: as shade.cl (its comment has the light model).
 * Grid:   2-D, one work-item per TILE_W x TILE_H pixel tile (platform.h), padded to the work-group size;
 *         out-of-image lanes are masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_SHADOW, HAS_AO, HAS_SSS, ID_BITS
 *
 * The same formulas, in the same order, as shade.cl with shading.h: there one pixel is one work-item, and its
 * loop over the lights with a branch per light kept PoCL from vectorizing across work-items (the CPU shaded
 * one pixel at a time), while Intel's vectorizer masked every branch. Here the lanes are the pixels: the
 * arithmetic is vector code, the branches are selects (a lane's value is the one its branch gives), and the
 * G-buffer and factor reads are per-lane loads, and so are the materials unless the packet has one (then one
 * read, splat). exp2 and log2 are scalar_math.h's polynomials over packets, so both forms round alike.
 */
#include "platform.h"
#include "features.h"
#include "gbuffer.h"

#include "shading.h"
#include "shading_packet.h"

/* A packet's materials (shading.h Material), one lane each. */
typedef struct {
    V3 albedo;
    VF ks, spec;
#if HAS_SSS
    VF has_sss, density, distortion, power, scale, th_scale;
    V3 sss;
#endif
} VMaterial;

/* Reads one Material (shading.h) at mm and gives each VMaterial field with its value to X(field, value):
 * the one list of the fields for both ways of filling a VMaterial (below). */
#if HAS_SSS
#define MATERIAL_SSS(mr, s, X)                                                                            \
    {                                                                                                     \
        const float4 c = (mr)->sss_color_power, k = (mr)->sss_scale;                                      \
        X(has_sss, s.y) X(density, s.z) X(distortion, s.w) X(sss.x, c.x) X(sss.y, c.y) X(sss.z, c.z)      \
        X(power, c.w) X(scale, k.x) X(th_scale, k.y)                                                      \
    }
#else
#define MATERIAL_SSS(mr, s, X)
#endif
#define MATERIAL_READ(mm, X)                                                                              \
    {                                                                                                     \
        __global const Material *mr = (mm);                                                               \
        const float4 a = mr->albedo_ks, s = mr->spec_sss;                                                 \
        X(albedo.x, a.x) X(albedo.y, a.y) X(albedo.z, a.z) X(ks, a.w) X(spec, s.x)                        \
        MATERIAL_SSS(mr, s, X)                                                                            \
    }

__kernel void shade_packet(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 sp,
                           float4 zen, float4 hor, float4 gnd, __global const float *depth,
                           __global const uint *normal, __global const obj_id_t *ids,
                           __global const ushort *obj_material, __global const Material *materials,
                           __global const Light *lights, int n_lights, __global const uchar *shadow,
                           __global const uchar *ao, __global const uchar *thickness, __global float4 *color) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    const VI inside = (lx < width) & (ly < height);
    const float ambient = sp.x, atten = sp.y, exposure = sp.z;
    const size_t plane = (size_t)width * (size_t)height;

    /* Per-lane reads; a lane outside the image or on a missed ray reads pixel 0's factors and material 0. */
    VF t = VF_(-1.0f), occl = VF_(1.0f), thr = VF_(0.0f);
    VI raw = VI_(0), offs = VI_(0), mat = VI_(0);
    for (int l = 0; l < PW; ++l) {
        const int x = bx + l % TILE_W, y = by + l / TILE_W;
        const int o = LANEI(inside, l) ? y * width + x : 0;
        LANEI(offs, l) = o;
        const float tl = LANEI(inside, l) ? depth[o] : -1.0f;
        LANE(t, l) = tl;
        LANEI(raw, l) = (int)normal[o];
        LANEI(mat, l) = tl >= 0.0f ? (int)obj_material[(int)ids[o]] : 0;
#if HAS_SSS
        LANE(thr, l) = (float)thickness[o];
#endif
#if HAS_AO
        LANE(occl, l) = (float)ao[o] * (1.0f / 255.0f);
#endif
    }
    /* The lanes' materials: one read for the packet where they share one (most packets: a 4x2 tile lies on
     * one object), else per lane. The same values either way. */
    VMaterial m;
    const int m0 = LANEI(mat, 0);
    int shared = 1;
    for (int l = 1; l < PW; ++l) shared &= LANEI(mat, l) == m0;
#define SPLAT(f, v) m.f = VF_(v);
#define SET_LANE(f, v) LANE(m.f, l) = (v);
    if (shared) {
        MATERIAL_READ(materials + m0, SPLAT)
    } else {
        for (int l = 0; l < PW; ++l) {
            MATERIAL_READ(materials + LANEI(mat, l), SET_LANE)
        }
    }
#undef SPLAT
#undef SET_LANE
    const VI hit = inside & (t >= 0.0f);

    /* gbuffer.h camera_ray, per lane. */
    const VF px = VI_TO_VF(lx) + 0.5f + jit.x, py = VI_TO_VF(ly) + 0.5f + jit.y;
    const VF sx = (px / (float)width) * 2.0f - 1.0f;
    const VF sy = 1.0f - (py / (float)height) * 2.0f;
    const V3 v = v3_snorm(v3(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                             fwd.z + sx * right.z + sy * up.z));

    /* gbuffer.h oct_decode, per lane: the halves sign-extended by shifts. */
    const VF ex = VI_TO_VF((raw << 16) >> 16) / 32767.0f, ey = VI_TO_VF(raw >> 16) / 32767.0f;
    V3 n = v3(ex, ey, 1.0f - vabs(ex) - vabs(ey));
    const VI fold = n.z < 0.0f;
    n.x = select(n.x, (1.0f - vabs(ey)) * select(VF_(1.0f), VF_(-1.0f), ex < 0.0f), fold);
    n.y = select(n.y, (1.0f - vabs(ex)) * select(VF_(1.0f), VF_(-1.0f), ey < 0.0f), fold);
    n = v3_snorm(n);

    /* shade.cl shade_hit. */
    const V3 p = v3_scale(v, t);
    const V3 sky_n = v_sky(n, zen, hor, gnd);
    V3 c = v3_scale(v3_scalef(v3_mul(m.albedo, sky_n), ambient), occl);
    VF th = VF_(0.0f);
#if HAS_SSS
    th = thr * (1.0f / 255.0f) * m.th_scale;
#endif
    for (int i = 0; i < n_lights; ++i) {
        __global const Light *L = lights + i;
        VF vis = VF_(1.0f);
#if HAS_SHADOW
        const int sidx = (int)L->color_shadow.w;
        if (sidx >= 0) {
            __global const uchar *sh = shadow + (size_t)sidx * plane;
            for (int l = 0; l < PW; ++l) LANE(vis, l) = (float)sh[LANEI(offs, l)] * (1.0f / 255.0f);
        }
#endif
        /* shading.h light_contribution. */
        const float4 lp = L->pos_radius, lc = L->color_shadow;
        const V3 tl = v3(lp.x - p.x, lp.y - p.y, lp.z - p.z);
        const VF dist2 = v3_dot(tl, tl);
        const V3 l = v3_scale(tl, 1.0f / vsqrt(vmax(dist2, VF_(1e-30f))));
        const VF den = 1.0f + atten * dist2;
        const V3 radiance = v3(lc.x / den, lc.y / den, lc.z / den);
        const VF ndl = v3_dot(n, l);
        const V3 h = v3_snorm(v3_sub(l, v));
        const VF spec = m.ks * v_powr(vmax(v3_dot(n, h), VF_(0.0f)), m.spec);
        const VI lit = hit & (ndl > 0.0f);
        c.x = select(c.x, c.x + (m.albedo.x * ndl + spec) * radiance.x * vis, lit);
        c.y = select(c.y, c.y + (m.albedo.y * ndl + spec) * radiance.y * vis, lit);
        c.z = select(c.z, c.z + (m.albedo.z * ndl + spec) * radiance.z * vis, lit);
#if HAS_SSS
        const VI sss = hit & (m.has_sss > 0.0f);
        if (VANY(sss)) {
            const V3 lt = v3_add(l, v3_scale(n, m.distortion));
            const VF vdl = vclamp((-v.x) * (-lt.x) + (-v.y) * (-lt.y) + (-v.z) * (-lt.z), 0.0f, 1.0f);
            const VF tr = v_powr(vdl, m.power) * m.scale * v_exp2p((-m.density * th) * 1.44269504f);
            c.x = select(c.x, c.x + m.albedo.x * m.sss.x * tr * radiance.x, sss);
            c.y = select(c.y, c.y + m.albedo.y * m.sss.y * tr * radiance.y, sss);
            c.z = select(c.z, c.z + m.albedo.z * m.sss.z * tr * radiance.z, sss);
        }
#endif
    }
    c = v3_select(v_sky(v, zen, hor, gnd), c, hit);
    for (int l = 0; l < PW; ++l) {
        const int x = bx + l % TILE_W, y = by + l / TILE_W;
        if (x < width && y < height)
            color[(size_t)y * width + x] = (float4)(LANE(c.x, l) * exposure, LANE(c.y, l) * exposure,
                                                   LANE(c.z, l) * exposure, LANEI(hit, l) ? 1.0f : 0.0f);
    }
}
