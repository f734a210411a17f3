/* ao.cl: ambient occlusion from several directions around the normal, at 1/divisor of the resolution.
 *
 * Reads:  depth, normal, id (G-buffer, full resolution), per-object start bias, tap directions (tangent
 *         space), the AO cull lists (light_cull.cl, when use_lists), or in CULL_PACKET builds (more than 255
 *         objects) per-object bounds and instance records for a per-packet list (packet_cull.h), the scene
 * Writes: uchar AO factor (255 open, lower where occluded; 255 where the ray missed) at
 *         (lh, lw) = ceil((height, width) / divisor)
 * Grid:   2-D, one work-item per TILE_W x TILE_H tile of low-resolution pixels (platform.h), padded to the
 *         work-group size; out-of-image lanes are masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, N_OBJECTS, CULL_CELL, LIST_STRIDE
 *
 * Low-resolution pixel (x, y) stands for the full-resolution pixel (x * div + div / 2, y * div + div / 2), as
 * in shadow.cl. From the start point o = p + n * off (off as in shadow.cl), direction j (unit, cos_j = its
 * normal component) has taps at h_i = radius * (i + 1) / taps, in scene units. An open plane would give the
 * distance off + h_i cos_j at a tap, so the tap's occlusion is how much nearer the scene is than that:
 *     occ_ij = clamp((off + h_i cos_j - d) / (h_i cos_j), 0, 1),   weight w_i = 0.75^i,
 *     ao = clamp(1 - strength * sum_ij w_i occ_ij / (dirs * sum_i w_i), 0, 1).
 * An open plane gives exactly 1, a corner less. A tap only sees d below off + h_i cos_j, so objects farther
 * than that never change it (what makes light_cull lossless).
 * The taps of all directions are phases of one loop: the scene's distance has one call site.
 */
#include "platform.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"
#include "scene_cull.h"
#ifndef CULL_PACKET
#error "scene_cull.h without CULL_PACKET"
#endif
#include "packet_cull.h"
#include "low_sample.h"

/* ap: x radius (scene units), y start offset per unit t, z strength.
 * dirs: n_dirs tangent-space unit directions (x, y along the tangents, z along the normal). */
__kernel void ao(int width, int height, int lw, int lh, int div, float4 right, float4 up, float4 fwd, float4 jit,
                 float4 ap, int taps, __global const float4 *dirs, int n_dirs, __global const float *depth,
                 __global const uint *normal, __global const obj_id_t *ids, __global const float *obj_bias,
                 __global const uchar *lists, int cells_w, int use_lists, __global const float4 *obox,
                 __global const int *obj_inst, __global uchar *out, SCENE_PARAMS) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    uint mask[CULL_WORDS];
    cull_mask_init(mask, use_lists);
    const LowSample ls = low_sample(lx, ly, width, height, lw, lh, div, right, up, fwd, jit, depth, normal, ids,
                                    obj_bias, mask, lists, use_lists, cells_w);
    const VI active = ls.active, hit = ls.hit;
    const VF t = ls.t, bias = ls.bias;
    const V3 n = ls.n, dir = ls.dir;
    const VF off = VF_(ap.y) * t + bias;
    const V3 start = v3_add(v3_scale(dir, t), v3_scale(n, off));
    /* Orthonormal basis around n without a branch: Duff et al., "Building an Orthonormal Basis, Revisited"
     * (JCGT 2017). */
    const VF sg = vsign(n.z);
    const VF a = -1.0f / (sg + n.z);
    const VF b = n.x * n.y * a;
    const V3 tu = v3(1.0f + sg * n.x * n.x * a, sg * b, -sg * n.x);
    const V3 tv = v3(b, sg + n.y * n.y * a, -n.y);

#if CULL_PACKET
    /* No cell lists (more than 255 objects): the packet's own list, by light_cull.cl's AO test on the sphere
     * around the packet's start points (taps lie within radius of their start and see distances below
     * off + radius; the reach is doubled for distance bounds, as there). */
    PacketList pl;
    float3 pc;
    float prad;
    if (plist_begin(&pl, use_lists, start, hit, &pc, &prad)) {
        float off_max = 0.0f;
        for (int l = 0; l < PW; ++l)
            if (LANEI(hit, l)) off_max = s_max(off_max, LANE(off, l));
        const float reach = prad + 2.0f * (off_max + ap.x);
        for (int o = 0; o < N_OBJECTS && !pl.all; ++o)
            if (box_point_dist(pc, obox[2 * o].xyz, obox[2 * o + 1].xyz) <= reach) plist_add(&pl, o);
    }
#define AO_SCENE(q) scene_dist_subset(q, pl.ids, pl.n, pl.all, obj_inst, SCENE_ARGS)
#else
#define AO_SCENE(q) scene_dist_culled(q, mask, SCENE_ARGS)
#endif

    float wsum = 0.0f, w = 1.0f;
    for (int i = 0; i < taps; ++i) {
        wsum += w;
        w *= 0.75f;
    }
    VF occ = VF_(0.0f);
    const int n_iter = (VANY(hit) ? taps * n_dirs : 0);
    w = 1.0f;
    for (int it = 0; it < n_iter; ++it) {
        const int j = it / taps, i = it - j * taps;
        if (i == 0) w = 1.0f;
        const float4 dj = dirs[j];
        const float h = ap.x * (float)(i + 1) / (float)taps;
        V3 q = v3(start.x + (tu.x * dj.x + tv.x * dj.y + n.x * dj.z) * h,
                  start.y + (tu.y * dj.x + tv.y * dj.y + n.y * dj.z) * h,
                  start.z + (tu.z * dj.x + tv.z * dj.y + n.z * dj.z) * h);
        VF d = AO_SCENE(q);
        const float hc = h * dj.z;
        occ += w * vclamp((off + hc - d) * (1.0f / hc), 0.0f, 1.0f);
        w *= 0.75f;
    }
    VF res = vclamp(1.0f - occ * (ap.z / ((float)n_dirs * wsum)), 0.0f, 1.0f);
    res = select(VF_(1.0f), res, hit);

    for (int l2 = 0; l2 < PW; ++l2) {
        if (LANEI(active, l2)) {
            const int o = LANEI(ly, l2) * lw + LANEI(lx, l2);
            out[o] = (uchar)(LANE(res, l2) * 255.0f + 0.5f);
        }
    }
}
