/* light_cull.cl: per-cell lists of the objects that can change a cell's shadow or AO factors.
 *
 * Reads:  depth (full resolution), object bounds (camera-relative AABBs, +-1e30 where unbounded), light
 *         positions (camera-relative)
 * Writes: shadow lists (n_lights planes of cells x LIST_STRIDE uchar) and AO lists (cells x LIST_STRIDE)
 *         List layout: byte 0 the count (0..LIST_MAX) or LIST_ALL (255: overflow, use every object), then the
 *         8-bit object IDs (255 is never an ID).
 * Grid:   2-D, one work-item per CULL_CELL x CULL_CELL pixel cell (a quarter of the resolution), padded to
 *         the work-group size; padding work-items return at once (no barrier in this kernel).
 * Needs:  CULL_CELL, LIST_MAX, LIST_STRIDE (hostsched/stages/light_cull.py), ID_BITS == 8.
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
 *    (ao.cl), so an object is listed when its box is within R + 2 (offset + radius) of the centre.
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

/* sh: x shadow start offset per unit t, y largest per-object bias, z shadow margin per unit length.
 * ao: x AO start offset per unit t, y largest per-object bias, z AO radius (scene units). */
__kernel void light_cull(int width, int height, int cells_w, int cells_h, float4 right, float4 up, float4 fwd,
                         float4 jit, float4 sh, float4 ao, __global const float *depth,
                         __global const float4 *bounds, int n_obj, __global const float4 *lights, int n_lights,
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
        int n = 0;
        for (int i = 0; i < n_obj; ++i) {
            const float3 lo = bounds[2 * i].xyz, hi = bounds[2 * i + 1].xyz;
            if (segment_meets_box(centre, L, lo, hi, reach + margin)) {
                if (n < LIST_MAX) list[1 + n] = (uchar)i;
                ++n;
            }
        }
        list[0] = (uchar)(n <= LIST_MAX ? n : LIST_ALL);
    }
    if (do_ao) {
        const float reach = rad + 2.0f * (ao.x * tmax + ao.y + ao.z);
        __global uchar *list = ao_lists + cell * LIST_STRIDE;
        int n = 0;
        for (int i = 0; i < n_obj; ++i) {
            const float3 lo = bounds[2 * i].xyz, hi = bounds[2 * i + 1].xyz;
            if (box_point_dist(centre, lo, hi) <= reach) {
                if (n < LIST_MAX) list[1 + n] = (uchar)i;
                ++n;
            }
        }
        list[0] = (uchar)(n <= LIST_MAX ? n : LIST_ALL);
    }
}
