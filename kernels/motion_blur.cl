/* motion_blur.cl: motion blur as a post-process from the velocity buffer, over object and camera motion.
 *
 * Reads:  colour (float4), velocity (float2, pixels per frame, velocity.cl), depth (float, -1 on miss)
 * Writes: tile maxima (float2 per tile: the longest velocity in the tile), blurred colour (float4)
 * Grid:   mb_tile_max: 2-D, one work-item per tile; motion_blur: 2-D, one work-item per pixel; both padded to
 *         the work-group size.
 * Needs:  nothing beyond the packet-free build (PW 1)
 *
 * The shutter is open for `shutter` frames centred on this frame; a surface point now at P was at
 * P + v * tau at time tau (linear motion from the velocity). Pixel X averages N time samples; at time tau it
 * sees either the surface that arrives there, found along the dominant velocity of the neighbourhood
 * (the longest one among the 3x3 tiles around X: McGuire et al., "A Reconstruction Filter for Plausible Motion
 * Blur", I3D 2012), if that surface is in front of X's own, or else X's own surface, taken where it was at that
 * time. For a surface translating over a still one this is the exact box filter of the motion along the
 * shutter, up to the pixel quantization of the unblurred frame. Blur lengths are limited to twice the tile
 * size, so that the 3x3 tiles always hold the dominant velocity.
 */

inline float2 limit_len(float2 v, float lmax) {
    float l = length(v);
    return l > lmax ? v * (lmax / l) : v;
}

inline float2 vel_of(__global const float2 *vel, int o) {
    float2 v = vel[o];
    return fabs(v.x) < 1e8f ? v : (float2)(0.0f); /* invalid: no motion known */
}

__kernel void mb_tile_max(int width, int height, int tile, __global const float2 *vel, __global float2 *tiles,
                          int tw, int th) {
    const int tx = (int)get_global_id(0);
    const int ty = (int)get_global_id(1);
    if (tx >= tw || ty >= th) return; /* no barrier in this kernel */
    float2 best = (float2)(0.0f);
    float bl = 0.0f;
    for (int y = ty * tile; y < min(height, (ty + 1) * tile); ++y) {
        for (int x = tx * tile; x < min(width, (tx + 1) * tile); ++x) {
            float2 v = vel_of(vel, y * width + x);
            float l = dot(v, v);
            if (l > bl) { bl = l; best = v; }
        }
    }
    tiles[ty * tw + tx] = best;
}

inline int pix(float c, int n) { return clamp((int)floor(c), 0, n - 1); }

inline float depth_key(float t) { return t >= 0.0f ? t : MAXFLOAT; }

/* p: x shutter (frames), y samples, z tile (pixels), w unused. */
__kernel void motion_blur(int width, int height, float4 p, __global const float4 *color,
                          __global const float2 *vel, __global const float *depth, __global const float2 *tiles,
                          int tw, int th, __global float4 *out) {
    const int x = (int)get_global_id(0);
    const int y = (int)get_global_id(1);
    if (x >= width || y >= height) return; /* no barrier in this kernel */
    const int o = y * width + x;
    const float shutter = p.x, lmax = 2.0f * p.z;
    const int n = (int)p.y, tile = (int)p.z;
    const int tx = x / tile, ty = y / tile;
    float2 vmax = (float2)(0.0f);
    float bl = 0.0f;
    for (int j = max(ty - 1, 0); j <= min(ty + 1, th - 1); ++j) {
        for (int i = max(tx - 1, 0); i <= min(tx + 1, tw - 1); ++i) {
            float2 v = tiles[j * tw + i];
            float l = dot(v, v);
            if (l > bl) { bl = l; vmax = v; }
        }
    }
    vmax = limit_len(vmax * shutter, lmax);
    if (dot(vmax, vmax) < 0.25f) { /* under half a pixel over the shutter everywhere near: nothing to blur */
        out[o] = color[o];
        return;
    }
    const float2 xc = (float2)((float)x + 0.5f, (float)y + 0.5f);
    const float2 vx = limit_len(vel_of(vel, o) * shutter, lmax);
    const float zx = depth_key(depth[o]);
    float4 acc = (float4)(0.0f);
    for (int k = 0; k < n; ++k) {
        float tau = ((float)k + 0.5f) / (float)n - 0.5f; /* fraction of the shutter, -1/2 .. 1/2 */
        float2 yc = xc - vmax * tau;
        int yx = pix(yc.x, width), yy = pix(yc.y, height);
        int oy = yy * width + yx;
        float2 vy = limit_len(vel_of(vel, oy) * shutter, lmax);
        float2 ycen = (float2)((float)yx + 0.5f, (float)yy + 0.5f);
        /* Does the surface now at Y cover X at time tau, and is it in front of X's own surface? */
        float2 miss = ycen + vy * tau - xc;
        int arrive = fabs(miss.x) <= 1.0f && fabs(miss.y) <= 1.0f;
        int front = depth_key(depth[oy]) <= zx;
        if (arrive && front) {
            acc += color[oy];
        } else {
            float2 zc = xc - vx * tau;
            acc += color[pix(zc.y, height) * width + pix(zc.x, width)];
        }
    }
    out[o] = acc / (float)n;
}
