/* world_field.h: sampling the world field (kernels/world_update.cl writes it, hostsched/world.py owns it).
 *
 * The world field is a grid of cells over the scene's finite bounds; each cell holds, as half, a lower bound
 * of the scene distance valid at every point of the cell (nearest-cell lookup, no interpolation, so no
 * interpolation can exceed the stored bound). A cell being recomputed holds 0, below any switch distance, so
 * the tracer falls back to exact evaluation there. Outside the grid the sample is -1 (exact evaluation too).
 *
 * WORLD_PARAMS are the extra kernel parameters of a WORLD_FIELD build (nothing otherwise):
 *   wdist    (nz, ny, nx) half, in scene space (hostsched/world.py: camera moves do not change it)
 *   w_origin xyz: camera-relative corner of cell (0, 0, 0); w: cell size (scene units)
 *   w_dims   xyz: nx, ny, nz; w unused
 *   w_switch a lane steps on the world field alone while its sample is at least this (scene units)
 *
 * Needs: WORLD_FIELD, PW.
 */
#ifndef CLSDF_WORLD_FIELD_H
#define CLSDF_WORLD_FIELD_H

#ifndef WORLD_FIELD
#error "build key WORLD_FIELD missing"
#endif

#if WORLD_FIELD
#define WORLD_PARAMS , __global const half *wdist, float4 w_origin, int4 w_dims, float w_switch

inline float world_sample1(float px, float py, float pz, __global const half *wd, float4 o, int4 n) {
    const float inv = 1.0f / o.w;
    const float gx = (px - o.x) * inv, gy = (py - o.y) * inv, gz = (pz - o.z) * inv;
    /* The float comparison first: a far point's grid coordinate may not fit an int. */
    if (!(gx >= 0.0f && gy >= 0.0f && gz >= 0.0f && gx < (float)n.x && gy < (float)n.y && gz < (float)n.z))
        return -1.0f;
    /* Ternaries: min() is an out-of-line call on the PoCL 3.0 wheel. */
    const int ix = (int)gx, iy = (int)gy, iz = (int)gz;
    const int i = ix < n.x - 1 ? ix : n.x - 1, j = iy < n.y - 1 ? iy : n.y - 1, k = iz < n.z - 1 ? iz : n.z - 1;
    return half_to_float(((__global const ushort *)wd)[((size_t)k * (size_t)n.y + (size_t)j) * (size_t)n.x + (size_t)i]);
}

inline VF world_sample(V3 p, __global const half *wd, float4 o, int4 n) {
    VF s;
#if PW == 1
    s = world_sample1(p.x, p.y, p.z, wd, o, n);
#else
    for (int l = 0; l < PW; ++l) LANE(s, l) = world_sample1(LANE(p.x, l), LANE(p.y, l), LANE(p.z, l), wd, o, n);
#endif
    return s;
}
#define WORLD_SAMPLE(p) world_sample(p, wdist, w_origin, w_dims)
#else
#define WORLD_PARAMS
#endif
#endif
