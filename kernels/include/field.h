/* field.h: sampling baked distance fields from the atlas (hostsched/atlas.py packs them).
 *
 * The atlas is one buffer holding every field's nodes, x fastest then y then z, each field starting at its
 * descriptor's offset (in elements). Elements are half (FIELD_HALF 1: read with vload_half, so no cl_khr_fp16
 * is needed; the host rounded them toward zero, so a stored distance is never larger than the baked one) or
 * float (FIELD_HALF 0).
 *
 * FieldDesc (64 bytes; hostsched/atlas.py FIELD_DESC_DTYPE matches it, and a test checks the layout):
 *   origin.xyz  position of node (0, 0, 0) in the field's mesh coordinates   origin.w  cell (node spacing)
 *   hi.xyz      position of the last node, origin + cell * (dims - 1)        hi.w      1 / cell
 *   nx, ny, nz  node counts (each >= 2)                                      offset    first element
 *   margin      a distance that the mesh keeps from the box on every side (the bake's border), mesh units
 *   slack       how much trilinear interpolation may exceed the true distance near the box (sqrt(3)/2 cell
 *               for a 1-Lipschitz field: the weighted mean distance to the 8 corners), mesh units
 *
 * field_dist(atlas, desc, field, p): p in the field's mesh coordinates, per lane (PW 1 or 16; the 8 corners
 * are gathered lane by lane). Inside the box: trilinear interpolation in float32. Outside, with e the distance
 * from p to the box and q the clamped point, the conservative max(e + margin, sample(q) - slack - e): the mesh
 * is at least margin beyond the box (e + margin <= true distance, L1 >= L2 per axis), and the true distance
 * is at least true(q) - e >= sample(q) - slack - e (1-Lipschitz). It is never more than the true distance
 * (up to the field's own error), and it is continuous across the box's faces up to slack. The caller applies
 * the object's inverse transform and multiplies the result by the object's scale.
 *
 * Needs: PW, CLSDF_BUILTINS (platform.h), FIELD_HALF.
 */
#ifndef CLSDF_FIELD_H
#define CLSDF_FIELD_H

#include "platform.h"

#ifndef FIELD_HALF
#error "FIELD_HALF missing from the build options"
#endif

#if FIELD_HALF
#define FIELD_T half
#define FIELD_LOAD(a, i) vload_half((i), (a))
#else
#define FIELD_T float
#define FIELD_LOAD(a, i) ((a)[(i)])
#endif

typedef struct {
    float4 origin; /* xyz origin, w cell */
    float4 hi;     /* xyz last node, w 1/cell */
    int nx, ny, nz;
    uint offset;
    float margin, slack;
    float pad0, pad1;
} FieldDesc;

/* Trilinear sample of one lane at grid coordinates g (already clamped to the box). */
inline float field_trilinear1(__global const FIELD_T *a, uint base, int nx, int ny, int nz, float gx, float gy,
                              float gz) {
    int i = clamp((int)gx, 0, nx - 2), j = clamp((int)gy, 0, ny - 2), k = clamp((int)gz, 0, nz - 2);
    float tx = gx - (float)i, ty = gy - (float)j, tz = gz - (float)k;
    uint sx = 1, sy = (uint)nx, sz = (uint)nx * (uint)ny;
    uint o = base + (uint)k * sz + (uint)j * sy + (uint)i;
    float c000 = FIELD_LOAD(a, o), c100 = FIELD_LOAD(a, o + sx);
    float c010 = FIELD_LOAD(a, o + sy), c110 = FIELD_LOAD(a, o + sy + sx);
    float c001 = FIELD_LOAD(a, o + sz), c101 = FIELD_LOAD(a, o + sz + sx);
    float c011 = FIELD_LOAD(a, o + sz + sy), c111 = FIELD_LOAD(a, o + sz + sy + sx);
    float c00 = c000 + (c100 - c000) * tx, c10 = c010 + (c110 - c010) * tx;
    float c01 = c001 + (c101 - c001) * tx, c11 = c011 + (c111 - c011) * tx;
    float c0 = c00 + (c10 - c00) * ty, c1 = c01 + (c11 - c01) * ty;
    return c0 + (c1 - c0) * tz;
}

inline VF field_dist(__global const FIELD_T *atlas, __global const FieldDesc *desc, int field, V3 p) {
    __global const FieldDesc *fd = desc + field;
    const float4 o = fd->origin, h = fd->hi;
    const int nx = fd->nx, ny = fd->ny, nz = fd->nz;
    const uint base = fd->offset;
    V3 q = v3(vclamp(p.x, o.x, h.x), vclamp(p.y, o.y, h.y), vclamp(p.z, o.z, h.z));
    V3 dq = v3_sub(p, q);
    VF e = v3_len(dq);
    V3 g = v3_scalef(v3_addf(q, -o.x, -o.y, -o.z), h.w);
    VF s;
#if PW == 1
    s = field_trilinear1(atlas, base, nx, ny, nz, g.x, g.y, g.z);
#else
    for (int l = 0; l < PW; ++l)
        LANE(s, l) = field_trilinear1(atlas, base, nx, ny, nz, LANE(g.x, l), LANE(g.y, l), LANE(g.z, l));
#endif
    VF outside = vmax(e + fd->margin, s - fd->slack - e);
    return select(s, outside, e > 0.0f);
}

#endif
