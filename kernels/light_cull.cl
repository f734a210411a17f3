/* light_cull.cl: per-cell lists of the objects that can change a cell's shadow or AO factors.
 *
 * Reads:  depth (full resolution), object bounds (camera-relative AABBs, +-1e30 where unbounded; with
 *         LC_VEC their struct-of-arrays copy), light positions (camera-relative)
 * Writes: shadow lists (n_lights planes of cells x LIST_STRIDE uchar) and AO lists (cells x LIST_STRIDE)
 *         List layout: byte 0 the count (0..LIST_MAX) or LIST_ALL (255: overflow, use every object), then the
 *         8-bit object IDs (255 is never an ID).
 * Grid:   2-D, one work-item per CULL_CELL x CULL_CELL pixel cell (a quarter of the resolution), padded to
 *         the work-group size; padding work-items return at once (no barrier in this kernel).
 * Needs:  CULL_CELL, LIST_MAX, LIST_STRIDE, LC_VEC (hostsched/stages/light_cull.py), ID_BITS == 8.
 *
 * Conservative by construction, so culling never changes the image (tests/stages/test_light_cull.py):
 *  - the cell's surface points are enclosed in a sphere (centre c * (t_min + t_max) / 2 on the cell's centre
 *    ray, radius the largest distance of any of the cell's hit points from it): the depth range, not an
 *    average, so depth discontinuities within a cell are covered;
 *  - shadow: the stage clamps every step to margin = shadow_margin * |light - start| (shadow.cl), so an
 *    object farther than that from the whole path never changes a sample. The paths of the cell all lie in
 *    the capsule from the sphere's centre to the light with the sphere's radius (plus the start offset); an
 *    object is listed when its box, grown by that radius plus the margin, meets the capsule's axis;
 *  - AO: taps lie within radius of the start point and a tap only sees distances below radius + offset
 *    (ao.cl), so an object is listed when its box is within R + 2 (offset + radius) of the centre (squared
 *    distances compared, in both forms of the object loop).
 * This relies on each object's distance being at least the distance to its bounds, which holds for exact
 * distances; bounds (smooth operators, repetition) may be smaller, so the AO reach is doubled. The shadow
 * margin is not (it is already 2 / k of the light distance, twice the penumbra cone): a bound that is less
 * than half the true distance at a margin's distance could change a shadow sample.
 */
#include "features.h"
#include "gbuffer.h"
#include "packet_cull.h"

#if ID_BITS != 8
#error "light_cull needs 8-bit object IDs (more than 255 objects disable culling)"
#endif

/* The arithmetic below avoids OpenCL built-ins (fmin, fmax, fabs, length, distance, normalize: out-of-line
 * calls on the PoCL 3.0 wheel) for scalar_math.h's inline forms: the cell-object loop is the whole kernel. */

/* The pixel-centre ray as trace.cl computes it (same expression order, so the points agree to rounding). */
inline float3 pixel_ray(int x, int y, int width, int height, float4 right, float4 up, float4 fwd, float4 jit) {
    float sx = ((float)x + 0.5f + jit.x) * (2.0f / (float)width) - 1.0f;
    float sy = 1.0f - ((float)y + 0.5f + jit.y) * (2.0f / (float)height);
    return s_norm((float3)(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                           fwd.z + sx * right.z + sy * up.z));
}

/* The object loops: with LC_VEC (PoCL's CPU devices: hostsched.device.decide cull_lanes), eight objects at a time in
 * float8 lanes from the bounds' struct-of-arrays copy ``soa`` (lo.x, lo.y, lo.z, hi.x, hi.y, hi.z rows of
 * soa_stride floats, a multiple of 8), with the same operations in the same order as the one-object tests,
 * so the lists are the same bytes (tests/stages/test_light_cull.py); else one object at a time (Intel's
 * runtime vectorizes that loop across work-items; on GPUs work-items are the lanes). The IDs are appended in
 * ascending order either way. */
#ifndef LC_VEC
#error "LC_VEC missing (hostsched/stages/light_cull.py)"
#endif

#if LC_VEC
#define LC_LANE ((int8)(0, 1, 2, 3, 4, 5, 6, 7))
inline float8 lc_min(float8 a, float8 b) { return a < b ? a : b; }
inline float8 lc_max(float8 a, float8 b) { return a > b ? a : b; }
/* Whether any lane is set, by halves (any() is an out-of-line call on the PoCL 3.0 wheel). */
inline int lc_any(int8 m) {
    const int4 a = m.lo | m.hi;
    const int2 b = a.lo | a.hi;
    return (b.x | b.y) != 0;
}

#define LOAD_BOXES(i0)                                                                                        \
    const float8 lx = *(__global const float8 *)(soa + (i0));                                                 \
    const float8 ly = *(__global const float8 *)(soa + soa_stride + (i0));                                    \
    const float8 lz = *(__global const float8 *)(soa + 2 * soa_stride + (i0));                                \
    const float8 hx = *(__global const float8 *)(soa + 3 * soa_stride + (i0));                                \
    const float8 hy = *(__global const float8 *)(soa + 4 * soa_stride + (i0));                                \
    const float8 hz = *(__global const float8 *)(soa + 5 * soa_stride + (i0));

/* The IDs i0 + l of the lanes l set in ok, ascending, after the n already in list. */
#define LIST_APPEND(list, ok, i0, n)                                                                          \
    if (lc_any(ok)) {                                                                                         \
        const int8 okv = (ok);                                                                                \
        for (int l = 0; l < 8; ++l)                                                                           \
            if (((const int *)&okv)[l]) {                                                                     \
                if ((n) < LIST_MAX) (list)[1 + (n)] = (uchar)((i0) + l);                                      \
                ++(n);                                                                                        \
            }                                                                                                 \
    }

/* One axis of segment_meets (packet_cull.h) for eight boxes. */
#define SLAB8(c, tc, lo, hi)                                                                                  \
    if (s->tc) {                                                                                              \
        ok &= !((s->a.c < (lo) - r) | (s->a.c > (hi) + r));                                                   \
    } else {                                                                                                  \
        const float8 u0 = ((lo) - r - s->a.c) * s->inv.c, u1 = ((hi) + r - s->a.c) * s->inv.c;                \
        t0 = lc_max(t0, lc_min(u0, u1));                                                                      \
        t1 = lc_min(t1, lc_max(u0, u1));                                                                      \
    }

/* segment_meets for eight boxes: -1 in the lanes whose box [lo - r, hi + r] the segment meets. */
inline int8 segment_meets8(const Segment *s, float8 lx, float8 ly, float8 lz, float8 hx, float8 hy, float8 hz,
                           float r) {
    int8 ok = (int8)(-1);
    float8 t0 = (float8)(0.0f), t1 = (float8)(1.0f);
    SLAB8(x, tx, lx, hx)
    SLAB8(y, ty, ly, hy)
    SLAB8(z, tz, lz, hz)
    return ok & (t0 <= t1);
}

/* box_point_dist2 for eight boxes. */
inline float8 box_point_dist2_8(float3 p, float8 lx, float8 ly, float8 lz, float8 hx, float8 hy, float8 hz) {
    const float8 z = (float8)(0.0f);
    const float8 qx = lc_max(lc_max(lx - p.x, p.x - hx), z);
    const float8 qy = lc_max(lc_max(ly - p.y, p.y - hy), z);
    const float8 qz = lc_max(lc_max(lz - p.z, p.z - hz), z);
    return qx * qx + qy * qy + qz * qz;
}
#endif

/* sh: x shadow start offset per unit t, y largest per-object bias, z shadow margin per unit length.
 * ao: x AO start offset per unit t, y largest per-object bias, z AO radius (scene units). */
__kernel void light_cull(int width, int height, int cells_w, int cells_h, float4 right, float4 up, float4 fwd,
                         float4 jit, float4 sh, float4 ao, __global const float *depth,
                         __global const float4 *bounds, __global const float *soa, int soa_stride, int n_obj,
                         __global const float4 *lights, int n_lights,
                         __global uchar *shadow_lists, __global uchar *ao_lists, int do_ao) {
    const int cx = (int)get_global_id(0), cy = (int)get_global_id(1);
    if (cx >= cells_w || cy >= cells_h) return;
    const int x0 = cx * CULL_CELL, y0 = cy * CULL_CELL;
    const int x1 = min(x0 + CULL_CELL, width), y1 = min(y0 + CULL_CELL, height);
    float tmin = MAXFLOAT, tmax = -1.0f;
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            float t = depth[y * width + x];
            if (t >= 0.0f) {
                tmin = s_min(tmin, t);
                tmax = s_max(tmax, t);
            }
        }
    const size_t cell = (size_t)cy * cells_w + cx;
    const size_t n_cells = (size_t)cells_w * cells_h;
    if (tmax < 0.0f) { /* no surface in this cell: no lane of any effect reads its lists */
        for (int j = 0; j < n_lights; ++j) shadow_lists[((size_t)j * n_cells + cell) * LIST_STRIDE] = 0;
        if (do_ao) ao_lists[cell * LIST_STRIDE] = 0;
        return;
    }
    const float3 c = pixel_ray(x0, y0, width, height, right, up, fwd, jit) +
                     pixel_ray(x1 - 1, y1 - 1, width, height, right, up, fwd, jit);
    const float3 centre = s_norm(c) * (0.5f * (tmin + tmax));
    float rad2 = 0.0f; /* the largest squared distance: sqrt is monotone, so one root after the loop is the same */
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            float t = depth[y * width + x];
            if (t >= 0.0f) {
                const float3 dp = pixel_ray(x, y, width, height, right, up, fwd, jit) * t - centre;
                rad2 = s_max(rad2, s_dot(dp, dp));
            }
        }
    float rad = s_sqrt(rad2);
    /* Rounding: the effect kernels rebuild the points in their own (packet) arithmetic. */
    rad += 1e-5f * tmax + 1e-6f;

    for (int j = 0; j < n_lights; ++j) {
        const float3 L = lights[j].xyz;
        const float reach = rad + sh.x * tmax + sh.y;
        const float3 lc = L - centre;
        const float margin = sh.z * (s_sqrt(s_dot(lc, lc)) + reach);
        __global uchar *list = shadow_lists + ((size_t)j * n_cells + cell) * LIST_STRIDE;
        const Segment seg = segment_of(centre, L);
        const float r = reach + margin;
        int n = 0;
#if LC_VEC
        for (int i0 = 0; i0 < n_obj; i0 += 8) {
            LOAD_BOXES(i0)
            const int8 ok = segment_meets8(&seg, lx, ly, lz, hx, hy, hz, r) & (LC_LANE + i0 < n_obj);
            LIST_APPEND(list, ok, i0, n)
        }
#else
        for (int i = 0; i < n_obj; ++i) {
            const float3 lo = bounds[2 * i].xyz, hi = bounds[2 * i + 1].xyz;
            if (segment_meets(&seg, lo, hi, r)) {
                if (n < LIST_MAX) list[1 + n] = (uchar)i;
                ++n;
            }
        }
#endif
        list[0] = (uchar)(n <= LIST_MAX ? n : LIST_ALL);
    }
    if (do_ao) {
        const float reach = rad + 2.0f * (ao.x * tmax + ao.y + ao.z);
        __global uchar *list = ao_lists + cell * LIST_STRIDE;
        const float reach2 = reach * reach;
        int n = 0;
#if LC_VEC
        for (int i0 = 0; i0 < n_obj; i0 += 8) {
            LOAD_BOXES(i0)
            const int8 ok = (box_point_dist2_8(centre, lx, ly, lz, hx, hy, hz) <= reach2) & (LC_LANE + i0 < n_obj);
            LIST_APPEND(list, ok, i0, n)
        }
#else
        for (int i = 0; i < n_obj; ++i) {
            const float3 lo = bounds[2 * i].xyz, hi = bounds[2 * i + 1].xyz;
            if (box_point_dist2(centre, lo, hi) <= reach2) {
                if (n < LIST_MAX) list[1 + n] = (uchar)i;
                ++n;
            }
        }
#endif
        list[0] = (uchar)(n <= LIST_MAX ? n : LIST_ALL);
    }
}
