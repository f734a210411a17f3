/* thickness.cl: SSS thickness at the hit, marching into the object along the view ray.
 *
 * Reads:  depth, id (G-buffer), per-object SSS flag (1 where the object's material has sss), per-object start
 *         bias, per-object camera-relative bounds (obox: lo, hi) and instance records (obj_inst), the scene
 * Writes: uchar thickness, 255 * min(thickness / max_thickness, 1), full resolution; 0 where the ray
 *         missed or the material has no sss (those pixels never march)
 * Grid:   2-D, one work-item per TILE_W x TILE_H pixel tile (platform.h), padded; out-of-image lanes masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, N_OBJECTS
 *
 * Inside a solid the scene distance is negative and its magnitude is the distance to the nearest surface, so
 * stepping by -d along the ray never leaves the solid; the march starts off = offset * t + bias past the hit
 * (the hit lies up to a fraction of a footprint outside) and stops at the exit, where d > -eps (eps = a tenth
 * of the start offset), or at max_thickness. Each step is at least eps, so grazing exits end in time.
 *
 * Object list (use_list): every sample of a lane lies on its ray between t + off and t + max_thickness, so
 * the packet's samples lie in the box bounding those segments. An object whose bounds miss that box is
 * positive at every sample (outside its bounds an object's distance is at least the distance to them, and
 * mesh fields are at least the box distance plus their margin), so leaving it out of the union changes no
 * decision: where the listed union is below -eps it is the full union's minimum, the same float (a min is
 * exact in any order, and instance_dist_below never lowers a union); elsewhere both exit. The march therefore
 * walks the packet's list, once per packet, instead of all N_OBJECTS objects at every step. A list longer
 * than PACKET_LIST (or use_list 0) walks every object, which gives scene_dist's value too.
 */
#include "platform.h"
#include "primary.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"
#include "packet_cull.h"

/* tp: x max thickness (scene units), y start offset per unit t. */
__kernel void thickness(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 tp,
                        int max_steps, __global const float *depth, __global const obj_id_t *ids,
                        __global const uchar *obj_sss, __global const float *obj_bias,
                        __global const float4 *obox, __global const int *obj_inst, int use_list,
                        __global uchar *out, SCENE_PARAMS) {
    const int bx = (int)get_global_id(0) * TILE_W;
    const int by = (int)get_global_id(1) * TILE_H;
    const VI lx = VI_(bx) + (LANE_IDS % TILE_W);
    const VI ly = VI_(by) + (LANE_IDS / TILE_W);
    VI active = (lx < width) & (ly < height);

    VF t = VF_(-1.0f), bias = VF_(0.0f);
    VI want = VI_(0);
    for (int l = 0; l < PW; ++l) {
        if (!LANEI(active, l)) continue;
        const int o = LANEI(ly, l) * width + LANEI(lx, l);
        const float tl = depth[o];
        LANE(t, l) = tl;
        if (tl >= 0.0f) {
            const int id = (int)ids[o];
            LANEI(want, l) = obj_sss[id] ? -1 : 0;
            LANE(bias, l) = obj_bias[id];
        }
    }
#if PW == 1
    want = want != 0;
#endif
    V3 dir = primary_dir(lx, ly, width, height, right, up, fwd, jit);

    const float th_max = tp.x;
    const VF off = VF_(tp.y) * t + bias;
    const VF eps = 0.1f * off;
    VI run = active & want;
    VF s = off;

    /* The packet's list: the objects whose bounds meet the box around every marching lane's segment. */
    PacketList pl;
    plist_every(&pl);
    if (use_list && VANY(run)) {
        float3 lo = (float3)(MAXFLOAT), hi = (float3)(-MAXFLOAT);
        float reach = 0.0f;
        for (int l = 0; l < PW; ++l) {
            if (!LANEI(run, l)) continue;
            const float3 dl = (float3)(LANE(dir.x, l), LANE(dir.y, l), LANE(dir.z, l));
            const float3 a = dl * (LANE(t, l) + LANE(off, l)), b = dl * (LANE(t, l) + th_max);
            lo = (float3)(s_min(lo.x, s_min(a.x, b.x)), s_min(lo.y, s_min(a.y, b.y)), s_min(lo.z, s_min(a.z, b.z)));
            hi = (float3)(s_max(hi.x, s_max(a.x, b.x)), s_max(hi.y, s_max(a.y, b.y)), s_max(hi.z, s_max(a.z, b.z)));
            reach = s_max(reach, LANE(t, l) + th_max);
        }
        /* Float noise of the samples' positions and of the bounds' rounding to float32. */
        const float m = 1e-5f * reach + 1e-6f;
        lo -= m;
        hi += m;
        plist_empty(&pl);
        for (int k = 0; k < N_OBJECTS && !pl.all; ++k) {
            const float4 bl = obox[2 * k], bh = obox[2 * k + 1];
            if (!(bl.x > hi.x || bl.y > hi.y || bl.z > hi.z || bh.x < lo.x || bh.y < lo.y || bh.z < lo.z))
                plist_add(&pl, k);
        }
    }

    for (int i = 0; i < max_steps; ++i) {
        if (!VANY(run)) break;
        V3 q = v3_scale(dir, t + s);
        VF d = scene_dist_subset(q, pl.ids, pl.n, pl.all, obj_inst, SCENE_ARGS);
        VI exited = d > -eps;
        run &= !exited;
        s = select(s, s + vmax(-d, eps), run);
        run &= s < th_max;
    }
    VF th = select(VF_(0.0f), vclamp(s * (1.0f / th_max), 0.0f, 1.0f), active & want);

    for (int l2 = 0; l2 < PW; ++l2) {
        if (LANEI(active, l2)) {
            const int o = LANEI(ly, l2) * width + LANEI(lx, l2);
            out[o] = (uchar)(LANE(th, l2) * 255.0f + 0.5f);
        }
    }
}
