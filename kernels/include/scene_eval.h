/* scene_eval.h: the scene's distance, the union over all objects, for every tracing stage.
 *
 * SCENE_PARAMS / SCENE_ARGS are the kernel parameters that the distance needs (mesh fields and their
 * instances, the moving analytic objects' transform table obj_xf, the camera's offset scene_eye); they are
 * present in every build so kernel signatures do not depend on the scene.
 * Analytic objects come from the generated scene.h (clsdf/codegen.py). obj_xf also holds the instance table:
 * objects of equal shapes are one function looped over their records there (codegen.transform_table), so a
 * scene's code follows its distinct shapes and an instanced object moves by a table write.
 *
 * Two spaces: the tracing stages work in camera space (rays leave the origin); the generated literals and
 * the mesh instances are in scene space, relative to the renderer's anchor (a recent camera position, in
 * float64 on the host). scene_eye, the camera's position in scene space, turns one into the other at every
 * entry to the scene (SCENE_AT), so a camera move is a new kernel argument, not new code. The host keeps
 * |scene_eye| below the larger of the scene's extent and the camera's distance to it (trace.reanchor,
 * Renderer.reanchor_limit), which bounds the rounding of that addition by the rounding the points carry.
 *
 * Needs: HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS.
 */
#ifndef CLSDF_SCENE_EVAL_H
#define CLSDF_SCENE_EVAL_H

#include "features.h"
#include "sdf.h"
#include "scene.h"
#include "mesh_objects.h"

#define SCENE_PARAMS MESH_PARAMS, __global const float4 *obj_xf, float4 scene_eye
#define SCENE_ARGS MESH_ARGS, obj_xf, scene_eye

/* Camera space -> scene space. */
#define SCENE_AT(p) v3_addf((p), scene_eye.x, scene_eye.y, scene_eye.z)

/* p in camera space. *lb: the lanes where the distance is only a lower bound (a brick field's clamp:
 * field.h field_dist_lb), which the primary tracers step by but never take as a hit; *an: the lanes whose
 * nearest object is analytic (march.h: pass-by); *wh: those whose nearest object is a whole mesh field
 * (mesh_objects.h Instance.whole; march.h: the mesh band). */
inline VF scene_dist_id(V3 p, VI *id, VI *lb, VI *an, VI *wh, SCENE_PARAMS) {
    p = SCENE_AT(p);
    VF d = VF_(MAXFLOAT);
    VI best = VI_(ID_NONE);
    VI only = VI_(0);
    *an = VI_(MASK_ALL);
    *wh = VI_(0);
#if HAS_ANALYTIC
    d = scene_analytic_id(p, &best, obj_xf);
#endif
#if HAS_MESH
    VI mid, mlb, mwh;
    VF dm = mesh_union_id(p, &mid, &mlb, &mwh, d, MESH_ARGS);
    VI closer = dm < d;
    d = select(d, dm, closer);
    best = select(best, mid, closer);
    only = closer & mlb;
    *an = !closer;
    *wh = closer & mwh;
#endif
    *id = best;
    *lb = only;
    return d;
}

/* The union over a subset of the objects: ``list`` holds ``n`` ascending object indices, or with ``all`` set
 * every index below ``n``; ``obj_inst`` is each object's mesh instance record (-1 for analytic objects). Over
 * every object it is scene_dist's value (a min is exact in any order; instance_dist_below never lowers it).
 * A kernel calls it from one place, like scene_dist. */
inline VF scene_dist_subset(V3 p, const ushort *list, int n, int all, __global const int *obj_inst, SCENE_PARAMS) {
    p = SCENE_AT(p);
    VF d = VF_(MAXFLOAT);
    for (int k = 0; k < n; ++k) {
        const int oid = all ? k : list[k];
        VF di = VF_(MAXFLOAT);
#if HAS_ANALYTIC
        di = scene_analytic_obj(p, oid, obj_xf);
#endif
#if HAS_MESH
        const int ii = obj_inst[oid];
        if (ii >= 0) di = instance_dist_below(p, inst + ii, atlas, fdesc, d);
#endif
        d = select(d, di, di < d);
    }
    return d;
}

/* The distance alone, for the march of scenes without mesh fields (features.h ID_AFTER): a min per object
 * (codegen's scene_analytic_dist), where scene_dist_id keeps the nearest one's ID. The same distance, bit for
 * bit. A kernel that calls both inlines the scene twice. */
#if ID_AFTER
inline VF scene_dist_noid(V3 p, SCENE_PARAMS) {
#if HAS_ANALYTIC
    return scene_analytic_dist(SCENE_AT(p), obj_xf);
#else
    return VF_(MAXFLOAT);
#endif
}
#endif

/* Distance only: the ID selects are dead code and the compiler drops them. Call either function from one
 * place per kernel: each call site inlines the whole scene. */
inline VF scene_dist(V3 p, SCENE_PARAMS) {
    VI unused, unused_lb, unused_an, unused_wh;
    return scene_dist_id(p, &unused, &unused_lb, &unused_an, &unused_wh, SCENE_ARGS);
}
#endif
