/* mesh_objects.h: mesh objects, each an instance of a baked field in the atlas (field.h).
 *
 * Instance (matched by hostsched/instances.py INSTANCE_DTYPE):
 *   r0, r1, r2  rows of local_from_world (scene space, scene_eval.h; rotation and 1/scale), translation in .w
 *   scale       world distance = field distance * scale
 *   field       index of the field descriptor
 *   id          object ID
 *   whole       1 where every part of the field's mesh crosses zero in it (clsdf.bake.Field.whole): hits in
 *               the mesh band (march.h), 0 where the bake lost thin parts, whose dips need the wide one
 * The parameters exist in every build (dummies when HAS_MESH is 0) so kernel signatures never change.
 *
 * Needs: HAS_MESH, FIELD_HALF.
 */
#ifndef CLSDF_MESH_OBJECTS_H
#define CLSDF_MESH_OBJECTS_H

#if HAS_MESH
#include "field.h"

typedef struct {
    float4 r0, r1, r2;
    float scale;
    int field;
    int id;
    int whole;
} Instance;

#define MESH_PARAMS __global const FIELD_T *atlas, __global const FieldDesc *fdesc, \
                    __global const Instance *inst, int n_inst
#define MESH_ARGS atlas, fdesc, inst, n_inst

inline V3 instance_local(V3 p, __global const Instance *in) {
    float4 a = in->r0, b = in->r1, c = in->r2;
    return v3(p.x * a.x + p.y * a.y + p.z * a.z + a.w, p.x * b.x + p.y * b.y + p.z * b.z + b.w,
              p.x * c.x + p.y * c.y + p.z * c.z + c.w);
}

inline VF instance_dist(V3 p, __global const Instance *in, __global const FIELD_T *atlas,
                        __global const FieldDesc *fdesc) {
    return field_dist(atlas, fdesc, in->field, instance_local(p, in)) * in->scale;
}

/* instance_dist for a union whose running minimum is ``bound`` (field.h field_dist_below): the same union,
 * without sampling the instances that cannot lower it. */
inline VF instance_dist_below(V3 p, __global const Instance *in, __global const FIELD_T *atlas,
                              __global const FieldDesc *fdesc, VF bound) {
    return field_dist_below(atlas, fdesc, in->field, instance_local(p, in), in->scale, bound);
}

/* instance_dist_below, and *lb: the lanes where it is only a lower bound (field.h field_dist_lb). */
inline VF instance_dist_lb(V3 p, __global const Instance *in, __global const FIELD_T *atlas,
                           __global const FieldDesc *fdesc, VF bound, VI *lb) {
    return field_dist_lb(atlas, fdesc, in->field, instance_local(p, in), in->scale, bound, lb);
}

inline VF mesh_union(V3 p, MESH_PARAMS) {
    VF d = VF_(MAXFLOAT);
    for (int i = 0; i < n_inst; ++i) d = vmin(d, instance_dist_below(p, inst + i, atlas, fdesc, d));
    return d;
}

/* Tags carried with an object ID through a union's selects (a bit above every ID, uniform per object: one
 * scalar OR per object, where a mask of its own would be one more vector select per object). */
#define TAG_WHOLE 0x40000000 /* the object is a whole mesh field (Instance.whole) */
#define TAG_MESH 0x20000000  /* the object is a mesh field */
#define TAGS (TAG_WHOLE | TAG_MESH)
inline int instance_tag(__global const Instance *in) { return TAG_MESH | (in->whole ? TAG_WHOLE : 0); }

/* ``bound``: the running minimum of the union this joins (the analytic objects'), for field_dist_below.
 * ``*lb``: the lanes whose minimum is only a lower bound of its instance's distance (field.h field_dist_lb);
 * ``*wh``: the lanes whose minimum is a whole field's (Instance.whole). */
inline VF mesh_union_id(V3 p, VI *id, VI *lb, VI *wh, VF bound, MESH_PARAMS) {
    VF d = VF_(MAXFLOAT);
    VI best = VI_(ID_NONE);
    VI only = VI_(0);
    for (int i = 0; i < n_inst; ++i) {
        VI bi;
        VF di = instance_dist_lb(p, inst + i, atlas, fdesc, vmin(d, bound), &bi);
        VI closer = di < d;
        d = select(d, di, closer);
        best = select(best, VI_(inst[i].id | instance_tag(inst + i)), closer);
        only = select(only, bi, closer);
    }
    *id = best & ~TAGS;
    *lb = only;
    *wh = (best & TAG_WHOLE) != 0;
    return d;
}
#else
#define MESH_PARAMS __global const float *atlas_unused, __global const float *fdesc_unused, \
                    __global const float *inst_unused, int n_inst_unused
#define MESH_ARGS atlas_unused, fdesc_unused, inst_unused, n_inst_unused
#endif
#endif
