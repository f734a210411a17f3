/* sdf.h: analytic signed distances, their combiners and domain operators, over the packet types.
 *
 * Used by every stage that evaluates the scene (trace, shade, shadow, ao, world_update) through the
 * generated scene.h (clsdf/codegen.py), which calls these functions with literal uniform parameters.
 * Twins in float64 numpy, same names and arguments: tests/sdf_ref.py.
 *
 * Conventions: `sd_` primitives, `op_` combiners, `dom_` domain operators; `p` first; Y up; every shape is
 * centred at the origin; sizes are half extents / radii (the code generator halves the scene file's full
 * sizes). Negative inside.
 *
 * Each function says "exact" (the true Euclidean signed distance to its surface) or "bound": the sign is
 * right and the magnitude never exceeds the true distance, so sphere tracing never steps through a surface;
 * every function here is also 1-Lipschitz (|f(a) - f(b)| <= |a - b|) when its inputs are (the dom_
 * operators: when the shape meets their conditions; otherwise the field can jump at cell faces).
 *
 * Only platform.h helpers (vmin, vmax, vabs, vsqrt, vfloor, select) touch packets: PoCL calls fmin, fabs,
 * sqrt, ... out of line (shared/notes/pocl-packets.md). Parameters are uniform floats, so the few branches
 * on them are taken by the whole packet.
 *
 * Needs: PW, CLSDF_BUILTINS (through platform.h).
 */
#ifndef CLSDF_SDF_H
#define CLSDF_SDF_H

#include "platform.h"

/* ---- 2-D helpers (suffix 2), used by the solids of revolution and extrusion below ---------------------- */

/* Length of the 2-D vector (x, y). */
inline VF v2_len(VF x, VF y) { return vsqrt(x * x + y * y); }

/* Exact signed distance in the (w, y) half plane w >= 0 to the right half of an isosceles triangle: apex at
 * (0, 0), slant at half-angle a from the -y axis (s = sin a, c = cos a), base on y = -hgt from w = 0 to
 * w = hgt * s / c. The w = 0 edge is an axis of symmetry (revolution or mirror), never a surface, so the
 * distance is the smaller of the distances to the slant and to the base segment. */
inline VF sd_cone2(VF w, VF y, float s, float c, float hgt) {
    float slant = hgt / c;     /* length of the slant edge */
    float base = hgt * s / c;  /* base radius */
    VF t = vclamp(w * s - y * c, 0.0f, slant);
    VF ax = w - t * s;
    VF ay = y + t * c;
    VF bx = w - vclamp(w, 0.0f, base);
    VF by = y + hgt;
    VF d = vsqrt(vmin(ax * ax + ay * ay, bx * bx + by * by));
    /* Inside: behind the slant's outward normal (c, s) and above the base. */
    VI inside = (w * c + y * s < 0.0f) & (y > -hgt);
    return select(d, -d, inside);
}

/* Exact: a 2-D signed distance d2 (in the plane of x, y) extruded to |z| <= hz. */
inline VF op_extrude(VF d2, VF z, float hz) {
    VF dz = vabs(z) - hz;
    VF ox = vmax(d2, VF_(0.0f));
    VF oz = vmax(dz, VF_(0.0f));
    return vmin(vmax(d2, dz), VF_(0.0f)) + v2_len(ox, oz);
}

/* ---- primitives ---------------------------------------------------------------------------------------- */

/* Exact. Sphere of radius r. */
inline VF sd_sphere(V3 p, float r) { return v3_len(p) - r; }

/* Exact. Box with half extents hx, hy, hz. */
inline VF sd_box(V3 p, float hx, float hy, float hz) {
    VF qx = vabs(p.x) - hx;
    VF qy = vabs(p.y) - hy;
    VF qz = vabs(p.z) - hz;
    VF ox = vmax(qx, VF_(0.0f));
    VF oy = vmax(qy, VF_(0.0f));
    VF oz = vmax(qz, VF_(0.0f));
    return vsqrt(ox * ox + oy * oy + oz * oz) + vmin(vmax(qx, vmax(qy, qz)), VF_(0.0f));
}

/* Exact. Box with outer half extents hx, hy, hz whose edges and corners are rounded with radius r
 * (0 <= r <= min(hx, hy, hz)): the inner box shrunk by r, inflated by r. */
inline VF sd_round_box(V3 p, float hx, float hy, float hz, float r) {
    return sd_box(p, hx - r, hy - r, hz - r) - r;
}

/* Exact. Torus: a circle of radius `minor` swept around a ring of radius `major` in the XZ plane. A spindle
 * torus (minor > major) is exact outside and a bound inside, near the axis. */
inline VF sd_torus(V3 p, float major, float minor) {
    return v2_len(v2_len(p.x, p.z) - major, p.y) - minor;
}

/* Exact. Capped cylinder, axis Y, radius r, |y| <= hh. */
inline VF sd_cylinder(V3 p, float r, float hh) {
    return op_extrude(v2_len(p.x, p.z) - r, p.y, hh);
}

/* Exact. Capsule: all points within r of the segment from a to b (a == b gives a sphere). */
inline VF sd_capsule(V3 p, float ax, float ay, float az, float bx, float by, float bz, float r) {
    float ux = bx - ax, uy = by - ay, uz = bz - az;
    float uu = ux * ux + uy * uy + uz * uz;
    float inv = uu > 0.0f ? 1.0f / uu : 0.0f;
    V3 q = v3_addf(p, -ax, -ay, -az);
    VF t = vclamp(v3_dotf(q, ux, uy, uz) * inv, 0.0f, 1.0f);
    return v3_len(v3(q.x - t * ux, q.y - t * uy, q.z - t * uz)) - r;
}

/* Exact. sd_cone with the half-angle given as its sine and cosine (s, c > 0): the code generator can pass
 * literals and save two transcendental calls per evaluation. */
inline VF sd_cone_sc(V3 p, float s, float c, float hh) {
    return sd_cone2(v2_len(p.x, p.z), p.y - hh, s, c, 2.0f * hh);
}

/* Exact. Capped cone, axis Y: apex at y = +hh, flat base of radius 2 * hh * tan(angle) at y = -hh;
 * angle is the half-angle at the apex in radians, 0 < angle < pi/2. */
inline VF sd_cone(V3 p, float angle, float hh) { return sd_cone_sc(p, sin(angle), cos(angle), hh); }

/* Exact: dot(p, n) - offset, for a unit normal n (the scene loader normalizes it); the solid is the side
 * that n points away from. */
inline VF sd_plane(V3 p, float nx, float ny, float nz, float offset) {
    return v3_dotf(p, nx, ny, nz) - offset;
}

/* Bound. Ellipsoid with semi-axes rx, ry, rz: the largest of three 1-Lipschitz bounds, so itself one:
 *   (g - 1) * min(r), g = |p / r|: g is convex with |grad g| <= 1 / min(r), so |g - 1| min(r) <= the distance
 *        on both sides (the only part that counts inside); exact on the surface, and inside along the
 *        shortest axis (the centre included);
 *   |p| - max(r), the bounding sphere, and sd_box(p, r), the bounding box: both lie around the ellipsoid,
 *        so outside their distances are smaller; inside both are below -distance and never chosen. The
 *        box makes it exact on the axes beyond the tips, the sphere asymptotically exact far away.
 * Tightness: f / d lies in [min(r) / max(r), 1] (1 for a sphere); for semi-axes 0.75, 0.25, 0.5 the median
 * ratio over points within 1.5 of the centre is 0.86. (The popular g (g - 1) / |p / r^2| is tighter outside
 * but not 1-Lipschitz, about 7 for semi-axes 1, 0.1, 0.3, and not a bound inside.) Not exact elsewhere: the
 * exact distance needs a root of a sextic. */
inline VF sd_ellipsoid(V3 p, float rx, float ry, float rz) {
    VF g = v3_len(v3(p.x * (1.0f / rx), p.y * (1.0f / ry), p.z * (1.0f / rz)));
    float rmin = rx < ry ? (rx < rz ? rx : rz) : (ry < rz ? ry : rz);
    float rmax = rx > ry ? (rx > rz ? rx : rz) : (ry > rz ? ry : rz);
    VF d = vmax((g - 1.0f) * rmin, v3_len(p) - rmax);
    return vmax(d, sd_box(p, rx, ry, rz));
}

/* Exact. Triangular prism: an equilateral triangle in the XY plane with side 2 * hw (x in [-hw, hw]), apex
 * up (+Y), base parallel to X; its height is sqrt(3) * hw and its bounding box is centred at the origin
 * (y in [-sqrt(3)/2 hw, +sqrt(3)/2 hw]); extruded along Z to |z| <= hd. The centroid is at
 * y = -sqrt(3)/6 hw, not at the origin. */
inline VF sd_tri_prism(V3 p, float hw, float hd) {
    float hgt = 1.7320508075688772f * hw;
    VF d2 = sd_cone2(vabs(p.x), p.y - 0.5f * hgt, 0.5f, 0.8660254037844386f, hgt);
    return op_extrude(d2, p.z, hd);
}

/* ---- combiners ----------------------------------------------------------------------------------------- */

/* min: exact outside (for exact a, b), bound inside (overlapping interiors are deeper than either). */
inline VF op_union(VF a, VF b) { return vmin(a, b); }

/* max: bound. Exact inside; outside it underestimates where the nearest point of the surface it picks lies
 * outside the other shape (around the edges where the two surfaces meet). */
inline VF op_intersect(VF a, VF b) { return vmax(a, b); }

/* a minus b = max(a, -b): bound, as op_intersect (the intersection of a with the outside of b). */
inline VF op_subtract(VF a, VF b) { return vmax(a, -b); }

/* Quadratic polynomial smooth minimum: equal to min(a, b) where |a - b| >= k (k = blend radius in scene
 * units), at most k/4 below it where a == b; k <= 0 gives min. Bound of its own (filleted) surface, not
 * exact: its gradient is a convex combination of grad a and grad b (weights in [0, 1] summing to 1), so it
 * is 1-Lipschitz when a and b are, and a 1-Lipschitz function never exceeds the distance to its zero set. */
inline VF op_smooth_union(VF a, VF b, float k) {
    if (k <= 0.0f) return vmin(a, b);
    VF h = vmax(k - vabs(a - b), VF_(0.0f)) * (1.0f / k);
    return vmin(a, b) - h * h * (0.25f * k);
}

/* Smooth maximum, -smin(-a, -b): bound, as op_smooth_union; k <= 0 gives max. */
inline VF op_smooth_intersect(VF a, VF b, float k) {
    if (k <= 0.0f) return vmax(a, b);
    VF h = vmax(k - vabs(a - b), VF_(0.0f)) * (1.0f / k);
    return vmax(a, b) + h * h * (0.25f * k);
}

/* Smooth a minus b, smax(a, -b): bound, as op_smooth_union; k <= 0 gives op_subtract. */
inline VF op_smooth_subtract(VF a, VF b, float k) { return op_smooth_intersect(a, -b, k); }

/* ---- domain operators ---------------------------------------------------------------------------------- */

/* One axis of repetition: x relative to the nearest multiple of `period` (0 = not repeated), optionally with
 * the copy index clamped to [-n, n]. */
inline VF dom_repeat1(VF x, float period, float n, int limited) {
    if (period <= 0.0f) return x;
    VF k = vfloor(x * (1.0f / period) + 0.5f);
    if (limited) k = vclamp(k, -n, n);
    return x - period * k;
}

/* Infinite repetition with period px, py, pz per axis (0 = that axis not repeated); copies are centred on
 * the multiples of the period. The result is the distance to the copy in p's own cell, which is exact for
 * the whole lattice only when that copy is the nearest: guaranteed when the shape fits in its cell (within
 * half a period of the centre on each repeated axis) and is mirror-symmetric in each repeated axis (sphere,
 * box, round box, cylinder, torus, ellipsoid, and capsules and planes arranged symmetrically). An asymmetric
 * shape (cone and tri_prism along Y, an off-centre capsule) can have a neighbour's copy nearer: then the
 * result overestimates (it is not a bound), even when the shape fits in its cell. A shape that crosses its
 * cell is cut at the cell faces. Far from the origin float32 blurs the cell faces: at |p| = 1e4 the cell
 * chosen near a face can be the neighbour's, about 1e-3 of a period off (harmless for symmetric shapes). */
inline V3 dom_repeat(V3 p, float px, float py, float pz) {
    return v3(dom_repeat1(p.x, px, 0.0f, 0), dom_repeat1(p.y, py, 0.0f, 0), dom_repeat1(p.z, pz, 0.0f, 0));
}

/* Limited repetition: nx, ny, nz copies on each side of the original per axis (2 n + 1 in all; 0 = only the
 * original), period 0 = that axis not repeated. Beyond the last copy, p is taken relative to it. Exact under
 * the same conditions as dom_repeat. */
inline V3 dom_repeat_limited(V3 p, float px, float py, float pz, float nx, float ny, float nz) {
    return v3(dom_repeat1(p.x, px, nx, 1), dom_repeat1(p.y, py, ny, 1), dom_repeat1(p.z, pz, nz, 1));
}

#endif
