/* normals.h: the normal estimator's sample directions, shared by every kernel that computes G-buffer normals
 * (trace.cl, naive.cl), so their normals agree bit for bit (trace_box.cl's resolve pass uses a scalar twin,
 * one direction per loop iteration).
 *
 * Needs: NORMAL_TETRA, NORMAL_FORWARD, PW.
 */
#ifndef CLSDF_NORMALS_H
#define CLSDF_NORMALS_H

/* Normal samples follow the march in the same loop, so the scene's distance has exactly one call site in
 * each kernel that uses them: the generated scene code is inlined once (compile time grows with every call site, see
 * pocl-packets.md), and in a packet, lanes that hit early compute their normal while others still march.
 * Sample k of N_NORMAL is at p + h * normal_dir(k) and adds normal_weight(k) * d to the gradient: the two are
 * the same direction, but for forward differences, whose first sample is the point itself with weight
 * (-1, -1, -1) (its distance subtracted from each of the other three). */
#if NORMAL_FORWARD
#define N_NORMAL 4
/* Forward differences: the point itself, then +x, +y, +z. First order in h like the tetrahedron's (the
 * Hessian's diagonal enters where the tetrahedron's off-diagonal does), its samples at h from the point
 * where the tetrahedron's lie at h sqrt 3; the room's normal p99 18.6 deg against the tetrahedron's 33.5 and
 * central differences' 15.4 (perf/README.md, "Forward-difference normals"). */
inline V3 normal_dir(VI k) {
    return v3(select(VF_(0.0f), VF_(1.0f), k == 1), select(VF_(0.0f), VF_(1.0f), k == 2),
              select(VF_(0.0f), VF_(1.0f), k == 3));
}
inline V3 normal_weight(VI k) {
    const VF c = select(VF_(0.0f), VF_(-1.0f), k == 0);
    return v3(select(c, VF_(1.0f), k == 1), select(c, VF_(1.0f), k == 2), select(c, VF_(1.0f), k == 3));
}
#elif NORMAL_TETRA
#define N_NORMAL 4
inline V3 normal_dir(VI k) {
    /* Tetrahedron vertices (+,-,-), (-,-,+), (-,+,-), (+,+,+). */
    VF sx = select(VF_(-1.0f), VF_(1.0f), (k == 0) | (k == 3));
    VF sy = select(VF_(-1.0f), VF_(1.0f), k >= 2);
    VF sz = select(VF_(-1.0f), VF_(1.0f), (k == 1) | (k == 3));
    return v3(sx, sy, sz);
}
#else
#define N_NORMAL 6
inline V3 normal_dir(VI k) {
    /* Central differences: +x, -x, +y, -y, +z, -z. */
    VF sgn = select(VF_(-1.0f), VF_(1.0f), (k & 1) == 0);
    VI axis = k >> 1;
    return v3(select(VF_(0.0f), sgn, axis == 0), select(VF_(0.0f), sgn, axis == 1),
              select(VF_(0.0f), sgn, axis == 2));
}
#endif
#if !NORMAL_FORWARD
#define normal_weight(k) normal_dir(k)
#endif
#endif
