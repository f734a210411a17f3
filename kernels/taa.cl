/* taa.cl: temporal anti-aliasing resolve (Karis, "High Quality Temporal Supersampling", SIGGRAPH 2014;
 * Salvi's variance clipping, GTC 2016).
 *
 * Reads:  colour (float4, this frame, rendered with a sub-pixel jitter), velocity (float2, velocity.cl),
 *         depth (float, -1 on miss), history (float4: resolved rgb of the previous frame, .w its sample count)
 * Writes: resolved colour (float4: rgb, this frame's alpha), next history (float4: rgb, count + 1)
 * Grid:   2-D, one work-item per pixel, padded to the work-group size.
 * Needs:  nothing beyond the packet-free build (PW 1)
 *
 * Per pixel: the velocity of the nearest surface in the 3x3 neighbourhood (so that edges of moving objects
 * carry their motion), the history sampled bilinearly at the reprojected position (none off screen, behind the
 * previous camera, or after a reset: zero counts), limited to the current 3x3 neighbourhood in YCoCg (mode 0:
 * min/max clamp; mode 1: clip toward the mean, box = mean +- gamma * sigma within min/max), then blended with
 * weight max(feedback, 1 / (count + 1)) on the current sample: a running mean at first, an exponential one later.
 * A history colour that the neighbourhood does not explain is pulled onto it: that is what stops ghost trails.
 */

/* Ternaries and arithmetic in place of fmin, fmax, clamp, mix and fabs: the PoCL 3.0 wheel calls those
 * built-ins out of line (shared/notes/pocl-packets.md), which made this kernel 10x slower. */
inline float3 min3(float3 a, float3 b) {
    return (float3)(a.x < b.x ? a.x : b.x, a.y < b.y ? a.y : b.y, a.z < b.z ? a.z : b.z);
}
inline float3 max3(float3 a, float3 b) {
    return (float3)(a.x > b.x ? a.x : b.x, a.y > b.y ? a.y : b.y, a.z > b.z ? a.z : b.z);
}
inline int clampi(int v, int lo, int hi) { return v < lo ? lo : (v > hi ? hi : v); }
inline float absf(float v) { return v < 0.0f ? -v : v; }
inline float4 lerp4(float4 a, float4 b, float t) { return a + (b - a) * t; }

inline float3 rgb_to_ycocg(float3 c) {
    return (float3)(0.25f * c.x + 0.5f * c.y + 0.25f * c.z, 0.5f * c.x - 0.5f * c.z,
                    -0.25f * c.x + 0.5f * c.y - 0.25f * c.z);
}

inline float3 ycocg_to_rgb(float3 c) { return (float3)(c.x + c.y - c.z, c.x + c.z, c.x - c.y - c.z); }

/* Playdead's clip_aabb (INSIDE, GDC 2016): move h toward the box centre until it lies inside the box. */
inline float3 clip_box(float3 h, float3 lo, float3 hi) {
    float3 c = 0.5f * (hi + lo);
    float3 e = 0.5f * (hi - lo) + 1e-7f;
    float3 d = h - c;
    float3 u = d / e;
    float m = absf(u.x);
    m = absf(u.y) > m ? absf(u.y) : m;
    m = absf(u.z) > m ? absf(u.z) : m;
    return m > 1.0f ? c + d / m : h;
}

inline float4 fetch4(__global const float4 *b, int x, int y, int w, int h) {
    return b[clampi(y, 0, h - 1) * w + clampi(x, 0, w - 1)];
}

/* p: x feedback, y mode (0 clamp, 1 clip), z gamma (clip), w unused. */
__kernel void taa(int width, int height, float4 p, __global const float4 *color, __global const float2 *vel,
                  __global const float *depth, __global const float4 *hist, __global float4 *out,
                  __global float4 *next) {
    const int x = (int)get_global_id(0);
    const int y = (int)get_global_id(1);
    if (x >= width || y >= height) return; /* no barrier in this kernel */
    const int o = y * width + x;
    const float4 cur = color[o];
    const float3 cy = rgb_to_ycocg(cur.xyz);

    float3 lo = cy, hi = cy, m1 = (float3)(0.0f), m2 = (float3)(0.0f);
    float best = MAXFLOAT;
    int bo = o;
    for (int j = -1; j <= 1; ++j) {
        for (int i = -1; i <= 1; ++i) {
            int xx = clampi(x + i, 0, width - 1), yy = clampi(y + j, 0, height - 1);
            int k = yy * width + xx;
            float3 s = rgb_to_ycocg(color[k].xyz);
            lo = min3(lo, s);
            hi = max3(hi, s);
            m1 += s;
            m2 += s * s;
            float t = depth[k];
            t = t >= 0.0f ? t : MAXFLOAT;
            if (t < best) { best = t; bo = k; }
        }
    }

    float2 v = vel[bo];
    float hx = (float)x + 0.5f - v.x, hy = (float)y + 0.5f - v.y;
    int have = absf(v.x) < 1e8f && hx >= 0.0f && hy >= 0.0f && hx < (float)width && hy < (float)height;
    float4 hs = (float4)(0.0f);
    if (have) {
        float fx = hx - 0.5f, fy = hy - 0.5f;
        int x0 = (int)(fx + 1.0f) - 1, y0 = (int)(fy + 1.0f) - 1; /* floor: fx, fy >= -0.5 */
        float ax = fx - (float)x0, ay = fy - (float)y0;
        hs = lerp4(lerp4(fetch4(hist, x0, y0, width, height), fetch4(hist, x0 + 1, y0, width, height), ax),
                   lerp4(fetch4(hist, x0, y0 + 1, width, height), fetch4(hist, x0 + 1, y0 + 1, width, height), ax),
                   ay);
    }
    float count = have ? hs.w : 0.0f;
    float3 h = rgb_to_ycocg(hs.xyz);
    if (p.y > 0.5f) {
        float3 mu = m1 / 9.0f;
        float3 var = max3(m2 / 9.0f - mu * mu, (float3)(0.0f));
        float3 sigma = (float3)(sqrt(var.x), sqrt(var.y), sqrt(var.z));
        h = clip_box(h, max3(lo, mu - p.z * sigma), min3(hi, mu + p.z * sigma));
    } else {
        h = min3(max3(h, lo), hi);
    }
    float a = 1.0f;
    if (count > 0.5f) {
        float r = 1.0f / (count + 1.0f);
        a = r > p.x ? r : p.x;
    }
    float3 res = ycocg_to_rgb(h + (cy - h) * a);
    out[o] = (float4)(res, cur.w);
    next[o] = (float4)(res, count + 1.0f < 65535.0f ? count + 1.0f : 65535.0f);
}
