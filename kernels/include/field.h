/* field.h: sampling baked distance fields from the atlas (hostsched/atlas.py packs them).
 *
 * The atlas is one buffer holding every field's nodes, x fastest then y then z, each field starting at its
 * descriptor's offset (in elements). Elements are half (FIELD_HALF 1: read as bits, so no cl_khr_fp16
 * is needed; the host rounded them toward zero, so a stored distance is never larger than the baked one) or
 * float (FIELD_HALF 0).
 *
 * Brick fields (qstep > 0; clsdf/bricks.py bakes them) live in the same buffer, read through byte and int2
 * views of it: ``offset`` is the first of the field's indirection entries (int2 units: brick index or -1,
 * and the bits of the float signed distance at the brick's centre), one per brick of 8 cells a side, x
 * fastest; ``pool`` the byte offset of the bricks, 9^3 byte codes each (the shared border included, so a
 * sample reads one brick), value = (code - 127) * qstep, quantized toward zero. The sampler clamps the
 * brick's trilinear value to [dc - r, dc + r], dc the centre distance and r the distance to the centre: a
 * signed distance is 1-Lipschitz, so the truth lies in that interval, and in a stored brick this only moves
 * the value toward the truth. BRICK_EMPTY: an empty brick has no point within the band (the bake stores every
 * brick that could hold one: clsdf/bricks.py), so there the value is sign(dc) max(band - qstep, |dc| - r),
 * never larger in magnitude than the truth. The cone bound alone fell to 0 at an empty brick's corners, where
 * the truth is at least the band, and a ray passing there stopped as a hit wherever the hit band was wider
 * than that (the room at 96x54: 43 % of mesh hits within a cell, dense 77 %). The stored band's value is the
 * dense field's minus less than one qstep in magnitude (the codes' rounding toward zero).
 *
 * FieldDesc (64 bytes; hostsched/atlas.py FIELD_DESC_DTYPE matches it, and a test checks the layout):
 *   origin.xyz  position of node (0, 0, 0) in the field's mesh coordinates   origin.w  cell (node spacing)
 *   hi.xyz      position of the last node, origin + cell * (dims - 1)        hi.w      1 / cell
 *   nx, ny, nz  node counts (each >= 2)                                      offset    first element/entry
 *   margin      a distance that the mesh keeps from the box on every side (the bake's border), mesh units
 *   slack       how much trilinear interpolation may exceed the true distance near the box (sqrt(3)/2 cell
 *               for a 1-Lipschitz field: the weighted mean distance to the 8 corners), mesh units
 *   pool        brick fields: byte offset of the brick pool           qstep  brick code step; 0: dense
 *
 * field_dist(atlas, desc, field, p): p in the field's mesh coordinates, per lane (PW 1 or 16; the 8 corners
 * are gathered lane by lane). Inside the box: trilinear interpolation in float32. Outside, with e the distance
 * from p to the box and q the clamped point, the conservative max(e + margin, sample(q) - slack - e): the mesh
 * is at least margin beyond the box (e + margin <= true distance, L1 >= L2 per axis), and the true distance
 * is at least true(q) - e >= sample(q) - slack - e (1-Lipschitz; a brick sample is no larger than the dense one
 * or is a lower bound itself). It is never more than the true distance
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
/* The one-ray form (GPUs) reads halves with vload_half, a native conversion there; packets convert bits as
 * packets (field_trilinear below). */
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
    uint pool;
    float qstep;
} FieldDesc;

#define BRICK_CELLS 8
#define BRICK_N 9 /* nodes per brick side */
#define BRICK_BYTES 729
#define BRICK_ZERO 127
/* The band less one code step: no empty brick holds a point nearer, and a value at it or above is the band's
 * clamp (or the cone bound beyond it), a lower bound (field_dist_lb). */
#define BRICK_FLOOR(fd) ((fd)->qstep * (float)(BRICK_ZERO - 1))

/* Brick sample of one lane at grid coordinates g (clamped to the box). */
inline float brick_sample1(__global const FIELD_T *a, __global const FieldDesc *fd, float gx, float gy,
                           float gz) {
    const int nbx = (fd->nx + 6) / BRICK_CELLS, nby = (fd->ny + 6) / BRICK_CELLS, nbz = (fd->nz + 6) / BRICK_CELLS;
    int bi = (int)(gx * 0.125f), bj = (int)(gy * 0.125f), bk = (int)(gz * 0.125f);
    bi = bi < 0 ? 0 : (bi > nbx - 1 ? nbx - 1 : bi);
    bj = bj < 0 ? 0 : (bj > nby - 1 ? nby - 1 : bj);
    bk = bk < 0 ? 0 : (bk > nbz - 1 ? nbz - 1 : bk);
    const float lx = gx - (float)(bi * BRICK_CELLS), ly = gy - (float)(bj * BRICK_CELLS);
    const float lz = gz - (float)(bk * BRICK_CELLS);
    const int2 e = ((__global const int2 *)a)[fd->offset + (uint)((bk * nby + bj) * nbx + bi)];
    const float dc = as_float(e.y);
    float tri = 0.0f;
    if (e.x >= 0) {
        int i = (int)lx, j = (int)ly, k = (int)lz;
        i = i < 0 ? 0 : (i > BRICK_CELLS - 1 ? BRICK_CELLS - 1 : i);
        j = j < 0 ? 0 : (j > BRICK_CELLS - 1 ? BRICK_CELLS - 1 : j);
        k = k < 0 ? 0 : (k > BRICK_CELLS - 1 ? BRICK_CELLS - 1 : k);
        const float tx = lx - (float)i, ty = ly - (float)j, tz = lz - (float)k;
        __global const uchar *b = (__global const uchar *)a + fd->pool + (uint)e.x * BRICK_BYTES +
                                  (uint)((k * BRICK_N + j) * BRICK_N + i);
        const float c000 = (float)b[0], c100 = (float)b[1], c010 = (float)b[BRICK_N];
        const float c110 = (float)b[BRICK_N + 1], c001 = (float)b[BRICK_N * BRICK_N];
        const float c101 = (float)b[BRICK_N * BRICK_N + 1], c011 = (float)b[BRICK_N * BRICK_N + BRICK_N];
        const float c111 = (float)b[BRICK_N * BRICK_N + BRICK_N + 1];
        const float c00 = c000 + (c100 - c000) * tx, c10 = c010 + (c110 - c010) * tx;
        const float c01 = c001 + (c101 - c001) * tx, c11 = c011 + (c111 - c011) * tx;
        const float c0 = c00 + (c10 - c00) * ty, c1 = c01 + (c11 - c01) * ty;
        tri = (c0 + (c1 - c0) * tz - (float)BRICK_ZERO) * fd->qstep;
    }
    const float cell = fd->origin.w;
    const float rx = (lx - 0.5f * BRICK_CELLS) * cell, ry = (ly - 0.5f * BRICK_CELLS) * cell;
    const float rz = (lz - 0.5f * BRICK_CELLS) * cell;
    const float r = sqrt(rx * rx + ry * ry + rz * rz);
    if (e.x < 0) return copysign(fmax(BRICK_FLOOR(fd), fabs(dc) - r), dc); /* BRICK_EMPTY */
    return fmin(fmax(tri, dc - r), dc + r);
}

/* Trilinear sample of one lane at grid coordinates g (already clamped to the box). */
inline float field_trilinear1(__global const FIELD_T *a, uint base, int nx, int ny, int nz, float gx, float gy,
                              float gz) {
    /* Ternaries, not clamp(): the built-in is an out-of-line call on the PoCL 3.0 wheel, three per sample
     * (scene B at 60 objects: the culled trace in 0.55x the time without them). */
    int i = (int)gx, j = (int)gy, k = (int)gz;
    i = i < 0 ? 0 : (i > nx - 2 ? nx - 2 : i);
    j = j < 0 ? 0 : (j > ny - 2 ? ny - 2 : j);
    k = k < 0 ? 0 : (k > nz - 2 ? nz - 2 : k);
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

#if PW > 1
/* Packet form of field_trilinear1, the same arithmetic in the same order (so the same values): indices,
 * fractions and the seven lerps as packet operations, only the 8 x PW corner loads lane by lane. Half
 * corners are gathered as bits and converted as packets (vload_half is an out-of-line call per corner on the
 * PoCL 3.0 wheel): the bits shifted into a float's place read as the value times 2^-112 (subnormals
 * included), so the product by 2^112 is exact; infinities and NaNs keep their class. */
#if FIELD_HALF
inline VF field_half_bits(VI b) {
    const VF m = AS_VF((b & 0x7fff) << 13) * 0x1p112f;
    const VI special = VI_(0x7f800000) | ((b & 0x03ff) << 13);
    const VI r = select(AS_VI(m), special, (b & 0x7c00) == 0x7c00);
    return AS_VF(r | select(VI_(0), VI_(INT_MIN), (b & 0x8000) != 0));
}
#define FIELD_CORNER_T VI
#define FIELD_CORNER(v, l) LANEI(v, l)
#define FIELD_CORNER_LOAD(a, i) ((int)((__global const ushort *)(a))[(i)])
#define FIELD_CORNER_VALUE(v) field_half_bits(v)
#else
#define FIELD_CORNER_T VF
#define FIELD_CORNER(v, l) LANE(v, l)
#define FIELD_CORNER_LOAD(a, i) ((a)[(i)])
#define FIELD_CORNER_VALUE(v) (v)
#endif

inline VF field_trilinear(__global const FIELD_T *a, uint base, int nx, int ny, int nz, V3 g) {
    VI i = VF_TO_VI(g.x), j = VF_TO_VI(g.y), k = VF_TO_VI(g.z);
    i = select(i, VI_(0), i < 0);
    i = select(i, VI_(nx - 2), i > nx - 2);
    j = select(j, VI_(0), j < 0);
    j = select(j, VI_(ny - 2), j > ny - 2);
    k = select(k, VI_(0), k < 0);
    k = select(k, VI_(nz - 2), k > nz - 2);
    const VF tx = g.x - VI_TO_VF(i), ty = g.y - VI_TO_VF(j), tz = g.z - VI_TO_VF(k);
    const uint sx = 1, sy = (uint)nx, sz = (uint)nx * (uint)ny;
    FIELD_CORNER_T h000, h100, h010, h110, h001, h101, h011, h111;
    for (int l = 0; l < PW; ++l) {
        const uint o = base + (uint)LANEI(k, l) * sz + (uint)LANEI(j, l) * sy + (uint)LANEI(i, l);
        FIELD_CORNER(h000, l) = FIELD_CORNER_LOAD(a, o);
        FIELD_CORNER(h100, l) = FIELD_CORNER_LOAD(a, o + sx);
        FIELD_CORNER(h010, l) = FIELD_CORNER_LOAD(a, o + sy);
        FIELD_CORNER(h110, l) = FIELD_CORNER_LOAD(a, o + sy + sx);
        FIELD_CORNER(h001, l) = FIELD_CORNER_LOAD(a, o + sz);
        FIELD_CORNER(h101, l) = FIELD_CORNER_LOAD(a, o + sz + sx);
        FIELD_CORNER(h011, l) = FIELD_CORNER_LOAD(a, o + sz + sy);
        FIELD_CORNER(h111, l) = FIELD_CORNER_LOAD(a, o + sz + sy + sx);
    }
    const VF c000 = FIELD_CORNER_VALUE(h000), c100 = FIELD_CORNER_VALUE(h100);
    const VF c010 = FIELD_CORNER_VALUE(h010), c110 = FIELD_CORNER_VALUE(h110);
    const VF c001 = FIELD_CORNER_VALUE(h001), c101 = FIELD_CORNER_VALUE(h101);
    const VF c011 = FIELD_CORNER_VALUE(h011), c111 = FIELD_CORNER_VALUE(h111);
    const VF c00 = c000 + (c100 - c000) * tx, c10 = c010 + (c110 - c010) * tx;
    const VF c01 = c001 + (c101 - c001) * tx, c11 = c011 + (c111 - c011) * tx;
    const VF c0 = c00 + (c10 - c00) * ty, c1 = c01 + (c11 - c01) * ty;
    return c0 + (c1 - c0) * tz;
}

/* Packet form of brick_sample1: brick coordinates and the interpolation as packet operations, the entry and
 * the 8 corner codes lane by lane (an empty lane loads no codes). */
inline VF brick_sample(__global const FIELD_T *a, __global const FieldDesc *fd, V3 g) {
    const int nbx = (fd->nx + 6) / BRICK_CELLS, nby = (fd->ny + 6) / BRICK_CELLS, nbz = (fd->nz + 6) / BRICK_CELLS;
    VI bi = VF_TO_VI(g.x * 0.125f), bj = VF_TO_VI(g.y * 0.125f), bk = VF_TO_VI(g.z * 0.125f);
    bi = select(bi, VI_(0), bi < 0);
    bi = select(bi, VI_(nbx - 1), bi > nbx - 1);
    bj = select(bj, VI_(0), bj < 0);
    bj = select(bj, VI_(nby - 1), bj > nby - 1);
    bk = select(bk, VI_(0), bk < 0);
    bk = select(bk, VI_(nbz - 1), bk > nbz - 1);
    const VF lx = g.x - VI_TO_VF(bi * BRICK_CELLS), ly = g.y - VI_TO_VF(bj * BRICK_CELLS);
    const VF lz = g.z - VI_TO_VF(bk * BRICK_CELLS);
    VI i = VF_TO_VI(lx), j = VF_TO_VI(ly), k = VF_TO_VI(lz);
    i = select(i, VI_(0), i < 0);
    i = select(i, VI_(BRICK_CELLS - 1), i > BRICK_CELLS - 1);
    j = select(j, VI_(0), j < 0);
    j = select(j, VI_(BRICK_CELLS - 1), j > BRICK_CELLS - 1);
    k = select(k, VI_(0), k < 0);
    k = select(k, VI_(BRICK_CELLS - 1), k > BRICK_CELLS - 1);
    const VF tx = lx - VI_TO_VF(i), ty = ly - VI_TO_VF(j), tz = lz - VI_TO_VF(k);
    const VI cellidx = (bk * nby + bj) * nbx + bi, inb = (k * BRICK_N + j) * BRICK_N + i;
    __global const int2 *ent = (__global const int2 *)a + fd->offset;
    __global const uchar *pool = (__global const uchar *)a + fd->pool;
    VI h000, h100, h010, h110, h001, h101, h011, h111, filled;
    VF dc;
    for (int l = 0; l < PW; ++l) {
        const int2 e = ent[LANEI(cellidx, l)];
        LANE(dc, l) = as_float(e.y);
        LANEI(filled, l) = e.x >= 0 ? -1 : 0;
        if (e.x >= 0) {
            __global const uchar *b = pool + (uint)e.x * BRICK_BYTES + (uint)LANEI(inb, l);
            LANEI(h000, l) = b[0];
            LANEI(h100, l) = b[1];
            LANEI(h010, l) = b[BRICK_N];
            LANEI(h110, l) = b[BRICK_N + 1];
            LANEI(h001, l) = b[BRICK_N * BRICK_N];
            LANEI(h101, l) = b[BRICK_N * BRICK_N + 1];
            LANEI(h011, l) = b[BRICK_N * BRICK_N + BRICK_N];
            LANEI(h111, l) = b[BRICK_N * BRICK_N + BRICK_N + 1];
        } else {
            LANEI(h000, l) = LANEI(h100, l) = LANEI(h010, l) = LANEI(h110, l) = BRICK_ZERO;
            LANEI(h001, l) = LANEI(h101, l) = LANEI(h011, l) = LANEI(h111, l) = BRICK_ZERO;
        }
    }
    const VF c000 = VI_TO_VF(h000), c100 = VI_TO_VF(h100), c010 = VI_TO_VF(h010), c110 = VI_TO_VF(h110);
    const VF c001 = VI_TO_VF(h001), c101 = VI_TO_VF(h101), c011 = VI_TO_VF(h011), c111 = VI_TO_VF(h111);
    const VF c00 = c000 + (c100 - c000) * tx, c10 = c010 + (c110 - c010) * tx;
    const VF c01 = c001 + (c101 - c001) * tx, c11 = c011 + (c111 - c011) * tx;
    const VF c0 = c00 + (c10 - c00) * ty, c1 = c01 + (c11 - c01) * ty;
    const VF tri = select(VF_(0.0f), (c0 + (c1 - c0) * tz - (float)BRICK_ZERO) * fd->qstep, filled);
    const float cell = fd->origin.w;
    const VF rx = (lx - 0.5f * BRICK_CELLS) * cell, ry = (ly - 0.5f * BRICK_CELLS) * cell;
    const VF rz = (lz - 0.5f * BRICK_CELLS) * cell;
    const VF r = vsqrt(rx * rx + ry * ry + rz * rz);
    /* An empty brick (BRICK_EMPTY above): the band, one code step less, or the cone bound where larger. */
    const VF ad = vmax(VF_(BRICK_FLOOR(fd)), vabs(dc) - r);
    const VF empty = select(-ad, ad, dc >= 0.0f);
    return select(empty, vmin(vmax(tri, dc - r), dc + r), filled);
}
#endif

/* field_dist_lb: field_dist_below, and in *lb the lanes whose value is only a lower bound of the distance,
 * not the distance: outside the box (e + margin, or the clamped point's sample less slack and e), and in a
 * brick field a value at the band's clamp. The primary tracers step by such a value but never take it as a
 * hit (march.h, as a world-field step): where the hit band d < hit_epsilon x footprint x t is wider than the
 * brick band (or the box's margin), a ray would stop at the clamp, up to the band short of a surface that
 * may not be there at all (bricks, the room at 96x54: 43 % of mesh hits within a cell of exact, dense 77 %).
 *
 * field_dist_below: field_dist times ``scale`` (an instance's), or, in BOUND_SKIP builds, where every lane's
 * box distance already puts that at or above ``bound`` (outside the box, e > 0, the field is at least
 * e + margin), that lower bound without the sample. The comparison and the value returned are the same floats, so the value is never below
 * the bound: with a union's running minimum as the bound the union is unchanged bit for bit (a value at or
 * above the minimum never replaces it), and the 8 x PW corner loads of the objects that cannot win are
 * skipped. */
inline VF field_dist_lb(__global const FIELD_T *atlas, __global const FieldDesc *desc, int field, V3 p,
                        float scale, VF bound, VI *lb) {
    __global const FieldDesc *fd = desc + field;
    const float4 o = fd->origin, h = fd->hi;
    const int nx = fd->nx, ny = fd->ny, nz = fd->nz;
    const uint base = fd->offset;
    V3 q = v3(vclamp(p.x, o.x, h.x), vclamp(p.y, o.y, h.y), vclamp(p.z, o.z, h.z));
    V3 dq = v3_sub(p, q);
    VF e = v3_len(dq);
    const VF lower = e + fd->margin; /* a lower bound of the field outside the box only (e > 0) */
#if BOUND_SKIP
    const VF lower_s = lower * scale;
    if (VALL((e > 0.0f) & (lower_s >= bound))) {
        *lb = e > 0.0f;
        return lower_s;
    }
#endif
    V3 g = v3_scalef(v3_addf(q, -o.x, -o.y, -o.z), h.w);
    VF s;
    if (fd->qstep > 0.0f) { /* a brick field (the same for every lane) */
#if PW == 1
        s = brick_sample1(atlas, fd, g.x, g.y, g.z);
#else
        s = brick_sample(atlas, fd, g);
#endif
    } else {
#if PW == 1
        s = field_trilinear1(atlas, base, nx, ny, nz, g.x, g.y, g.z);
#else
        s = field_trilinear(atlas, base, nx, ny, nz, g);
#endif
    }
    VF outside = vmax(lower, s - fd->slack - e);
    /* Brick field: a magnitude at the band's clamp or above (BRICK_FLOOR). */
    const VI clamp_b = fd->qstep > 0.0f ? (vabs(s) >= VF_(BRICK_FLOOR(fd))) : VI_(0);
    *lb = (e > 0.0f) | clamp_b;
    return select(s, outside, e > 0.0f) * scale;
}

inline VF field_dist_below(__global const FIELD_T *atlas, __global const FieldDesc *desc, int field, V3 p,
                           float scale, VF bound) {
    VI unused;
    return field_dist_lb(atlas, desc, field, p, scale, bound, &unused);
}

inline VF field_dist(__global const FIELD_T *atlas, __global const FieldDesc *desc, int field, V3 p) {
    return field_dist_below(atlas, desc, field, p, 1.0f, VF_(INFINITY));
}

#endif
