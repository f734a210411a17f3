/* world_update.cl: recompute one box of world-field cells (hostsched/world.py queues the boxes).
 *
 * Reads:  the scene (generated analytic code, mesh atlas and instances), obox (per object: AABB and bounding
 *         sphere, anchor-relative), obj_inst (instance record of each mesh object, -1 for analytic ones)
 * Writes: wdist (half, conservative distance per cell), wid (uchar: the one object within the band of the
 *         cell, WORLD_ID_NONE when none is, WORLD_ID_AMBIGUOUS when several are or its index is above 253)
 * Grid:   1-D, PW consecutive cells of the box (x fastest) per work-item, padded to the work-group size;
 *         out-of-box lanes are masked (world_update); world_invalidate: one cell per work-item, padded.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, N_OBJECTS
 *
 * A cell's value, for centre c and half diagonal hd, is min over objects of
 *     band                                        if the AABB is at least band + hd from c,
 *     min(band, max(d(c) - L hd, |c - s| - r - hd))      otherwise,
 * minus a float-noise offset, stored rounded toward -inf. d(c) is the object's distance (a bound, never above
 * the true one; fields: field.h), |c - s| - r the bounding-sphere distance (the object lies inside that
 * sphere, so it is a bound too, and it keeps an object smaller than a cell from being lost), and subtracting
 * L hd makes the value a bound at every point of the cell: L = 1 for analytic objects (1-Lipschitz), sqrt(3)
 * for mesh fields (trilinear interpolation of 1-Lipschitz nodes). The clamp to band is what makes
 * incremental updates exact: a cell farther than band from an object's bounds gets exactly band from it,
 * whatever the object's pose, so only cells within band of the old or the new bounds can change.
 * Every object is evaluated at one call site (the generated switch, or the instance loop body).
 */
#include "platform.h"
#include "features.h"
#include "scene_eval.h"

#define WORLD_ID_NONE 254
#define WORLD_ID_AMBIGUOUS 255

/* Works in scene space (scene_eval.h), not camera space: the grid and obox are anchor-relative and the cells'
 * values do not depend on where the camera is; scene_eye is unused here.
 * grid: xyz anchor-relative corner of cell (0,0,0), w cell size. dims: nx, ny, nz. r0: box start, rn: box
 * size (cells). band, offset: scene units. obox: 3 float4 per object (lo.xyz + sphere radius in w, hi.xyz,
 * sphere centre.xyz). */
__kernel void world_update(float4 grid, int4 dims, int4 r0, int4 rn, float band, float offset,
                           __global const float4 *obox, __global const int *obj_inst, __global half *wdist,
                           __global uchar *wid, SCENE_PARAMS) {
    const int total = rn.x * rn.y * rn.z;
    const VI lin = VI_((int)get_global_id(0) * PW) + LANE_IDS;
    const VI active = lin < total;
    const VI li = select(VI_(0), lin, active);
    const VI ix = VI_(r0.x) + li % rn.x;
    const VI iy = VI_(r0.y) + (li / rn.x) % rn.y;
    const VI iz = VI_(r0.z) + li / (rn.x * rn.y);
    const float cell = grid.w;
    const V3 c = v3(VF_(grid.x) + (VI_TO_VF(ix) + 0.5f) * cell, VF_(grid.y) + (VI_TO_VF(iy) + 0.5f) * cell,
                    VF_(grid.z) + (VI_TO_VF(iz) + 0.5f) * cell);
    const float hd = 0.8660254f * cell * 1.0001f; /* half diagonal, rounded up */

    VF w = VF_(band);
    VI near_n = VI_(0);
    VI near_id = VI_(WORLD_ID_NONE);
    for (int k = 0; k < N_OBJECTS; ++k) {
        const float4 lo = obox[3 * k], hi = obox[3 * k + 1], sc = obox[3 * k + 2];
        V3 q = v3(vclamp(c.x, lo.x, hi.x), vclamp(c.y, lo.y, hi.y), vclamp(c.z, lo.z, hi.z));
        VI far = !(v3_len(v3_sub(c, q)) < band + hd);
        if (VALL(far | !active)) continue;
        VF d = VF_(MAXFLOAT);
#if HAS_ANALYTIC
        d = scene_analytic_obj(c, k, obj_xf) - hd;
#endif
#if HAS_MESH
        /* Trilinear interpolation of 1-Lipschitz nodes is sqrt(3)-Lipschitz (each partial at most 1). */
        const int ii = obj_inst[k];
        if (ii >= 0) d = instance_dist(c, inst + ii, atlas, fdesc) - 1.7320509f * hd;
#endif
        VF s = v3_len(v3_addf(c, -sc.x, -sc.y, -sc.z)) - lo.w - hd;
        VF ck = vmin(VF_(band), vmax(d, s));
        ck = select(ck, VF_(band), far);
        w = vmin(w, ck);
        VI is_near = !far & (ck < band);
        near_n += select(VI_(0), VI_(1), is_near);
        near_id = select(near_id, VI_(k < WORLD_ID_NONE ? k : WORLD_ID_AMBIGUOUS), is_near);
    }
    near_id = select(near_id, VI_(WORLD_ID_AMBIGUOUS), near_n > 1);
    w = w - offset;

    for (int l = 0; l < PW; ++l) {
        if (LANEI(active, l)) {
            size_t o = ((size_t)LANEI(iz, l) * (size_t)dims.y + (size_t)LANEI(iy, l)) * (size_t)dims.x +
                       (size_t)LANEI(ix, l);
            vstore_half_rtn(LANE(w, l), o, wdist);
            wid[o] = (uchar)LANEI(near_id, l);
        }
    }
}

/* A queued box until it is recomputed: distance 0 (below any switch distance: the tracer evaluates the scene
 * there) and an ambiguous ID. */
__kernel void world_invalidate(int4 dims, int4 r0, int4 rn, __global half *wdist, __global uchar *wid) {
    const int i = (int)get_global_id(0);
    if (i < rn.x * rn.y * rn.z) {
        const int x = r0.x + i % rn.x, y = r0.y + (i / rn.x) % rn.y, z = r0.z + i / (rn.x * rn.y);
        const size_t o = ((size_t)z * (size_t)dims.y + (size_t)y) * (size_t)dims.x + (size_t)x;
        vstore_half(0.0f, o, wdist);
        wid[o] = (uchar)WORLD_ID_AMBIGUOUS;
    }
}
