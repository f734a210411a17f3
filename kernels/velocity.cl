/* velocity.cl: per-pixel screen-space motion since the previous frame, in pixels.
 *
 * Reads:  depth (float, radial t, -1 on miss), id (obj_id_t); the current camera and the previous one; per
 *         object, the map from this frame's camera-relative world space to the previous frame's
 *         (prev_world_from_object * object_from_world, both camera translations folded in on the host)
 * Writes: velocity (float2 per pixel): current position minus previous position, x to the right, y down, in
 *         pixels of the unjittered projection; VEL_INVALID in both components where the point was behind the
 *         previous camera
 * Grid:   2-D, one work-item per pixel, padded to the work-group size.
 * Needs:  ID_BITS
 *
 * The current position of a pixel's sample is its jittered sample point (x + 0.5 + jit): that is where the
 * unjittered projection puts the surface point the ray hit, so a static scene has zero velocity under any
 * jitter. Missed rays see the sky at infinity: only the camera's rotation moves it.
 */
#include "features.h"
#include "gbuffer.h"

#define VEL_INVALID 1.0e9f

/* Where the previous camera (basis pr, pu, pf as in camera_ray) puts a camera-relative point q, in pixels;
 * .z is the depth along the view axis (not positive: behind the camera). */
inline float3 project_prev(float3 q, float4 pr, float4 pu, float4 pf, int width, int height) {
    float lam = dot(q, pf.xyz);
    float il = lam > 0.0f ? 1.0f / lam : 0.0f;
    float sx = dot(q, pr.xyz) * il / dot(pr.xyz, pr.xyz);
    float sy = dot(q, pu.xyz) * il / dot(pu.xyz, pu.xyz);
    return (float3)((sx + 1.0f) * 0.5f * (float)width, (1.0f - sy) * 0.5f * (float)height, lam);
}

/* motion: 3 float4 rows per object (prev_rel = M * (cur_rel, 1)); ids at or above n_motion keep still. */
__kernel void velocity(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 p_right,
                       float4 p_up, float4 p_fwd, __global const float *depth, __global const obj_id_t *ids,
                       __global const float4 *motion, int n_motion, __global float2 *vel) {
    const int x = (int)get_global_id(0);
    const int y = (int)get_global_id(1);
    if (x >= width || y >= height) return; /* no barrier in this kernel */
    const int o = y * width + x;
    const float cx = (float)x + 0.5f + jit.x, cy = (float)y + 0.5f + jit.y;
    const float3 d = camera_ray(cx, cy, width, height, right, up, fwd);
    const float t = depth[o];
    float3 q = d; /* a miss: the direction alone (a point at infinity) */
    if (t >= 0.0f) {
        const float3 p = d * t;
        const int oid = (int)ids[o];
        q = p;
        if (oid < n_motion) {
            float4 p4 = (float4)(p, 1.0f);
            q = (float3)(dot(motion[3 * oid], p4), dot(motion[3 * oid + 1], p4), dot(motion[3 * oid + 2], p4));
        }
    }
    float3 pp = project_prev(q, p_right, p_up, p_fwd, width, height);
    vel[o] = pp.z > 0.0f ? (float2)(cx - pp.x, cy - pp.y) : (float2)(VEL_INVALID, VEL_INVALID);
}
