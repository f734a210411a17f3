/* thickness.cl: SSS thickness at the hit, marching into the object along the view ray.
 *
 * Reads:  depth, id (G-buffer), per-object SSS flag (1 where the object's material has sss), per-object start
 *         bias, the scene
 * Writes: uchar thickness, 255 * min(thickness / max_thickness, 1), full resolution; 0 where the ray
 *         missed or the material has no sss (those pixels never march)
 * Grid:   2-D, one work-item per TILE_W x TILE_H pixel tile (platform.h), padded; out-of-image lanes masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS
 *
 * Inside a solid the scene distance is negative and its magnitude is the distance to the nearest surface, so
 * stepping by -d along the ray never leaves the solid; the march starts off = offset * t + bias past the hit
 * (the hit lies up to a fraction of a footprint outside) and stops at the exit, where d > -eps (eps = a tenth
 * of the start offset), or at max_thickness. Each step is at least eps, so grazing exits end in time.
 */
#include "platform.h"
#include "features.h"
#include "gbuffer.h"
#include "scene_eval.h"

/* tp: x max thickness (scene units), y start offset per unit t. */
__kernel void thickness(int width, int height, float4 right, float4 up, float4 fwd, float4 jit, float4 tp,
                        int max_steps, __global const float *depth, __global const obj_id_t *ids,
                        __global const uchar *obj_sss, __global const float *obj_bias, __global uchar *out,
                        SCENE_PARAMS) {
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
    VF sx = (VI_TO_VF(lx) + 0.5f + jit.x) * (2.0f / (float)width) - 1.0f;
    VF sy = 1.0f - (VI_TO_VF(ly) + 0.5f + jit.y) * (2.0f / (float)height);
    V3 dir = v3_norm(v3(fwd.x + sx * right.x + sy * up.x, fwd.y + sx * right.y + sy * up.y,
                        fwd.z + sx * right.z + sy * up.z));

    const float th_max = tp.x;
    const VF off = VF_(tp.y) * t + bias;
    const VF eps = 0.1f * off;
    VI run = active & want;
    VF s = off;
    for (int i = 0; i < max_steps; ++i) {
        if (!VANY(run)) break;
        V3 q = v3_scale(dir, t + s);
        VF d = scene_dist(q, SCENE_ARGS);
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
