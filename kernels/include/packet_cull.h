/* packet_cull.h: the geometry of conservative object culling, and per-packet object lists.
 *
 * light_cull.cl lists objects per 4x4 pixel cell for shadow and AO, with 8-bit IDs, so scenes of more than
 * 255 objects get no cell lists. The effect kernels of such scenes (CULL_PACKET, set by the generated
 * scene_cull.h) build a list per packet instead, from the same tests on the packet's own start points, and
 * evaluate the scene over it (scene_eval.h scene_dist_subset); thickness.cl always does. A list that
 * would exceed PACKET_LIST objects (a build key: clsdf/render.py _packet_list) falls back to every object
 * (``all``), which gives scene_dist's value.
 *
 * Needs: scalar_math.h; for the lists N_OBJECTS, PACKET_LIST, PW and platform.h included first.
 */
#ifndef CLSDF_PACKET_CULL_H
#define CLSDF_PACKET_CULL_H

#include "scalar_math.h"

/* Squared distance from point p to the box [lo, hi] (0 inside): light_cull.cl compares it with a squared
 * reach, so its one- and eight-object forms round alike. */
inline float box_point_dist2(float3 p, float3 lo, float3 hi) {
    const float3 a = lo - p, b = p - hi;
    const float3 q = (float3)(s_max(s_max(a.x, b.x), 0.0f), s_max(s_max(a.y, b.y), 0.0f), s_max(s_max(a.z, b.z), 0.0f));
    return s_dot(q, q);
}

/* Distance from point p to the box [lo, hi] (0 inside). */
inline float box_point_dist(float3 p, float3 lo, float3 hi) { return s_sqrt(box_point_dist2(p, lo, hi)); }

/* A segment a -> b made ready for slab tests against many boxes (light_cull.cl tests every object against
 * one segment): each axis's reciprocal extent is taken once, not once per box, the same float. An axis whose
 * extent is below 1e-20 has none (t*): the segment lies in that axis's slab or misses the box. */
typedef struct {
    float3 a, inv;
    int tx, ty, tz;
} Segment;

inline Segment segment_of(float3 a, float3 b) {
    const float3 d = b - a;
    Segment s;
    s.a = a;
    s.tx = s_abs(d.x) < 1e-20f;
    s.ty = s_abs(d.y) < 1e-20f;
    s.tz = s_abs(d.z) < 1e-20f;
    s.inv = (float3)(s.tx ? 0.0f : 1.0f / d.x, s.ty ? 0.0f : 1.0f / d.y, s.tz ? 0.0f : 1.0f / d.z);
    return s;
}

/* Whether the segment s meets the box [lo - r, hi + r] (slab test). */
inline int segment_meets(const Segment *s, float3 lo, float3 hi, float r) {
    float t0 = 0.0f, t1 = 1.0f;
    const float av[3] = {s->a.x, s->a.y, s->a.z}, iv[3] = {s->inv.x, s->inv.y, s->inv.z};
    const int tv[3] = {s->tx, s->ty, s->tz};
    const float lv[3] = {lo.x - r, lo.y - r, lo.z - r}, hv[3] = {hi.x + r, hi.y + r, hi.z + r};
    for (int k = 0; k < 3; ++k) {
        if (tv[k]) {
            if (av[k] < lv[k] || av[k] > hv[k]) return 0;
        } else {
            const float u0 = (lv[k] - av[k]) * iv[k], u1 = (hv[k] - av[k]) * iv[k];
            t0 = s_max(t0, s_min(u0, u1));
            t1 = s_min(t1, s_max(u0, u1));
        }
    }
    return t0 <= t1;
}

/* Whether the segment a -> b meets the box [lo - r, hi + r]. */
inline int segment_meets_box(float3 a, float3 b, float3 lo, float3 hi, float r) {
    const Segment s = segment_of(a, b);
    return segment_meets(&s, lo, hi, r);
}

#if defined(N_OBJECTS) && defined(CLSDF_PLATFORM_H) /* the lists are for packet kernels (platform.h) */
/* ids: ascending object indices (n of them), or all: every object (n = N_OBJECTS). ushort: at most 65535
 * objects (clsdf/render.py), half the private memory of int. */
typedef struct {
    ushort ids[PACKET_LIST];
    int n;
    int all;
} PacketList;

inline void plist_every(PacketList *L) {
    L->n = N_OBJECTS;
    L->all = 1;
}

inline void plist_empty(PacketList *L) {
    L->n = 0;
    L->all = 0;
}

/* Append object k (ascending calls); past PACKET_LIST the list becomes every object. */
inline void plist_add(PacketList *L, int k) {
    if (L->all) return;
    if (L->n == PACKET_LIST) {
        plist_every(L);
    } else {
        L->ids[L->n++] = (ushort)k;
    }
}

/* The enclosing sphere of the marked lanes' points (centre: the middle of their bounding box; radius rounded
 * up for the rounding of points rebuilt in other arithmetic). Returns 0 when no lane is marked. */
inline int packet_sphere(V3 p, VI on, float3 *centre, float *rad) {
    float3 lo = (float3)(MAXFLOAT), hi = (float3)(-MAXFLOAT);
    int any = 0;
    for (int l = 0; l < PW; ++l) {
        if (!LANEI(on, l)) continue;
        any = 1;
        lo = (float3)(s_min(lo.x, LANE(p.x, l)), s_min(lo.y, LANE(p.y, l)), s_min(lo.z, LANE(p.z, l)));
        hi = (float3)(s_max(hi.x, LANE(p.x, l)), s_max(hi.y, LANE(p.y, l)), s_max(hi.z, LANE(p.z, l)));
    }
    if (!any) return 0;
    const float3 c = 0.5f * (lo + hi);
    float r = 0.0f, mag = 0.0f;
    for (int l = 0; l < PW; ++l) {
        if (!LANEI(on, l)) continue;
        const float3 d = (float3)(LANE(p.x, l), LANE(p.y, l), LANE(p.z, l)) - c;
        r = s_max(r, s_sqrt(s_dot(d, d)));
        mag = s_max(mag, s_max(s_abs(LANE(p.x, l)), s_max(s_abs(LANE(p.y, l)), s_abs(LANE(p.z, l)))));
    }
    *centre = c;
    *rad = r + 1e-5f * mag + 1e-6f;
    return 1;
}

/* Starts the list of the marked lanes' points: every object when ``use`` is 0 or no lane is marked (returns
 * 0); otherwise an empty list and the points' enclosing sphere (returns 1), for the caller's plist_add loop. */
inline int plist_begin(PacketList *L, int use, V3 p, VI on, float3 *centre, float *rad) {
    plist_every(L);
    if (!use || !packet_sphere(p, on, centre, rad)) return 0;
    plist_empty(L);
    return 1;
}
#endif
#endif
