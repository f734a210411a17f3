/* naive.cl: the whole frame per pixel in one kernel, the talk's "single shader": the baseline of the ladder.
 *
 * Reads:  the scene (generated analytic code, mesh atlas and instances: every object, no culling, no world
 *         field), per-object material index, SSS flag and start bias, materials, point lights, sky, AO tap
 *         directions
 * Writes: depth, normal, id, steps (as trace.cl) and colour (float4, linear, exposure applied; as shade.cl)
 * Grid:   2-D, one work-item per TILE_W x TILE_H pixel tile (platform.h), padded to the work-group size;
 *         out-of-image lanes are masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, NORMAL_TETRA, NORMAL_FORWARD, RELAX,
 *         HAS_SHADOW, HAS_AO, HAS_SSS
 *
 * Every effect runs at full resolution with no undersampling and float factors (no 8-bit packing). The math is
 * that of the deferred stages, written again here because they keep it inside their kernels (no shared
 * header yet): the march of trace.cl (march.h, with its normal samples), the SSS thickness of thickness.cl,
 * the AO taps of ao.cl, the soft shadow of shadow.cl toward each light, the shading of shade.cl. The normal that the
 * effects and shading use goes through the G-buffer's octahedral packing, as in the deferred path, so the two
 * paths differ only by undersampling, 8-bit factors and culling lists.
 *
 * Single call site: the phases (trace, thickness, AO, one shadow per light) are steps of one loop with a
 * packet-uniform phase, and the scene's distance is evaluated at one place.
 */
#include "platform.h"
#include "primary.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"

#define NAIVE_MAX_LIGHTS 8

#include "march.h"
#include "normals.h"

#include "shading.h"
#include "penumbra.h"

#define PH_TRACE 0
#define PH_SSS 1
#define PH_AO 2
#define PH_SHADOW 3
#define PH_DONE 4
/* With ID_AFTER (features.h), one evaluation at the hits' final points between the trace and the effects: their
 * object IDs, as trace.cl takes them after its loop. */
#define PH_ID 5

/* tp, eps_mesh, np_, refine: as trace.cl. shp: x least angular radius of a light, y start offset per unit t,
 * z step clamp per unit distance to the light (shadow.cl, penumbra.h; each light's radius is
 * lights[i].pos_radius.w). ap: x radius, y start offset per unit t, z strength (ao.cl). thp: x max thickness,
 * y start offset per unit t (thickness.cl). sp: x ambient, y attenuation, z exposure (shade.cl). */
__kernel void naive(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 tp,
                    float eps_mesh, float4 np_, int max_steps, int refine, float4 shp, int shadow_steps,
                    float4 ap, int taps, __global const float4 *dirs, int n_dirs, float4 thp, int sss_steps,
                    float4 sp, float4 zen, float4 hor, float4 gnd, __global const ushort *obj_material,
                    __global const Material *materials, __global const Light *lights, int n_lights,
                    __global const uchar *obj_sss, __global const float *obj_bias, __global float *depth,
                    __global uint *normal, __global obj_id_t *ids, __global ushort *steps,
                    __global float4 *color, SCENE_PARAMS) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    VI active = (lx < width) & (ly < height);

    V3 dir = primary_dir(lx, ly, width, height, right, up, fwd, jit);

    /* Trace state (trace.cl, march.h), and its result once it is done. */
    const float eps_hit = tp.x, eps_fb = tp.y, t_far = tp.z;
    March m = march_begin(VF_(0.0f), active, tp.w);
    VI sampling = VI_(0), phase_n = VI_(0);
    VF h = VF_(0.0f);
    V3 g = v3s(0.0f, 0.0f, 0.0f);
    VF t = VF_(0.0f);
    VI hit = VI_(0), id = VI_(ID_NONE), nsteps = VI_(0);
    const int max_iter = max_steps + MARCH_SAMPLES(refine) + N_NORMAL;
    int trace_i = 0;

    /* Surface, after the trace. */
    V3 n = v3s(0.0f, 0.0f, 1.0f);
    VF bias = VF_(0.0f);
    /* Effects. */
    VI run = VI_(0);
    VF s = VF_(0.0f), res = VF_(1.0f), dist = VF_(0.0f), clamp_h = VF_(0.0f), eps_in = VF_(0.0f);
    VF inv_a = VF_(1.0f), min_step = VF_(0.0f);
    V3 start = v3s(0.0f, 0.0f, 0.0f), l = v3s(0.0f, 0.0f, 0.0f), tu = v3s(0.0f, 0.0f, 0.0f);
    V3 tv = v3s(0.0f, 0.0f, 0.0f);
    VF thick = VF_(0.0f), occ = VF_(0.0f), ao_f = VF_(1.0f), off = VF_(0.0f);
    VF vis[NAIVE_MAX_LIGHTS];
    VI want = VI_(0);
    float wsum = 0.0f, w = 1.0f;
    int it = 0, light = 0;
    const int n_ao = taps * n_dirs;
    int phase = PH_TRACE;
    int id_taken = !ID_AFTER;

    for (;;) {
        /* Advance past phases that are finished (or compiled out). */
        const int trace_over =
            phase == PH_TRACE && (!VANY(m.marching | m.refining | sampling) || trace_i >= max_iter);
        if (trace_over && !id_taken && VANY(m.hit)) phase = PH_ID;
        if ((trace_over && phase == PH_TRACE) || (phase == PH_ID && id_taken)) {
            t = m.t;
            hit = m.hit;
            id = m.id;
            nsteps = m.nsteps;
            VF len2 = v3_dot(g, g);
            VI degenerate = !(len2 > 1e-30f);
            n = v3_select(v3_scale(g, 1.0f / vsqrt(vmax(len2, VF_(1e-30f)))), v3_scalef(dir, -1.0f), degenerate);
            for (int q = 0; q < PW; ++q) {
                if (!LANEI(hit, q)) continue;
                /* What the deferred stages read back: the packed normal, the object's bias and SSS flag. */
                const float3 nq = oct_decode(oct_encode((float3)(LANE(n.x, q), LANE(n.y, q), LANE(n.z, q))));
                LANE(n.x, q) = nq.x;
                LANE(n.y, q) = nq.y;
                LANE(n.z, q) = nq.z;
                const int oid = LANEI(id, q);
                LANE(bias, q) = obj_bias[oid];
                LANEI(want, q) = obj_sss[oid] ? -1 : 0;
            }
#if PW == 1
            want = want != 0;
#endif
            hit &= active;
            phase = PH_SSS;
            it = 0;
#if HAS_SSS
            off = VF_(thp.y) * t + bias;
            eps_in = 0.1f * off;
            s = off;
            run = hit & want;
#else
            run = VI_(0);
#endif
        }
        if (phase == PH_SSS && (!VANY(run) || it >= sss_steps)) {
#if HAS_SSS
            thick = select(VF_(0.0f), vclamp(s * (1.0f / thp.x), 0.0f, 1.0f) * thp.x, hit & want);
#endif
            phase = PH_AO;
            it = 0;
#if HAS_AO
            off = VF_(ap.y) * t + bias;
            start = v3_add(v3_scale(dir, t), v3_scale(n, off));
            const VF sg = vsign(n.z);
            const VF a = -1.0f / (sg + n.z);
            const VF b = n.x * n.y * a;
            tu = v3(1.0f + sg * n.x * n.x * a, sg * b, -sg * n.x);
            tv = v3(b, sg + n.y * n.y * a, -n.y);
            wsum = 0.0f;
            w = 1.0f;
            for (int i = 0; i < taps; ++i) {
                wsum += w;
                w *= 0.75f;
            }
            occ = VF_(0.0f);
            if (!VANY(hit)) it = n_ao;
#else
            it = n_ao;
#endif
        }
        if (phase == PH_AO && it >= n_ao) {
#if HAS_AO
            ao_f = select(VF_(1.0f), vclamp(1.0f - occ * (ap.z / ((float)n_dirs * wsum)), 0.0f, 1.0f), hit);
#endif
            phase = PH_SHADOW;
            light = -1;
            run = VI_(0);
            it = 0;
        }
        while (phase == PH_SHADOW && (!VANY(run) || it >= shadow_steps)) {
            if (light >= 0) vis[light] = select(VF_(1.0f), penumbra_cover_v(res), hit);
            ++light;
            if (light >= n_lights || light >= NAIVE_MAX_LIGHTS) {
                phase = PH_DONE;
                break;
            }
            vis[light] = VF_(1.0f);
#if HAS_SHADOW
            res = VF_(1.0f);
            if (lights[light].color_shadow.w < 0.0f) continue; /* this light casts no shadow */
            const float4 lp = lights[light].pos_radius;
            off = VF_(shp.y) * t + bias;
            start = v3_add(v3_scale(dir, t), v3_scale(n, off));
            const V3 tl = v3(VF_(lp.x) - start.x, VF_(lp.y) - start.y, VF_(lp.z) - start.z);
            dist = v3_len(tl);
            l = v3_scale(tl, 1.0f / vmax(dist, VF_(1e-30f)));
            clamp_h = VF_(shp.z) * dist;
            const VF ang = vmax(vmin(VF_(lp.w) / vmax(dist, VF_(1e-30f)), VF_(1.0f)), VF_(shp.x));
            inv_a = 1.0f / ang;
            min_step = PENUMBRA_MIN_STEP * ang;
            res = VF_(1.0f);
            s = VF_(0.0f);
            run = hit;
            it = 0;
#endif
        }
        if (phase == PH_DONE) break;

        /* The point to evaluate in this phase. */
        V3 nd = normal_dir(phase_n - 1);
        V3 p;
        if (phase == PH_TRACE) {
            VF hs = select(VF_(0.0f), h, sampling);
            p = v3(dir.x * m.t + nd.x * hs, dir.y * m.t + nd.y * hs, dir.z * m.t + nd.z * hs);
        } else if (phase == PH_ID) {
            p = v3_scale(dir, m.t);
        } else if (phase == PH_SSS) {
            p = v3_scale(dir, t + s);
        } else if (phase == PH_AO) {
            const int j = it / taps, i = it - j * taps;
            const float4 dj = dirs[j];
            const float hh = ap.x * (float)(i + 1) / (float)taps;
            p = v3(start.x + (tu.x * dj.x + tv.x * dj.y + n.x * dj.z) * hh,
                   start.y + (tu.y * dj.x + tv.y * dj.y + n.y * dj.z) * hh,
                   start.z + (tu.z * dj.x + tv.z * dj.y + n.z * dj.z) * hh);
        } else {
            p = v3_add(start, v3_scale(l, s));
        }
        VI did = VI_(ID_NONE);
        VI lb = VI_(0); /* lanes whose d is only a lower bound (field.h field_dist_lb) */
        VI an = VI_(0); /* lanes whose nearest object is analytic (march.h: pass-by) */
        VI wh = VI_(0); /* lanes whose nearest object is a whole mesh field (march.h: the mesh band) */
        VF d = scene_dist_id(p, &did, &lb, &an, &wh, SCENE_ARGS);

        if (phase == PH_TRACE) {
            ++trace_i;
            g = v3_select(g, v3_add(g, v3_scale(normal_weight(phase_n - 1), d)), sampling);
            phase_n = select(phase_n, phase_n + 1, sampling);
            sampling &= phase_n <= N_NORMAL;
            /* As in trace.cl: once no lane marches or refines, the step is a no-op. */
            if (VANY(m.marching | m.refining)) {
                const VI newhit = march_step(&m, d, did, an, lb & m.marching, march_band(wh, eps_hit, eps_mesh),
                                             eps_fb, VF_(t_far), max_steps, refine);
                h = select(h, vmax(m.t * np_.x, VF_(np_.y)), newhit);
                phase_n = select(phase_n, VI_(1), newhit);
                sampling |= newhit;
            }
        } else if (phase == PH_ID) {
            m.id = select(VI_(ID_NONE), did, m.hit);
            id_taken = 1;
        } else if (phase == PH_SSS) {
            VI exited = d > -eps_in;
            run &= !exited;
            s = select(s, s + vmax(-d, eps_in), run);
            run &= s < thp.x;
            ++it;
        } else if (phase == PH_AO) {
            const int j = it / taps, i = it - j * taps;
            if (i == 0) w = 1.0f;
            const float hc = ap.x * (float)(i + 1) / (float)taps * dirs[j].z;
            occ += w * vclamp((off + hc - d) * (1.0f / hc), 0.0f, 1.0f);
            w *= 0.75f;
            ++it;
        } else {
            penumbra_step(vmin(d, clamp_h), clamp_h, inv_a, min_step, dist, &res, &s, &run);
            ++it;
        }
    }

    /* Shading, per lane (shade.cl). */
    const float ambient = sp.x, atten = sp.y, exposure = sp.z;
    for (int q = 0; q < PW; ++q) {
        const int px = bx + q % TILE_W, py = by + q / TILE_W;
        if (px >= width || py >= height) continue;
        const int o = py * width + px;
        const int hl = LANEI(hit, q) != 0;
        const float tq = LANE(t, q);
        const float3 v = (float3)(LANE(dir.x, q), LANE(dir.y, q), LANE(dir.z, q));
        const float3 nq = (float3)(LANE(n.x, q), LANE(n.y, q), LANE(n.z, q));
        depth[o] = hl ? tq : -1.0f;
        normal[o] = hl ? oct_encode(nq) : 0u;
        ids[o] = hl ? (obj_id_t)LANEI(id, q) : (obj_id_t)ID_NONE;
        const int st = LANEI(nsteps, q);
        steps[o] = (ushort)(st < 65535 ? st : 65535);
        /* One store for hits and sky alike, alpha converted from the hit flag, as in shade.cl: Intel's
         * CPU compiler gave sky pixels the other branch's alpha. */
        float3 c = sky_color(v, zen, hor, gnd);
        if (hl) {
            const float3 pp = v * tq;
            __global const Material *m = materials + obj_material[LANEI(id, q)];
            const float3 albedo = m->albedo_ks.xyz;
            c = albedo * sky_color(nq, zen, hor, gnd) * ambient * LANE(ao_f, q);
            float th = 0.0f;
#if HAS_SSS
            th = LANE(thick, q);
#endif
            for (int i = 0; i < n_lights; ++i) {
                const float vs = i < NAIVE_MAX_LIGHTS ? LANE(vis[i], q) : 1.0f;
                c += light_contribution(lights + i, m, albedo, pp, nq, v, atten, vs, th);
            }
        }
        color[o] = (float4)(c * exposure, (float)hl);
    }
}
