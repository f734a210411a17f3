/* trace_start.cl: a conservative start depth per screen tile, by cone marching (trace.cl starts there).
 *
 * Reads:  the scene (generated analytic code, mesh atlas and instances); the fine pass also the coarser
 *         pass's depths
 * Writes: t_start, one float per tile of tile x tile pixels (row-major over ceil(width / tile) x
 *         ceil(height / tile)): every primary ray of the tile meets no surface before that radial t
 * Grid:   1-D, one work-item per TILE_W x TILE_H block of tiles (one lane each), padded to the work-group
 *         size; lanes past the last tile row or column are masked.
 * Needs:  PW, CLSDF_BUILTINS, HAS_ANALYTIC, HAS_MESH, FIELD_HALF, ID_BITS, N_OBJECTS
 *
 * Each lane marches the cone around its tile's rays: axis c (the unit ray through the tile's middle), half
 * angle a with cos a below every corner ray's cosine to the axis (the corners are the extreme rays of a
 * pinhole tile). At axial t the cone's radius is t tan a; from the point c t the scene's distance d (a lower
 * bound: every object contributes a bound, fields included) leaves a ball free, and a step
 * s = (d - t tan a) / (1 + tan a) keeps every cone point of axial t .. t + s inside it. A ray at angle
 * b <= a to the axis reaches axial t at radial t / cos b >= t, so each ray of the tile is free up to radial
 * t_start = the cone's last t. The march stops where d < 2 t tan a: from there the steps would be shorter
 * than the cone is wide, and the packets' own rays are the better tracers (or within twice the hit band). A
 * tile whose cone passes the far plane starts there: its rays miss at once (trace.cl). The scene has one call
 * site here.
 */
#include "platform.h"
#include "features.h"
#include "scene_eval.h"

/* cam: right, up (pre-scaled), forward as trace.cl; jit: x, y sub-pixel jitter; tp: x t_far, y the trace's
 * hit band per unit t (hit_epsilon footprints): the march also stops where d < 2 band t, so that no ray
 * point before the start lies within the band of a surface (on the ray from a sample of distance d to the
 * next of distance d' >= 2 band t, every point is at least d' / 2 from the scene), where the trace from the
 * camera could have stopped: a tile of one pixel (at the image's border) has a cone of angle 0.
 * t_parent, parent_tile (> 0: the fine pass, trace.start_fine): the start depths of a coarser pass whose tiles
 * of parent_tile pixels each hold whole tiles of this pass. Each ray of a tile is then free up to its parent's
 * radial t_p, and the cone starts at axial t_p cos a (shortened by 1e-4 for the float cosine), where every ray
 * of the cone is at radial t_p cos a / cos b <= t_p: the march goes on where the parent's stopped, with the
 * narrower cone of the smaller tile, and keeps t_p where it could not go on. A parent past the far plane is
 * passed on as it is (its rays miss). */
__kernel void trace_start(int width, int height, int tile, float4 right, float4 up, float4 fwd, float4 jit,
                          float4 tp, int max_steps, __global float *t_start, __global const float *t_parent,
                          int parent_tile, SCENE_PARAMS) {
    const int tw = (width + tile - 1) / tile, th = (height + tile - 1) / tile;
    /* A work-item's lanes are a TILE_W x TILE_H block of tiles (platform.h's packet shape), so that they
     * see the same objects and the unions' bound skip (field.h) can pass over the rest. */
    const int bw = (tw + TILE_W - 1) / TILE_W;
    const int g = (int)get_global_id(0);
    const VI tx = VI_((g % bw) * TILE_W) + LANE_IDS % TILE_W;
    const VI ty = VI_((g / bw) * TILE_H) + LANE_IDS / TILE_W;
    const VI active = (tx < tw) & (ty < th);
    const VI k = ty * tw + tx;
    /* The tile's first and last pixel centres (clipped to the image), with this frame's jitter. */
    const VF x0 = VI_TO_VF(tx * tile) + 0.5f + jit.x;
    const VF y0 = VI_TO_VF(ty * tile) + 0.5f + jit.y;
    const VI xe = tx * tile + tile - 1, ye = ty * tile + tile - 1;
    const VF x1 = VI_TO_VF(select(xe, VI_(width - 1), xe > width - 1)) + 0.5f + jit.x;
    const VF y1 = VI_TO_VF(select(ye, VI_(height - 1), ye > height - 1)) + 0.5f + jit.y;
    const float sxk = 2.0f / (float)width, syk = 2.0f / (float)height;
#define PIXEL_DIR(px, py)                                                                                     \
    v3_norm(v3(fwd.x + ((px) * sxk - 1.0f) * right.x + (1.0f - (py) * syk) * up.x,                         \
               fwd.y + ((px) * sxk - 1.0f) * right.y + (1.0f - (py) * syk) * up.y,                         \
               fwd.z + ((px) * sxk - 1.0f) * right.z + (1.0f - (py) * syk) * up.z))
    const V3 c = PIXEL_DIR(0.5f * (x0 + x1), 0.5f * (y0 + y1));
    VF cosa = v3_dot(c, PIXEL_DIR(x0, y0));
    cosa = vmin(cosa, v3_dot(c, PIXEL_DIR(x1, y0)));
    cosa = vmin(cosa, v3_dot(c, PIXEL_DIR(x0, y1)));
    cosa = vmin(cosa, v3_dot(c, PIXEL_DIR(x1, y1)));
#undef PIXEL_DIR
    /* tan a, rounded up (1e-3 relative and an absolute 1e-6 for the float directions). */
    cosa = vmin(vmax(cosa, VF_(0.05f)), VF_(1.0f));
    const VF tana = vsqrt(vmax(1.0f - cosa * cosa, VF_(0.0f))) / cosa * 1.001f + 1e-6f;

    const float t_far = tp.x, band = tp.y;
    VF t = VF_(0.0f);
    VI run = active;
    VF t_keep = VF_(-1.0f); /* lanes whose parent passed the far plane: that depth */
    VF t_p = VF_(0.0f);     /* the parent's depth (0 without one) */
    if (parent_tile > 0) {
        const int pw = (width + parent_tile - 1) / parent_tile;
        for (int l = 0; l < PW; ++l) {
            const int ptx = LANEI(tx, l) * tile / parent_tile, pty = LANEI(ty, l) * tile / parent_tile;
            LANE(t_p, l) = LANEI(active, l) ? t_parent[pty * pw + ptx] : 0.0f;
        }
        t_keep = select(VF_(-1.0f), t_p, t_p >= t_far);
        t = t_p * cosa * (1.0f - 1e-4f);
        run &= t_p < t_far;
    }
    for (int i = 0; i < max_steps; ++i) {
        if (!VANY(run)) break;
        const VF d = scene_dist(v3_scale(c, t), SCENE_ARGS);
        const VF r = t * tana;
        const VI go = run & (d > 2.0f * r) & (d > 2.0f * band * t) & (d > 0.0f);
        t = select(t, t + (d - r) / (1.0f + tana), go);
        run = go & (t < t_far);
    }
    /* A float step of t may round up: a relative 1e-5 back. */
    t = vmax(t * (1.0f - 1e-5f), VF_(0.0f));
    /* Never short of the parent's depth (a cone that could not go on started below it). */
    t = select(vmax(t, t_p), t_keep, t_keep >= 0.0f);
    for (int l = 0; l < PW; ++l)
        if (LANEI(active, l)) t_start[LANEI(k, l)] = LANE(t, l);
}
