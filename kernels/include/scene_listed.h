/* scene_listed.h: the scene's distance over one tile's object list (tile_cull.cl), for tracing with TILE_CULL.
 *
 * TILE_PARAMS are the extra kernel parameters of a culled build (nothing without TILE_CULL, so the kernel is
 * unchanged): the tile counts and entries, the list stride tile_max, obj_inst (the instance record of each
 * mesh object, -1 for analytic objects), and the entry count n_entries. An entry is an
 * object, or one part of an object whose shape is a plain union and which the lists bound part by part
 * (tile_cull.split; clsdf/codegen.py GeneratedScene.entries: an object's parts are consecutive entries).
 * TILE_LIST_BEGIN declares the list of the 8x8 tile holding pixel (bx, by): every packet (at most 4x4,
 * aligned) lies inside one tile, so the list is uniform across lanes. An overflowed tile (count TILE_OVERFLOW)
 * walks all n_entries entries instead.
 *
 * The list is walked in ascending entry order, which is ascending object order, with a strict "closer" test,
 * so the distance equals the unculled union's over the same objects and parts (min is exact, in any order),
 * and ties pick the lowest object index as scene_analytic_id does. Each entry is evaluated at one place (the
 * generated switch in scene_analytic_part, whose default is scene_analytic_obj's switch), keeping one call
 * site per object and part; an instanced object goes through obj_xf's object map to its group's function,
 * one call site per group.
 *
 * Needs: TILE_CULL, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, N_OBJECTS.
 */
#ifndef CLSDF_SCENE_LISTED_H
#define CLSDF_SCENE_LISTED_H

#include "scene_eval.h"

#ifndef TILE_CULL
#error "build key TILE_CULL missing"
#endif

#if TILE_CULL
#define TILE_OVERFLOW 0xFFFF
#define TILE_PARAMS , __global const ushort *tile_count, __global const obj_id_t *tile_ids, int tile_max, \
                      __global const int *obj_inst, int n_entries

/* Declares tl_ids, tl_n, tl_all for the tile holding pixel (bx, by); padding work-items get an empty list. */
#define TILE_LIST_BEGIN(bx, by, width, height)                                                              \
    const int tl_ok = (bx) < (width) && (by) < (height);                                                    \
    const int tl_tile = tl_ok ? ((by) / 8) * (((width) + 7) / 8) + (bx) / 8 : 0;                          \
    const int tl_count = tl_ok ? (int)tile_count[tl_tile] : 0;                                              \
    const int tl_all = tl_count == TILE_OVERFLOW;                                                           \
    const int tl_n = tl_all ? n_entries : tl_count;                                                         \
    __global const obj_id_t *tl_ids = tile_ids + (size_t)tl_tile * (size_t)tile_max;

/* *lb, *an, *wh: as scene_dist_id's.
 * Keep the walk in this form: a loop from 0 to n whose entry is `all ? k : list[k]`, with no test or skip in
 * its body. A skip that is never taken, a loop from a variable start or positions walked as bits each made
 * Intel's trace 1.6x slower, and PoCL pays for any select or private array added to it (perf/README.md,
 * "Session 15": the narrowed tail). */
inline VF scene_dist_id_listed(V3 p, VI *id, VI *lb, VI *an, VI *wh, __global const obj_id_t *list, int n,
                               int all, __global const int *obj_inst, SCENE_PARAMS) {
    p = SCENE_AT(p); /* camera space -> scene space (scene_eval.h) */
    VF d = VF_(MAXFLOAT);
    VI best = VI_(ID_NONE);
    VI only = VI_(0);
    for (int k = 0; k < n; ++k) {
        const int e = all ? k : (int)list[k];
        const int oid = entry_object(e); /* generated (clsdf/codegen.py): no table read */
        VF di = VF_(MAXFLOAT);
#if HAS_ANALYTIC
        di = scene_analytic_part(p, e, oid, obj_xf);
#endif
        VI bi = VI_(0);
        int tag = oid; /* the ID and its kind (mesh_objects.h TAGS) */
#if HAS_MESH
        const int ii = obj_inst[oid];
        if (ii >= 0) {
            di = instance_dist_lb(p, inst + ii, atlas, fdesc, d, &bi);
            tag |= instance_tag(inst + ii);
        }
#endif
        VI closer = di < d;
        d = select(d, di, closer);
        best = select(best, VI_(tag), closer);
        only = select(only, bi, closer);
    }
#if HAS_MESH
    *id = best & ~TAGS;
    *an = (best & TAG_MESH) == 0;
    *wh = (best & TAG_WHOLE) != 0;
#else
    *id = best;
    *an = VI_(MASK_ALL);
    *wh = VI_(0);
#endif
    *lb = only;
    return d;
}

#define SCENE_DIST_ID_LISTED(p, id, lb, an, wh) \
    scene_dist_id_listed(p, id, lb, an, wh, tl_ids, tl_n, tl_all, obj_inst, SCENE_ARGS)

#if ID_AFTER
/* The distance alone over the list, for the march of scenes without mesh fields (features.h ID_AFTER): the
 * same walk with a min per entry, and the same distance, bit for bit. */
inline VF scene_dist_listed_noid(V3 p, __global const obj_id_t *list, int n, int all, SCENE_PARAMS) {
    p = SCENE_AT(p);
    VF d = VF_(MAXFLOAT);
    for (int k = 0; k < n; ++k) {
        const int e = all ? k : (int)list[k];
#if HAS_ANALYTIC
        d = vmin(scene_analytic_part(p, e, entry_object(e), obj_xf), d);
#endif
    }
    return d;
}
#define SCENE_DIST_LISTED_NOID(p) scene_dist_listed_noid(p, tl_ids, tl_n, tl_all, SCENE_ARGS)
#endif
#else
#define TILE_PARAMS
#endif
#endif
