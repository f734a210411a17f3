/* trace.cl: primary sphere tracing into the G-buffer.
 *
 * Reads:  the scene (generated analytic code, mesh atlas and instances); with start_tile > 0 each ray's start
 *         t from trace_start.cl (one per start_tile x start_tile pixel tile; the rays meet nothing before it)
 * Writes: depth (float, radial t, -1 on miss), normal (uint, octahedral 2x16), id (obj_id_t, ID_NONE on
 *         miss), steps (ushort)
 * Grid:   2-D, one work-item per TILE_W x TILE_H pixel tile (1x1 on GPUs, 4x4 on PoCL: platform.h), padded to
 *         the work-group size; out-of-image lanes are masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, NORMAL_TETRA, NORMAL_FORWARD, RELAX,
 *         TILE_CULL (with TILE_CULL, the distance is the union over the tile's object list: scene_listed.h), N_OBJECTS,
 *         WORLD_FIELD (when every marching lane's world-field sample is at least w_switch, the packet steps by
 *         those samples, lower bounds, and cannot hit; otherwise the scene is evaluated, at the loop's one call site,
 *         and every lane steps by it: world_field.h)
 *
 * The march (march.h): a ray hits when d < eps_hit * t, eps_hit being the hit epsilon times the pixel
 * footprint (the angle one pixel subtends), so the tolerance is a fraction of a pixel at every distance; the
 * hit's t is then refined from the march's samples (refine: trace.refine), and the normal is taken there.
 * Fallback to the best candidate, over-relaxation (RELAX) and world steps: march.h.
 *
 * Object IDs: with mesh fields, each sample's nearest object comes with its distance (the march needs its kind).
 * Without them (features.h ID_AFTER), the loop evaluates distances alone and a packet with a hit evaluates the
 * scene once more after the loop, at the hits' final points: the same ID at refine 0, the nearest object at
 * the refined point otherwise. The scene then has two call sites in this kernel.
 */
#include "platform.h"
#include "primary.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"
#include "scene_listed.h"
#include "world_field.h"

#include "march.h"
#include "normals.h"

/* cam: right, up (pre-scaled by tan(fov/2), times aspect for right), forward.
 * jit: x, y sub-pixel jitter in pixels; z unused; w unused.
 * tp:  x eps_hit, y eps_fallback (both footprint-scaled, per unit t), z t_far, w omega (relaxation).
 * eps_mesh: the hit band at whole mesh fields (footprint-scaled, per unit t; at most eps_hit: march.h).
 * refine: hit refinement (march.h): samples in the low 8 bits (0 off, 1 the march's own secant, n > 1 with
 *         n - 1 more samples), bit 8 pass-by (MARCH_SAMPLES).
 * np_: x normal step per unit t, y minimal normal step (scene units). */
__kernel void trace(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 tp,
                    float eps_mesh, float4 np_, int max_steps, int refine, __global float *depth,
                    __global uint *normal, __global obj_id_t *ids, __global ushort *steps,
                    __global const float *t_start, int start_tile, SCENE_PARAMS TILE_PARAMS WORLD_PARAMS) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    VI active = (lx < width) & (ly < height);

    V3 dir = primary_dir(lx, ly, width, height, right, up, fwd, jit);

    const float eps_hit = tp.x, eps_fb = tp.y, t_far = tp.z;
    /* The start: 0, or the tile's cone-marched free depth (trace_start.cl; a packet lies in one tile, start
     * tiles being multiples of 8). A tile whose cone passed the far plane misses at once. */
    float t0 = 0.0f;
    if (start_tile > 0 && bx < width && by < height)
        t0 = t_start[(by / start_tile) * ((width + start_tile - 1) / start_tile) + bx / start_tile];
    /* Per lane: marching or refining (march.h), normal sample phase-1 (1..N_NORMAL), or done. */
    March m = march_begin(VF_(t0), t0 < t_far ? active : VI_(0), tp.w);
    VI sampling = VI_(0);
    VI phase = VI_(0);
#if WORLD_FIELD
    VF last_d = VF_(MAXFLOAT); /* each lane's distance a step ago (the world-field gate below) */
#endif
    V3 g = v3s(0.0f, 0.0f, 0.0f);
    VF h = VF_(0.0f);
    const int max_iter = max_steps + MARCH_SAMPLES(refine) + N_NORMAL;
#if TILE_CULL
    TILE_LIST_BEGIN(bx, by, width, height)
#endif
    for (int i = 0; i < max_iter; ++i) {
        const VI tracing = m.marching | m.refining;
        if (!VANY(tracing | sampling)) break;
        V3 nd = normal_dir(phase - 1);
        VF hs = select(VF_(0.0f), h, sampling);
        V3 p = v3(dir.x * m.t + nd.x * hs, dir.y * m.t + nd.y * hs, dir.z * m.t + nd.z * hs);
        VI did = VI_(ID_NONE);
        VI lb = VI_(0); /* lanes whose d is only a lower bound (field.h field_dist_lb) */
        VI an = VI_(0); /* lanes whose nearest object is analytic (march.h: pass-by) */
        VI wh = VI_(0); /* lanes whose nearest object is a whole mesh field (march.h: the mesh band) */
        VF d = VF_(MAXFLOAT);
#if WORLD_FIELD
        /* The packet steps on the world field only when every live lane can: once the scene is evaluated for
         * one lane, its exact distance (a larger bound) is the better step for all of them. The field is read
         * only while every live lane was at least the switch distance from the scene a step ago: elsewhere the
         * lanes rarely agree, and 16 grid reads a step cost the PoCL tracer more than the steps they saved
         * (perf/README.md, ladder: the world level's trace 1.8x the undersampled level's). */
        VF wv = VF_(0.0f);
        VI wl = VI_(0);
        if (VALL(!(tracing | sampling) | (last_d >= w_switch))) {
            wv = WORLD_SAMPLE(p);
            wl = m.marching & (wv >= w_switch);
        }
        const int need_exact = VANY((tracing | sampling) & !wl);
        if (need_exact) wl = VI_(0);
        if (need_exact) {
#else
        const VI wl = VI_(0);
#endif
#if ID_AFTER
        /* The distance alone; each hit's ID is taken after the loop. Every lane's nearest object is analytic. */
        an = VI_(MASK_ALL);
#if TILE_CULL
        d = SCENE_DIST_LISTED_NOID(p);
#else
        d = scene_dist_noid(p, SCENE_ARGS);
#endif
#elif TILE_CULL
        d = SCENE_DIST_ID_LISTED(p, &did, &lb, &an, &wh);
#else
        d = scene_dist_id(p, &did, &lb, &an, &wh, SCENE_ARGS);
#endif
#if WORLD_FIELD
        }
        d = select(d, wv, wl);
        last_d = select(last_d, d, tracing);
#endif

        /* Normal samples. */
        g = v3_select(g, v3_add(g, v3_scale(normal_weight(phase - 1), d)), sampling);
        phase = select(phase, phase + 1, sampling);
        sampling &= phase <= N_NORMAL;

        /* The march; final hits start their normal samples on the next iteration. */
        /* A lower bound steps as a world-field step does: never a hit (field.h field_dist_lb). */
        /* Once no lane marches or refines (a packet's last normal samples), march_step is a no-op (every
         * assignment in it is masked by those lanes): skipped, the trace took 0.91x on Intel and 0.93x on
         * PoCL (perf/README.md, "Session 13"). */
        if (VANY(tracing)) {
            const VI newhit = march_step(&m, d, did, an, wl | (lb & m.marching),
                                         march_band(wh, eps_hit, eps_mesh), eps_fb, VF_(t_far), max_steps, refine);
            h = select(h, vmax(m.t * np_.x, VF_(np_.y)), newhit);
            phase = select(phase, VI_(1), newhit);
            sampling |= newhit;
        }
    }

#if ID_AFTER
    /* Each hit's object ID: the nearest object at its final point (features.h ID_AFTER), in one evaluation
     * of the packet (its second call site; packets without a hit skip it). */
    if (VANY(m.hit)) {
        const V3 pf = v3_scale(dir, m.t);
        VI fid = VI_(ID_NONE), flb, fan, fwh;
#if TILE_CULL
        SCENE_DIST_ID_LISTED(pf, &fid, &flb, &fan, &fwh);
#else
        scene_dist_id(pf, &fid, &flb, &fan, &fwh, SCENE_ARGS);
#endif
        m.id = select(VI_(ID_NONE), fid, m.hit);
    }
#endif

    /* A zero gradient (a degenerate spot, or the camera inside a solid) falls back to facing the camera. */
    VF len2 = v3_dot(g, g);
    VI degenerate = !(len2 > 1e-30f);
    V3 n = v3_select(v3_scale(g, 1.0f / vsqrt(vmax(len2, VF_(1e-30f)))), v3_scalef(dir, -1.0f), degenerate);

    for (int l = 0; l < PW; ++l) {
        int px = bx + l % TILE_W, py = by + l / TILE_W;
        if (px < width && py < height) {
            int o = py * width + px;
            int hl = LANEI(m.hit, l) != 0;
            depth[o] = hl ? LANE(m.t, l) : -1.0f;
            normal[o] = hl ? oct_encode((float3)(LANE(n.x, l), LANE(n.y, l), LANE(n.z, l))) : 0u;
            ids[o] = hl ? (obj_id_t)LANEI(m.id, l) : (obj_id_t)ID_NONE;
            int s = LANEI(m.nsteps, l);
            steps[o] = (ushort)(s < 65535 ? s : 65535);
        }
    }
}
