/* trace_box.cl: per-box dispatch, the compute form of rasterized sphere tracing (DESIGN.md section 5).
 *
 * Three kernels, run after the environment pass (trace.cl over the environment objects alone, which writes
 * the G-buffer first):
 *   box_seed     keys from the environment's depth and ID; clears the per-pixel box step counter.
 *   trace_box    one work-item per packet of one work-list item (an object and an 8x8 tile its screen
 *                rectangle covers): each lane intersects its ray with the object's oriented box, skips the
 *                trace when the stored depth is nearer than the box entry (the depth test), traces only that
 *                object's distance between the entry (the camera, when it is inside) and the exit or the stored
 *                depth, and writes a hit as an atomic min of a packed (depth, ID) key.
 *   box_resolve  decodes the keys; where a box object won, writes its depth and ID and its normal (the same
 *                samples as trace.cl, of the winning object's distance alone); adds the box steps.
 *
 * Reads:  the scene (generated analytic code, mesh atlas and instances), boxes (BOUNDS_DTYPE of
 *         hostsched/stages/tile_cull.py, camera-relative, already widened by the hit tolerance), obj_inst
 *         (mesh instance of each object, -1 for analytic), the work list (int2: object, tile), the G-buffer
 * Writes: key (one per pixel), box_steps (uint per pixel), depth, normal, id, steps (resolve)
 * Grid:   box_seed, box_resolve: 2-D, one work-item per TILE_W x TILE_H packet, padded to the work-group
 *         size and masked at the image border. trace_box: 1-D, (8 / TILE_W) * (8 / TILE_H) work-items per
 *         work-list item from item0 (a dispatch per object passes its own range; one launch passes all),
 *         padded; work-items past n_items, and lanes outside the image, do nothing.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, NORMAL_TETRA, NORMAL_FORWARD, RELAX,
 *         N_OBJECTS, WORLD_FIELD, BOX_KEY64 (set by hostsched/stages/trace_box.py for this program only: the device's
 *         atomics).
 *
 * Hybrid (WORLD_FIELD builds, accel.level = hybrid): a packet whose marching lanes all sample the world field
 * at or above its switch distance steps on it (a lower bound of every object's distance, so of this one's)
 * instead of evaluating the object: one grid read per lane for a step through empty space inside the box.
 * Such a step is never a hit, never a fallback candidate and never relaxed (nor undone). The field is read
 * only in boxes large enough to hold such a step, and only while the packet was in open space a step ago.
 *
 * Keys (box_key.h): 64-bit depth bits << 32 | ID with 64-bit atomics, else 32 bits with the depth truncated
 * to 2^-(24 - ID_BITS) relative (then box_resolve reports the truncated depth). Ties go to the lowest ID, as in
 * the fullscreen union; only finite t >= 0 is ever packed.
 */
#include "platform.h"
#include "primary.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"
#include "world_field.h"

#include "box_key.h"
#include "march.h"

/* A true mask lane (platform.h: all bits set in packets, 1 in the scalar form). */
#define MASK_TRUE (PW == 1 ? 1 : -1)

/* Bounds as in tile_cull.cl: sphere; box centre; unit axes with the half extent in .w. */
typedef struct {
    float4 sphere;
    float4 center;
    float4 axis[3];
} Bounds;

/* One object's distance: the generated switch (analytic) or its instance's field (mesh). Call it from one
 * place per kernel: each call site inlines every analytic object. */
inline VF box_obj_dist(V3 p, int oid, VI *lb, __global const int *obj_inst, SCENE_PARAMS) {
    p = SCENE_AT(p); /* camera space -> scene space (scene_eval.h) */
    VF d = VF_(MAXFLOAT);
    *lb = VI_(0);
#if HAS_ANALYTIC
    d = scene_analytic_obj(p, oid, obj_xf);
#endif
#if HAS_MESH
    const int ii = obj_inst[oid];
    if (ii >= 0) d = instance_dist_lb(p, inst + ii, atlas, fdesc, VF_(INFINITY), lb); /* field.h field_dist_lb */
#endif
    return d;
}

__kernel void box_seed(int width, int height, __global const float *depth, __global const obj_id_t *ids,
                       __global key_t *key, __global uint *box_steps) {
    const int bx = (int)get_global_id(0) * TILE_W, by = (int)get_global_id(1) * TILE_H;
    for (int l = 0; l < PW; ++l) {
        const int px = bx + l % TILE_W, py = by + l / TILE_W;
        if (px < width && py < height) {
            const int o = py * width + px;
            const float t = depth[o];
            /* A miss (-1) or anything that is not a finite t >= 0 seeds "no hit". */
            key[o] = key_valid(t) ? key_pack(t, (uint)ids[o]) : KEY_FAR;
            box_steps[o] = 0u;
        }
    }
}

/* tp: x eps_hit, y eps_fallback (per unit t), z t_far, w omega; eps_mesh, refine: as trace.cl. */
__kernel void trace_box(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 tp,
                        float eps_mesh, int max_steps, int refine, __global const Bounds *boxes,
                        __global const int2 *items, int item0, int n_items, __global const int *obj_inst,
                        __global key_t *key, __global uint *box_steps, SCENE_PARAMS WORLD_PARAMS) {
    const int per_item = (8 / TILE_W) * (8 / TILE_H);
    const int gid = (int)get_global_id(0);
    const int item = item0 + gid / per_item;
    const int sub = gid % per_item;
    const int ok = gid / per_item < n_items;
    const int2 it = ok ? items[item] : (int2)(0, 0);
    const int oid = it.x;
    const int tiles_w = (width + 7) / 8;
    const int bx = (it.y % tiles_w) * 8 + (sub % (8 / TILE_W)) * TILE_W;
    const int by = (it.y / tiles_w) * 8 + (sub / (8 / TILE_W)) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    VI active = VI_(ok) != 0;
    active &= (lx < width) & (ly < height);
    V3 dir = primary_dir(lx, ly, width, height, right, up, fwd, jit);

    /* The ray against the oriented box (slabs in the box's frame; the camera is the origin). */
    const Bounds b = boxes[oid];
    VF t0 = VF_(0.0f), t1 = VF_(MAXFLOAT);
    for (int k = 0; k < 3; ++k) {
        const float4 a = b.axis[k];
        const float oc = -(b.center.x * a.x + b.center.y * a.y + b.center.z * a.z);
        VF dk = v3_dotf(dir, a.x, a.y, a.z);
        /* A ray parallel to a slab: a tiny positive slope keeps (h - oc) / dk an infinity of the right sign
         * (never 0 / 0, which a camera on a face would give). */
        dk = select(dk, VF_(1e-30f), vabs(dk) < 1e-30f);
        VF inv = 1.0f / dk;
        VF ta = (-a.w - oc) * inv, tb = (a.w - oc) * inv;
        t0 = vmax(t0, vmin(ta, tb));
        t1 = vmin(t1, vmax(ta, tb));
    }
    /* The depth test: read the stored key once, atomically (it only ever decreases, so a stale value costs
     * work, never correctness); the trace stops where it could no longer win. */
    VF stored = VF_(MAXFLOAT);
    for (int l = 0; l < PW; ++l) {
        const int px = bx + l % TILE_W, py = by + l / TILE_W;
        if (LANEI(active, l) && px < width && py < height) {
            const key_t k = KEY_READ(key + py * width + px);
            if (k != KEY_FAR) LANE(stored, l) = key_depth(k);
        }
    }
    const float eps_hit = tp.x, eps_fb = tp.y;
    t1 = vmin(vmin(t1, VF_(tp.z)), stored);
    const VI marching = active & (t0 <= t1);
    March m = march_begin(select(VF_(0.0f), t0, marching), marching, tp.w);
    /* The box's one object: analytic, or a mesh field (march.h: pass-by), whole or not (the mesh band). */
#if HAS_MESH
    const int ii = obj_inst[oid];
    const VI an = VI_(ii < 0 ? MASK_ALL : 0);
    const VF band = VF_(ii >= 0 && inst[ii].whole ? eps_mesh : eps_hit);
#else
    const VI an = VI_(MASK_ALL);
    const VF band = VF_(eps_hit);
#endif
#if WORLD_FIELD
    /* Speed heuristics (15dd42d: hybrid's boxes from 1.3x to 1.0x perbox's time on the family scenes): the
     * field is read only in a box whose bounding sphere exceeds twice the switch distance (smaller boxes can
     * hold a world step, from a radius of half the switch on, but their samples are rarely above it), and, as
     * in trace.cl, only while every marching lane was at least the switch distance from the object a step
     * ago: 16 grid reads a step cost more than the evaluations they save near the surface. Which steps are
     * world steps changes the march, so the hit moves within the hit band (the G-buffer keeps its agreement
     * with the fullscreen trace: tests/stages/test_trace_box.py), not bit for bit. Refinement samples are
     * always exact. */
    const int box_world = b.sphere.w > 2.0f * w_switch;
    VF last_d = VF_(MAXFLOAT);
#endif
    for (int i = 0; i < max_steps + MARCH_SAMPLES(refine); ++i) {
        const VI live = m.marching | m.refining;
        if (!VANY(live)) break;
        V3 p = v3_scale(dir, m.t);
#if WORLD_FIELD
        int on_world = 0;
        VF wv = VF_(0.0f);
        if (box_world && VALL(!live | (last_d >= w_switch))) {
            wv = WORLD_SAMPLE(p);
            on_world = VALL(!m.marching | (wv >= w_switch)) && !VANY(m.refining);
        }
        VI lb = VI_(0);
        const VI wl = m.marching & (VI_(on_world) != 0);
        VF d = on_world ? wv : box_obj_dist(p, oid, &lb, obj_inst, SCENE_ARGS);
        last_d = select(last_d, d, live);
#else
        VI lb;
        const VI wl = VI_(0);
        VF d = box_obj_dist(p, oid, &lb, obj_inst, SCENE_ARGS);
#endif
        /* A lower bound steps as a world-field step does: never a hit (field.h field_dist_lb). */
        march_step(&m, d, VI_(oid), an, wl | (lb & m.marching), band, eps_fb, t1, max_steps, refine);
    }

    for (int l = 0; l < PW; ++l) {
        const int px = bx + l % TILE_W, py = by + l / TILE_W;
        if (LANEI(active, l) && px < width && py < height) {
            const int o = py * width + px;
            const float tl = LANE(m.t, l);
            if (LANEI(m.hit, l)) key_write(key + o, tl, (uint)oid);
            if (LANEI(m.nsteps, l)) atomic_add(box_steps + o, (uint)LANEI(m.nsteps, l));
        }
    }
}

#if NORMAL_FORWARD
#define N_NORMAL 4
inline V3 normal_dir(int k) { return v3s(k == 1 ? 1.0f : 0.0f, k == 2 ? 1.0f : 0.0f, k == 3 ? 1.0f : 0.0f); }
inline V3 normal_weight(int k) {
    const float c = k == 0 ? -1.0f : 0.0f;
    return v3s(k == 1 ? 1.0f : c, k == 2 ? 1.0f : c, k == 3 ? 1.0f : c);
}
#elif NORMAL_TETRA
#define N_NORMAL 4
inline V3 normal_dir(int k) {
    return v3s((k == 0 || k == 3) ? 1.0f : -1.0f, k >= 2 ? 1.0f : -1.0f, (k == 1 || k == 3) ? 1.0f : -1.0f);
}
#else
#define N_NORMAL 6
inline V3 normal_dir(int k) {
    const float s = (k & 1) == 0 ? 1.0f : -1.0f;
    const int axis = k >> 1;
    return v3s(axis == 0 ? s : 0.0f, axis == 1 ? s : 0.0f, axis == 2 ? s : 0.0f);
}
#endif
#if !NORMAL_FORWARD
#define normal_weight(k) normal_dir(k)
#endif

/* np_: x normal step per unit t, y minimal normal step (scene units), as trace.cl. */
__kernel void box_resolve(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 np_,
                          __global const key_t *key, __global const uint *box_steps,
                          __global const int *obj_inst, __global float *depth, __global uint *normal,
                          __global obj_id_t *ids, __global ushort *steps, SCENE_PARAMS) {
    const int bx = (int)get_global_id(0) * TILE_W, by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    const VI inside = (lx < width) & (ly < height);
    V3 dir = primary_dir(lx, ly, width, height, right, up, fwd, jit);
    /* Lanes whose winner is a box object (not the environment's hit, which the G-buffer already holds). */
    VI todo = VI_(0);
    VI wid = VI_(0);
    VF t = VF_(0.0f);
    for (int l = 0; l < PW; ++l) {
        const int px = bx + l % TILE_W, py = by + l / TILE_W;
        if (LANEI(inside, l) && px < width && py < height) {
            const int o = py * width + px;
            const key_t k = key[o];
            if (k != KEY_FAR && (obj_id_t)key_id(k) != ids[o]) {
                LANEI(todo, l) = MASK_TRUE;
                LANEI(wid, l) = (int)key_id(k);
                LANE(t, l) = key_depth(k);
            }
        }
    }
    const VF h = vmax(t * np_.x, VF_(np_.y));
    V3 g = v3s(0.0f, 0.0f, 0.0f);
    /* Each distinct winner in the packet in turn (usually one or two): the object switch needs one ID. */
    VI pending = todo;
    while (VANY(pending)) {
        int oid = 0;
        for (int l = PW - 1; l >= 0; --l)
            if (LANEI(pending, l)) oid = LANEI(wid, l);
        const VI mine = pending & (wid == oid);
        for (int k = 0; k < N_NORMAL; ++k) {
            const V3 nd = normal_dir(k);
            const V3 p = v3_add(v3_scale(dir, t), v3_scale(nd, h));
            VI lb_unused;
            const VF d = box_obj_dist(p, oid, &lb_unused, obj_inst, SCENE_ARGS);
            g = v3_select(g, v3_add(g, v3_scale(normal_weight(k), d)), mine);
        }
        pending &= !mine;
    }
    VF len2 = v3_dot(g, g);
    VI degenerate = !(len2 > 1e-30f);
    V3 n = v3_select(v3_scale(g, 1.0f / vsqrt(vmax(len2, VF_(1e-30f)))), v3_scalef(dir, -1.0f), degenerate);
    for (int l = 0; l < PW; ++l) {
        const int px = bx + l % TILE_W, py = by + l / TILE_W;
        if (px < width && py < height) {
            const int o = py * width + px;
            if (LANEI(todo, l)) {
                depth[o] = LANE(t, l);
                ids[o] = (obj_id_t)LANEI(wid, l);
                normal[o] = oct_encode((float3)(LANE(n.x, l), LANE(n.y, l), LANE(n.z, l)));
            }
            const uint s = (uint)steps[o] + box_steps[o];
            steps[o] = (ushort)(s < 65535u ? s : 65535u);
        }
    }
}
