/* shadow.cl: soft shadow toward one point light, at 1/divisor of the resolution.
 *
 * Reads:  depth, normal, id (G-buffer, full resolution), per-object start bias, the light's cull lists
 *         (light_cull.cl, when use_lists), or in CULL_PACKET builds (more than 255 objects) per-object
 *         bounds and instance records for a per-packet list (packet_cull.h, when use_lists), the scene
 * Writes: one uchar plane of the shadow factor (255 lit, 0 in umbra; 255 where the ray missed) at
 *         (lh, lw) = ceil((height, width) / divisor)
 * Grid:   2-D, one work-item per TILE_W x TILE_H tile of low-resolution pixels (platform.h), padded to the
 *         work-group size; out-of-image lanes are masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, N_OBJECTS, CULL_CELL, LIST_STRIDE,
 *         WORLD_FIELD
 *
 * Low-resolution pixel (x, y) stands for the full-resolution pixel (x * div + div / 2, y * div + div / 2)
 * (clamped to the image), whose G-buffer it reads; upsample.cl uses the same correspondence.
 *
 * The march and the factor are penumbra.h's: a sphere light of radius light.w whose angular radius seen from
 * the start, at least sp.x (a light of radius 0: a hard shadow), sets the penumbra; x = h / (a s) per sample,
 * the least x through the disc's visible fraction.
 *
 * Start offset (no acne): the ray starts at p + n * (offset * t + bias[id]): a few pixel footprints at the
 * hit's distance, plus a per-object bias (scene units) that is the hook for mesh fields (their cell size;
 * 0 for analytic objects).
 *
 * Every step is clamped to margin * |light - start|: this makes light culling lossless (an object farther than
 * that from the path never changes any sample), and clamped samples count as lit (penumbra.h): for a light of
 * angular radius a up to the margin they are (x = margin * distance / (a s) >= margin / a); beyond it, a
 * blocker farther than the clamp from the ray does not dim the light. The least step (penumbra.h) never
 * exceeds the clamp (0.25 a s <= margin * distance for a <= 1 and margin 0.25).
 *
 * World field (WORLD_FIELD builds, world_field.h): where its sample, a lower bound of the distance to every
 * object, already reaches the clamp, the clamped distance is the clamp whatever the scene's exact distance,
 * so a packet whose running lanes all see that skips evaluating the scene: the factors are unchanged bit for
 * bit, and open air toward the light costs one grid read per lane and step.
 */
#include "platform.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"
#include "scene_cull.h"
#ifndef CULL_PACKET
#error "scene_cull.h without CULL_PACKET"
#endif
#include "world_field.h"
#include "packet_cull.h"
#include "low_sample.h"
#include "penumbra.h"

/* sp: x least angular radius of a light (radians), y start offset per unit t, z step clamp per unit distance
 * to the light. light: camera-relative position, w radius (scene units). */
__kernel void shadow(int width, int height, int lw, int lh, int div, float4 right, float4 up, float4 fwd,
                     float4 jit, float4 sp, int max_steps, float4 light, int plane,
                     __global const float *depth, __global const uint *normal, __global const obj_id_t *ids,
                     __global const float *obj_bias, __global const uchar *lists, int cells_w, int cells_h, int use_lists,
                     __global const float4 *obox, __global const int *obj_inst, __global uchar *out,
                     SCENE_PARAMS WORLD_PARAMS) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    uint mask[CULL_WORDS];
    cull_mask_init(mask, use_lists);
    lists += (size_t)plane * (size_t)cells_w * (size_t)cells_h * LIST_STRIDE; /* this light's lists */
    const LowSample ls = low_sample(lx, ly, width, height, lw, lh, div, right, up, fwd, jit, depth, normal, ids,
                                    obj_bias, mask, lists, use_lists, cells_w);
    const VI active = ls.active, hit = ls.hit;
    const VF t = ls.t, bias = ls.bias;
    const V3 n = ls.n, dir = ls.dir;
    const VF off = VF_(sp.y) * t + bias;
    const V3 start = v3_add(v3_scale(dir, t), v3_scale(n, off));
    const V3 tl = v3(VF_(light.x) - start.x, VF_(light.y) - start.y, VF_(light.z) - start.z);
    const VF dist = v3_len(tl);
    const V3 l = v3_scale(tl, 1.0f / vmax(dist, VF_(1e-30f)));
    const VF clamp_h = VF_(sp.z) * dist;
    const VF ang = vmax(vmin(VF_(light.w) / vmax(dist, VF_(1e-30f)), VF_(1.0f)), VF_(sp.x));
    const VF inv_a = 1.0f / ang, min_step = PENUMBRA_MIN_STEP * ang;

#if CULL_PACKET
    /* No cell lists (more than 255 objects): the packet's own list, by light_cull.cl's shadow test on the
     * sphere around the packet's start points (every path point lies within its radius of the axis from the
     * sphere's centre to the light, and steps are clamped to sp.z times the distance to the light). */
    PacketList pl;
    float3 pc;
    float prad;
    if (plist_begin(&pl, use_lists, start, hit, &pc, &prad)) {
        const float3 L = light.xyz, lc = L - pc;
        const float r = prad + sp.z * (s_sqrt(s_dot(lc, lc)) + prad);
        for (int o = 0; o < N_OBJECTS && !pl.all; ++o)
            if (segment_meets_box(pc, L, obox[2 * o].xyz, obox[2 * o + 1].xyz, r)) plist_add(&pl, o);
    }
#define SHADOW_SCENE(q) scene_dist_subset(q, pl.ids, pl.n, pl.all, obj_inst, SCENE_ARGS)
#else
#define SHADOW_SCENE(q) scene_dist_culled(q, mask, SCENE_ARGS)
#endif

    VI run = hit;
    VF res = VF_(1.0f), s = VF_(0.0f);
#if WORLD_FIELD
    /* The field is read only while every running lane took a full (clamped) step a step ago: the start
     * points lie on surfaces, and near them 16 grid reads a step cost more than the evaluations they save. */
    VI open = VI_(0);
#endif
    for (int i = 0; i < max_steps; ++i) {
        if (!VANY(run)) break;
        V3 q = v3_add(start, v3_scale(l, s));
#if WORLD_FIELD
        VF h = clamp_h;
        if (!VALL(!run | open) || VANY(run & !(WORLD_SAMPLE(q) >= clamp_h))) h = vmin(SHADOW_SCENE(q), clamp_h);
        open = h >= clamp_h;
#else
        VF h = vmin(SHADOW_SCENE(q), clamp_h);
#endif
        penumbra_step(h, clamp_h, inv_a, min_step, dist, &res, &s, &run);
    }
    res = select(VF_(1.0f), penumbra_cover_v(res), hit);

    const size_t base = (size_t)plane * (size_t)lw * (size_t)lh;
    for (int l2 = 0; l2 < PW; ++l2) {
        if (LANEI(active, l2)) {
            const int o = LANEI(ly, l2) * lw + LANEI(lx, l2);
            out[base + o] = (uchar)(LANE(res, l2) * 255.0f + 0.5f);
        }
    }
}
