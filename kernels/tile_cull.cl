/* tile_cull.cl: per 8x8 pixel tile, the objects whose bounds meet the tile's view frustum.
 *
 * Reads:  object bounds (camera-relative: a bounding sphere, then an oriented box; radius < 0 marks an
 *         unbounded object such as a plane, always listed), the camera
 * Writes: count[tile] (ushort: the number of listed objects, or TILE_OVERFLOW when more than tile_max meet
 *         the tile: that tile falls back to all objects), ids[tile * tile_max + k] (obj_id_t, ascending
 *         object index, so ties between equal distances resolve as in the unculled union)
 * Grid:   2-D, one work-item per 8x8 tile, ceil(width / 8) x ceil(height / 8) padded to the work-group size;
 *         padding work-items write nothing.
 * Needs:  ID_BITS
 *
 * The frustum is the whole tile's, not its centre ray's: the pyramid from the camera through the outer pixel
 * edges of the tile's pixels (clipped to the image: border tiles of sizes that are not multiples of 8 are
 * smaller), widened by margin pixels on each side. The margin covers what the tracer sees off its rays: the
 * hit tolerance (d < eps * t) and the normal samples (h = normal_epsilon * footprint * t), so that an object
 * the list leaves out can never change a G-buffer value (hostsched/stages/tile_cull.py chooses it).
 * Tests, each conservative (an object that meets the frustum is never dropped):
 *   1. sphere: outside if it lies wholly behind one of the four side planes;
 *   2. oriented box: outside if it lies wholly behind one of the four side planes, or if its extent along one
 *      of its own axes misses the frustum's (a half line or the whole line) on that axis.
 * tests/stages/test_tile_cull.py holds the float64 numpy twin.
 */
#include "features.h"
/* scalar_math.h's inline forms of dot, fabs and normalize: out-of-line calls on the PoCL 3.0 wheel (the
 * room's tile_cull 1.6 -> 0.9 ms on PoCL, 1.07 -> 0.76 on Intel, the same lists). */
#include "scalar_math.h"

#define TILE 8
#define TILE_OVERFLOW 0xFFFF

/* Bounds (hostsched/stages/tile_cull.py BOUNDS_DTYPE): sphere centre + radius; box centre; box axes (unit)
 * with the half extent along each in .w. */
typedef struct {
    float4 sphere;
    float4 center;
    float4 axis[3];
} Bounds;

inline float3 tile_corner(float x, float y, int width, int height, float3 right, float3 up, float3 fwd) {
    float sx = x * (2.0f / (float)width) - 1.0f;
    float sy = 1.0f - y * (2.0f / (float)height);
    return fwd + sx * right + sy * up;
}

/* jit: x, y sub-pixel jitter in pixels (as in trace.cl). */
__kernel void tile_cull(int width, int height, float4 right4, float4 up4, float4 fwd4, float4 jit, float margin,
                        __global const Bounds *bounds, int n_objects, int tile_max, __global ushort *count,
                        __global obj_id_t *ids) {
    const int tx = (int)get_global_id(0), ty = (int)get_global_id(1);
    const int tiles_w = (width + TILE - 1) / TILE, tiles_h = (height + TILE - 1) / TILE;
    if (tx >= tiles_w || ty >= tiles_h) return; /* no barrier in this kernel */
    const float3 right = right4.xyz, up = up4.xyz, fwd = fwd4.xyz;
    const int x0 = tx * TILE, y0 = ty * TILE;
    const int x1 = min(x0 + TILE, width), y1 = min(y0 + TILE, height);
    /* Pixel p covers [p, p + 1] shifted by the jitter; its ray goes through p + 0.5 + jitter. */
    const float xa = (float)x0 + jit.x - margin, xb = (float)x1 + jit.x + margin;
    const float ya = (float)y0 + jit.y - margin, yb = (float)y1 + jit.y + margin;
    float3 c[4];
    c[0] = tile_corner(xa, ya, width, height, right, up, fwd);
    c[1] = tile_corner(xb, ya, width, height, right, up, fwd);
    c[2] = tile_corner(xb, yb, width, height, right, up, fwd);
    c[3] = tile_corner(xa, yb, width, height, right, up, fwd);
    const float3 mid = c[0] + c[1] + c[2] + c[3];
    float3 pn[4];
    for (int i = 0; i < 4; ++i) {
        float3 nrm = s_norm(cross(c[i], c[(i + 1) & 3]));
        pn[i] = s_dot(nrm, mid) < 0.0f ? -nrm : nrm; /* inward */
    }
    const int tile = ty * tiles_w + tx;
    __global obj_id_t *out = ids + (size_t)tile * (size_t)tile_max;
    int n = 0;
    for (int o = 0; o < n_objects; ++o) {
        __global const Bounds *b = bounds + o;
        const float4 s = b->sphere;
        bool in = true;
        if (s.w >= 0.0f) {
            for (int i = 0; i < 4; ++i) in = in && s_dot(pn[i], s.xyz) >= -s.w;
            const float3 bc = b->center.xyz;
            for (int i = 0; i < 4 && in; ++i) {
                float ext = 0.0f;
                for (int k = 0; k < 3; ++k) ext += b->axis[k].w * s_abs(s_dot(pn[i], b->axis[k].xyz));
                in = s_dot(pn[i], bc) + ext >= 0.0f;
            }
            for (int k = 0; k < 3 && in; ++k) {
                const float3 a = b->axis[k].xyz;
                bool any_pos = false, any_neg = false;
                for (int i = 0; i < 4; ++i) {
                    float pr = s_dot(a, c[i]);
                    any_pos = any_pos || pr > 0.0f;
                    any_neg = any_neg || pr < 0.0f;
                }
                const float pc = s_dot(a, bc), h = b->axis[k].w;
                /* The frustum's extent along a: [any_neg ? -inf : 0, any_pos ? inf : 0]. */
                if (!any_neg && pc + h < 0.0f) in = false;
                if (!any_pos && pc - h > 0.0f) in = false;
            }
        }
        if (in) {
            if (n < tile_max) out[n] = (obj_id_t)o;
            ++n;
        }
    }
    count[tile] = (ushort)(n > tile_max ? TILE_OVERFLOW : n);
}
