/* bake.cl: exact unsigned distance and generalized winding number of a triangle mesh, at grid nodes or at
 * arbitrary points (clsdf/bake.py builds the tree and turns the two into a signed distance).
 *
 * Reads:  tris   (n_leaves * leaf, 3) float4: vertices a, b, c of each triangle slot (.w unused), leaf by
 *                leaf, coordinates relative to the mesh's bounding-box centre (float32 keeps its precision
 *                there); a leaf's real triangles come first, the rest of its slots are unused padding;
 *         boxes  (n_nodes, 2) float4: AABB lo, hi of each tree node (empty nodes: lo = +inf, hi = -inf),
 *                lo.w = number of real triangles below the node;
 *         dips   (n_nodes, 2) float4: (centre c, radius r), (area vector N = sum of a_t n_t, triangle count);
 *         points (n, 4) float (bake_points only).
 *         The tree is complete: node k has children 2k+1 and 2k+2, the 2^levels leaves are the nodes from
 *         2^levels - 1 on, and leaf j owns slots [j*leaf, (j+1)*leaf).
 * Writes: dist   unsigned distance to the nearest triangle (exact up to float32 rounding);
 *         wind   generalized winding number (Barnes-Hut: exact solid angles near, dipoles far).
 * Grid:   bake_grid: one work-item per block of PW nodes (4x2x2 for PW 16, 4x2 for 8, 4 for 4, 1 for 1) over
 *         the blocks of z-layers [bz0, bz0 + global/(nbx*nby)); bake_points: one work-item per PW points.
 *         Global sizes are padded to the work-group size; every work-item checks its bounds.
 * Needs:  PW, CLSDF_BUILTINS (platform.h). Tree shape is a kernel argument, so one program serves all meshes.
 *
 * Why this shape: a packet of PW nearby nodes shares one traversal of the tree (a node is opened when any lane
 * needs it), and the per-triangle work is PW-wide arithmetic, which is what PoCL vectorizes (shared/notes/
 * pocl-packets.md). With PW 1 it is the plain one-point-per-work-item form for GPUs.
 */
#include "platform.h"


#define BAKE_STACK 64
#define INV_4PI 0.0795774715459476678f

#if PW == 1
#define BX 1
#define BY 1
#define BZ 1
#elif PW == 4
#define BX 4
#define BY 1
#define BZ 1
#elif PW == 8
#define BX 4
#define BY 2
#define BZ 1
#else
#define BX 4
#define BY 2
#define BZ 2
#endif

/* Squared distance from each lane of p to the box [lo, hi]; an empty box (lo > hi) gives a huge value. */
inline VF box_dist2(V3 p, float4 lo, float4 hi) {
    VF dx = vmax(vmax(VF_(lo.x) - p.x, p.x - VF_(hi.x)), VF_(0.0f));
    VF dy = vmax(vmax(VF_(lo.y) - p.y, p.y - VF_(hi.y)), VF_(0.0f));
    VF dz = vmax(vmax(VF_(lo.z) - p.z, p.z - VF_(hi.z)), VF_(0.0f));
    return dx * dx + dy * dy + dz * dz;
}

inline float box_dist2s(float3 p, float4 lo, float4 hi) {
    float3 d = fmax(fmax(lo.xyz - p, p - hi.xyz), (float3)(0.0f));
    return dot(d, d);
}

inline VF dot3s(V3 v, float3 s) { return v.x * s.x + v.y * s.y + v.z * s.z; }
inline V3 sub3s(V3 p, float3 s) { return v3(p.x - s.x, p.y - s.y, p.z - s.z); }

/* Squared distance from each lane of p to the segment a + t*e, t in [0, 1]; inv_e2 = 1 / max(|e|^2, tiny). */
inline VF seg_dist2(V3 pa, float3 e, float inv_e2) {
    VF t = vclamp(dot3s(pa, e) * inv_e2, 0.0f, 1.0f);
    V3 q = v3(e.x * t - pa.x, e.y * t - pa.y, e.z * t - pa.z);
    return v3_dot(q, q);
}

/* Exact squared point-triangle distance, per lane. Inside the triangle's prism it is the plane distance,
 * elsewhere the nearest of the three edges; a zero-area triangle is only its edges (no plane to divide by). */
inline VF tri_dist2(V3 p, float3 a, float3 b, float3 c) {
    float3 ba = b - a, cb = c - b, ac = a - c;
    float3 nor = cross(ba, ac);
    float nn = dot(nor, nor);
    V3 pa = sub3s(p, a), pb = sub3s(p, b), pc = sub3s(p, c);
    VF e = vmin(vmin(seg_dist2(pa, ba, 1.0f / fmax(dot(ba, ba), 1e-30f)),
                     seg_dist2(pb, cb, 1.0f / fmax(dot(cb, cb), 1e-30f))),
                seg_dist2(pc, ac, 1.0f / fmax(dot(ac, ac), 1e-30f)));
    if (!(nn > 0.0f)) return e;
    /* cross(edge, nor) points out of the triangle across that edge when nor = cross(ba, ac) */
    VI in = (dot3s(pa, cross(ba, nor)) >= 0.0f) & (dot3s(pb, cross(cb, nor)) >= 0.0f) &
            (dot3s(pc, cross(ac, nor)) >= 0.0f);
    /* Against the unit normal: dot(pa, nor) is ~L^3 for edges of length L, and its square underflowed float32
     * (zero distances) for triangles under ~5e-7 units; this form holds down to L ~ 1e-9. */
    VF h = dot3s(pa, nor * rsqrt(nn));
    VF plane = h * h;
    /* plane <= e always holds mathematically; the min guards float rounding at the prism's walls */
    return select(e, vmin(plane, e), in);
}

/* atan2 from a polynomial (Abramowitz and Stegun 4.4.47, |error| <= 2e-8 rad on [0, 1]) and selects:
 * PoCL calls the atan2 built-in out of line, lane by lane, and it dominated the winding number. */
inline VF fast_atan2(VF y, VF x) {
    VF ax = vabs(x), ay = vabs(y);
    VF mx = vmax(ax, ay), mn = vmin(ax, ay);
    VF a = mn / vmax(mx, VF_(1e-30f));
    VF s = a * a;
    VF r = -0.0040540580f;
    r = r * s + 0.0218612288f;
    r = r * s - 0.0559098861f;
    r = r * s + 0.0964200441f;
    r = r * s - 0.1390853351f;
    r = r * s + 0.1994653599f;
    r = r * s - 0.3332985605f;
    r = r * s + 0.9999993329f;
    r = r * a;
    r = select(r, VF_(1.57079632679f) - r, ay > ax);
    r = select(r, VF_(3.14159265359f) - r, x < 0.0f);
    return select(r, -r, y < 0.0f);
}

/* Solid angle of triangle abc seen from each lane of p, divided by 4 pi (Van Oosterom and Strackee 1983);
 * positive when p is behind the triangle (on the side opposite its counter-clockwise normal). */
inline VF tri_wind(V3 p, float3 A, float3 B, float3 C) {
    V3 a = v3(A.x - p.x, A.y - p.y, A.z - p.z), b = v3(B.x - p.x, B.y - p.y, B.z - p.z);
    V3 c = v3(C.x - p.x, C.y - p.y, C.z - p.z);
    VF la = v3_len(a), lb = v3_len(b), lc = v3_len(c);
    VF det = v3_dot(a, v3_cross(b, c));
    VF den = la * lb * lc + v3_dot(a, b) * lc + v3_dot(a, c) * lb + v3_dot(b, c) * la;
    return fast_atan2(det, den) * (2.0f * INV_4PI);
}

/* Unsigned distance from each lane of p to the mesh: depth-first, nearer child first (judged from the packet
 * centre pc), a node opened only while some lane's box distance is below its best so far. ``cap2``: the
 * search starts from that squared distance (MAXFLOAT: exact everywhere), so a lane farther than sqrt(cap2)
 * from every triangle returns cap2, and a packet far from the mesh prunes at once (brick bakes only need
 * distances up to their band). */
inline VF mesh_dist2(V3 p, float3 pc, __global const float4 *tris, int leaf, int levels, __global const float4 *boxes,
                     float cap2) {
    VF best = VF_(cap2);
    int stack[BAKE_STACK];
    int sp = 0;
    stack[sp++] = 0;
    const int first_leaf = (1 << levels) - 1;
    while (sp > 0) {
        int node = stack[--sp];
        float4 lo = boxes[2 * node], hi = boxes[2 * node + 1];
        if (!VANY(box_dist2(p, lo, hi) < best)) continue;
        if (node >= first_leaf) {
            int t0 = (node - first_leaf) * leaf, t1 = t0 + (int)lo.w;
            for (int t = t0; t < t1; ++t) {
                float3 a = tris[3 * t].xyz, b = tris[3 * t + 1].xyz, c = tris[3 * t + 2].xyz;
                best = vmin(best, tri_dist2(p, a, b, c));
            }
        } else {
            int l = 2 * node + 1, r = l + 1;
            float dl = box_dist2s(pc, boxes[2 * l], boxes[2 * l + 1]);
            float dr = box_dist2s(pc, boxes[2 * r], boxes[2 * r + 1]);
            /* push the farther first so the nearer is popped next; the depth bounds the stack */
            if (dl <= dr) {
                stack[sp++] = r;
                stack[sp++] = l;
            } else {
                stack[sp++] = l;
                stack[sp++] = r;
            }
        }
    }
    return best;
}

/* Generalized winding number (Jacobson et al. 2013) with the Barnes-Hut approximation of Barill et al. 2018
 * (first order): a node whose centre is farther than beta * radius from every lane counts as a dipole
 * N . (c - p) / (4 pi |c - p|^3); otherwise it is opened, and leaves are summed exactly. beta <= 0 means exact. */
inline VF mesh_wind(V3 p, __global const float4 *tris, int leaf, int levels, __global const float4 *dips, float beta) {
    VF w = VF_(0.0f);
    int stack[BAKE_STACK];
    int sp = 0;
    stack[sp++] = 0;
    const int first_leaf = (1 << levels) - 1;
    const float beta2 = beta * beta;
    while (sp > 0) {
        int node = stack[--sp];
        float4 cr = dips[2 * node], nv = dips[2 * node + 1];
        if (nv.w == 0.0f) continue; /* .w counts the node's triangles: 0 is padding */
        V3 d = v3(VF_(cr.x) - p.x, VF_(cr.y) - p.y, VF_(cr.z) - p.z);
        VF r2 = v3_dot(d, d);
        if (beta > 0.0f && VALL(r2 > VF_(beta2 * cr.w * cr.w))) {
            w += dot3s(d, nv.xyz) / (r2 * vsqrt(r2)) * INV_4PI;
        } else if (node >= first_leaf) {
            int t0 = (node - first_leaf) * leaf, t1 = t0 + (int)nv.w;
            for (int t = t0; t < t1; ++t) w += tri_wind(p, tris[3 * t].xyz, tris[3 * t + 1].xyz, tris[3 * t + 2].xyz);
        } else {
            stack[sp++] = 2 * node + 2;
            stack[sp++] = 2 * node + 1;
        }
    }
    return w;
}

inline float3 packet_centre(V3 p) {
    float3 s = (float3)(0.0f);
    for (int l = 0; l < PW; ++l) s += (float3)(LANE(p.x, l), LANE(p.y, l), LANE(p.z, l));
    return s * (1.0f / PW);
}

/* Grid nodes (x fastest): node (i, j, k) sits at origin + cell * (i, j, k). */
__kernel void bake_grid(__global const float4 *tris, int leaf, int levels, __global const float4 *boxes,
                        __global const float4 *dips, float beta, float ox, float oy, float oz, float cell, int nx,
                        int ny, int nz, int bz0, __global float *dist, __global float *wind) {
    const int nbx = (nx + BX - 1) / BX, nby = (ny + BY - 1) / BY;
    const int g = get_global_id(0);
    const int bx = g % nbx, by = (g / nbx) % nby, bz = bz0 + g / (nbx * nby);
    if (bz * BZ >= nz) return; /* padding work-item (no barrier in this kernel) */
    V3 p;
    VI ix, iy, iz;
    for (int l = 0; l < PW; ++l) {
        int i = bx * BX + l % BX, j = by * BY + (l / BX) % BY, k = bz * BZ + l / (BX * BY);
        /* lanes past the edge compute a clamped duplicate and store nothing */
        LANEI(ix, l) = i;
        LANEI(iy, l) = j;
        LANEI(iz, l) = k;
        LANE(p.x, l) = ox + cell * (float)min(i, nx - 1);
        LANE(p.y, l) = oy + cell * (float)min(j, ny - 1);
        LANE(p.z, l) = oz + cell * (float)min(k, nz - 1);
    }
    float3 pc = packet_centre(p);
    VF d = vsqrt(mesh_dist2(p, pc, tris, leaf, levels, boxes, MAXFLOAT));
    VF w = mesh_wind(p, tris, leaf, levels, dips, beta);
    for (int l = 0; l < PW; ++l) {
        int i = LANEI(ix, l), j = LANEI(iy, l), k = LANEI(iz, l);
        if (i < nx && j < ny && k < nz) {
            size_t o = ((size_t)k * ny + j) * nx + i;
            dist[o] = LANE(d, l);
            wind[o] = LANE(w, l);
        }
    }
}

/* Arbitrary points; with want_dist 0 only the winding number is computed (the sign-refinement pass). */
__kernel void bake_points(__global const float4 *tris, int leaf, int levels, __global const float4 *boxes,
                          __global const float4 *dips, float beta, __global const float4 *points, int n,
                          int want_dist, float cap2, __global float *dist, __global float *wind) {
    const int g = get_global_id(0);
    if (g * PW >= n) return; /* padding work-item (no barrier in this kernel) */
    V3 p;
    for (int l = 0; l < PW; ++l) {
        float4 q = points[min(g * PW + l, n - 1)];
        LANE(p.x, l) = q.x;
        LANE(p.y, l) = q.y;
        LANE(p.z, l) = q.z;
    }
    VF d = VF_(0.0f);
    if (want_dist) d = vsqrt(mesh_dist2(p, packet_centre(p), tris, leaf, levels, boxes, cap2));
    VF w = mesh_wind(p, tris, leaf, levels, dips, beta);
    for (int l = 0; l < PW; ++l) {
        int o = g * PW + l;
        if (o < n) {
            if (want_dist) dist[o] = LANE(d, l);
            wind[o] = LANE(w, l);
        }
    }
}
