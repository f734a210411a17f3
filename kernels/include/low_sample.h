/* low_sample.h: the G-buffer point of a low-resolution effect sample, shared by ao.cl and shadow.cl.
 *
 * Sample (lx, ly) of an effect at 1/div resolution reads the full-resolution pixel at its centre
 * (lx * div + div / 2, clamped to the image): depth t (< 0 where the ray missed), the decoded normal n, the hit
 * object's bias, and, with use_lists, the cull lists of that pixel's cell are added to mask (scene_cull.h).
 * dir is the primary ray through that pixel (primary.h, as trace.cl forms it), so dir * t is the G-buffer's point.
 * Lanes outside the (lw, lh) image are inactive: t stays -1, nothing is read.
 *
 * Needs: PW, scene_cull.h (cull_mask_add, CULL_CELL), gbuffer.h (oct_decode, obj_id_t).
 */
#ifndef CLSDF_LOW_SAMPLE_H
#define CLSDF_LOW_SAMPLE_H

#include "primary.h"

typedef struct {
    VI active; /* lanes inside the low-resolution image */
    VI hit;    /* active lanes whose pixel hit a surface */
    VF t, bias;
    V3 n, dir;
} LowSample;

inline LowSample low_sample(VI lx, VI ly, int width, int height, int lw, int lh, int div, float4 right, float4 up,
                            float4 fwd, float4 jit, __global const float *depth, __global const uint *normal,
                            __global const obj_id_t *ids, __global const float *obj_bias, uint *mask,
                            __global const uchar *lists, int use_lists, int cells_w) {
    LowSample s;
    s.active = (lx < lw) & (ly < lh);
    VI fx = lx * div + div / 2, fy = ly * div + div / 2;
    fx = select(fx, VI_(width - 1), fx > width - 1);
    fy = select(fy, VI_(height - 1), fy > height - 1);
    s.t = VF_(-1.0f);
    s.bias = VF_(0.0f);
    s.n = v3s(0.0f, 0.0f, 1.0f);
    for (int l = 0; l < PW; ++l) {
        if (!LANEI(s.active, l)) continue;
        const int px = LANEI(fx, l), py = LANEI(fy, l), o = py * width + px;
        const float tl = depth[o];
        LANE(s.t, l) = tl;
        if (tl >= 0.0f) {
            const float3 nl = oct_decode(normal[o]);
            LANE(s.n.x, l) = nl.x;
            LANE(s.n.y, l) = nl.y;
            LANE(s.n.z, l) = nl.z;
            LANE(s.bias, l) = obj_bias[ids[o]];
            if (use_lists) cull_mask_add(mask, lists, (py / CULL_CELL) * cells_w + px / CULL_CELL);
        }
    }
    s.dir = primary_dir(fx, fy, width, height, right, up, fwd, jit);
    s.hit = s.active & (s.t >= 0.0f);
    return s;
}

#endif
